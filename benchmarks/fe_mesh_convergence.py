"""Mesh convergence of the FE foot: outputs at three poses (heel, flat, forefoot) per mesh level.

Prints a table and the relative differences of each level against `fine`; writes
benchmarks/results/fe_mesh_convergence.json. Run under the shared lock:
    flock /tmp/fefarm-heavy.lock scripts/with-venv python benchmarks/fe_mesh_convergence.py
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

from services.contract import MESH_LEVELS, OUTPUTS
from workers.foot import FootModel

# (name, foot_angle [rad], heel/ball indentation [m])
POSES = [("heel", 0.3, 0.006), ("flat", 0.0, 0.004), ("forefoot", -0.3, 0.006)]


def ball_height(model: FootModel, theta: float, d: float) -> float:
    y0 = model.onset_height(theta)
    return float(y0 + model.indentation([[y0, theta]], toes=False)[0] - d)


def main(levels=MESH_LEVELS) -> dict:
    out: dict = {}
    for lv in levels:
        model = FootModel.from_level(lv)
        out[lv] = {}
        for name, th, d in POSES:
            y = ball_height(model, th, d)
            t0 = time.perf_counter()
            sol = model.solve(y, th, time_limit=600.0)
            out[lv][name] = {
                "talus_height": y,
                "foot_angle": th,
                **dict(zip(OUTPUTS, map(float, sol.values), strict=True)),
                "seconds": time.perf_counter() - t0,
                "newton_iterations": sol.newton_iterations,
            }
            v = sol.values
            print(
                f"{lv:>8} {name:>8}: F={v[0]:9.2f} N  M={v[1]:8.3f} N m  "
                f"PPP={v[2] / 1e3:8.1f} kPa  "
                f"VM={v[3] / 1e3:8.1f} kPa  ({sol.seconds:.1f} s, {sol.newton_iterations} it)",
                flush=True,
            )
    ref = levels[-1]
    print(f"\nrelative difference vs {ref} [%]")
    for lv in levels[:-1]:
        for name, _, _ in POSES:
            a, b = out[lv][name], out[ref][name]
            diffs = [100 * (a[k] - b[k]) / abs(b[k]) for k in OUTPUTS]
            print(
                f"{lv:>8} {name:>8}: "
                + "  ".join(f"{k}={x:+.2f}" for k, x in zip(OUTPUTS, diffs, strict=True))
            )
    res = Path(__file__).with_name("results")
    res.mkdir(exist_ok=True)
    (res / "fe_mesh_convergence.json").write_text(json.dumps(out, indent=1))
    return out


if __name__ == "__main__":
    main(tuple(sys.argv[1:]) or MESH_LEVELS)
