"""`fefarm fe ...`: the FE foot model without any service (solve, standing, sweep, show, mesh)."""

from __future__ import annotations

import argparse
import json
import math
import sys

from services.cli import count, mesh_option, number
from services.contract import MESH_LEVELS, OUTPUTS, POSE


def _nonzero(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        v = math.nan
    if not math.isfinite(v) or v == 0.0:
        raise argparse.ArgumentTypeError(f"{text!r} is not a finite number other than 0")
    return v


def _model_options(p) -> None:
    """--mesh, --mu and --alpha: the FE foot model a command solves."""
    mesh_option(p, "FE mesh level")
    # the tissue's first-order Ogden coefficients (ABAQUS form); another material is
    # another model, with its own fingerprint
    p.add_argument(
        "--mu",
        type=number(),
        help="tissue initial shear modulus [Pa] (default: ERDEMIR_2006's)",
    )
    p.add_argument(
        "--alpha",
        type=_nonzero,
        help="tissue Ogden exponent [-] (default: ERDEMIR_2006's)",
    )


def register(sub, common) -> None:
    fe = sub.add_parser(
        "fe", help="FE foot model: solve, standing, sweep, show, mesh (no services)"
    )
    fes = fe.add_subparsers(dest="fe_command", required=True, metavar="FE_COMMAND")

    p = fes.add_parser("solve", help="one FE solve at a pose")
    p.add_argument("--y", type=float, required=True, help="talus_height [m]")
    p.add_argument("--theta", type=float, required=True, help="foot_angle [rad]")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument(
        "--time-limit",
        type=number(),
        default=30.0,
        help="seconds before the solve gives up (%(default)s)",
    )
    _model_options(p)
    p.set_defaults(handler=_solve)

    p = fes.add_parser(
        "standing",
        help="the talus height carrying a force at foot_angle 0, with the heel pad's compression",
    )
    p.add_argument(
        "--force",
        type=number(),
        default=None,
        help="talus force [N] (default: half of a 75 kg body weight, 367.9 N)",
    )
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("-o", "--output", help="also write a PNG of the deformed foot")
    _model_options(p)
    p.set_defaults(handler=_standing)

    p = fes.add_parser("sweep", help="grid of poses -> CSV + PNG of the four outputs")
    p.add_argument(
        "--theta",
        type=float,
        nargs=3,
        default=(-0.9, 0.4, 14),
        metavar=("LO", "HI", "N"),
        help="N foot angles from LO to HI [rad], inside the envelope (%(default)s)",
    )
    p.add_argument(
        "--depth",
        type=count(1),
        default=8,
        help="indentation steps per angle, to the envelope's edge (%(default)s)",
    )
    p.add_argument(
        "-o", "--output", default="fe_sweep.csv", help="CSV path (PNG written beside it)"
    )
    _model_options(p)
    p.set_defaults(handler=_sweep)

    p = fes.add_parser("show", help="solve one pose, write a PNG (and VTU) of the deformed foot")
    p.add_argument("--y", type=float, required=True, help="talus_height [m]")
    p.add_argument("--theta", type=float, required=True, help="foot_angle [rad]")
    p.add_argument("-o", "--output", default="foot.png", help="PNG path (%(default)s)")
    p.add_argument("--vtk", help="also write the fields to this .vtu file")
    _model_options(p)
    p.set_defaults(handler=_show)

    p = fes.add_parser("mesh", help="print mesh sizes and DOFs per level (or write a mesh NPZ)")
    p.add_argument("-o", "--output", help="write p, t, material of --mesh to this .npz")
    _model_options(p)
    p.set_defaults(handler=_mesh)


def _tissue(args):
    from workers.foot import ERDEMIR_2006
    from workers.foot.material import Ogden

    mu = ERDEMIR_2006.mu if args.mu is None else args.mu
    alpha = ERDEMIR_2006.alpha if args.alpha is None else args.alpha
    return Ogden(mu, alpha)


def _model(args):
    from workers.foot import FootModel

    return FootModel.from_level(args.mesh, tissue=_tissue(args))


def _print(out: dict, as_json: bool) -> None:
    """One JSON object, or a `key: value` line per entry."""
    if as_json:
        print(json.dumps(out))
    else:
        for k, v in out.items():
            print(f"{k:>18}: {v}")


def _failed(e: Exception, as_json: bool) -> int:
    """A typed error as the result (exit code 2)."""
    out = {"error": type(e).__name__, "message": str(e)}
    print(json.dumps(out) if as_json else f"{out['error']}: {out['message']}")
    return 2


def _solve(args) -> int:
    from workers.foot import FootError

    model = _model(args)
    try:
        sol = model.solve(args.y, args.theta, time_limit=args.time_limit)
    except FootError as e:
        return _failed(e, args.json)
    out = {
        "force": sol.force,
        "moment": sol.moment,
        "peak_pressure": sol.peak_pressure,
        "peak_von_mises": sol.peak_von_mises,
        "converged": sol.converged,
        "newton_iterations": sol.newton_iterations,
        "seconds": sol.seconds,
        "fingerprint": model.fingerprint,
    }
    _print(out, args.json)
    return 0


def _standing(args) -> int:
    from workers.foot import STANDING_FORCE, FootError
    from workers.foot.fields import plot_foot

    model = _model(args)
    try:
        st = model.standing(STANDING_FORCE if args.force is None else args.force)
    except FootError as e:
        return _failed(e, args.json)
    sol = st.solution
    out = {
        "talus_height": st.talus_height,
        "force": sol.force,
        "moment": sol.moment,
        "peak_pressure": sol.peak_pressure,
        "peak_von_mises": sol.peak_von_mises,
        "heel_pad_ratio": st.heel_pad_ratio,
        "centre_of_pressure": st.centre_of_pressure,
        "rearfoot_share": st.rearfoot_share,
        "fingerprint": model.fingerprint,
    }
    _print(out, args.json)
    if args.output:
        print(f"wrote {plot_foot(model, sol, args.output)}", file=sys.stderr if args.json else None)
    return 0


def _sweep(args) -> int:
    import csv
    from pathlib import Path

    import numpy as np

    from workers.foot import FootError

    model = _model(args)
    lo, hi, n = args.theta
    env_lo, env_hi = model.envelope["foot_angle"]
    if not (n >= 1 and n == int(n)):
        print(f"fefarm fe sweep: --theta: N must be a whole number >= 1, got {n}", file=sys.stderr)
        return 2
    if not env_lo <= min(lo, hi) <= max(lo, hi) <= env_hi:
        print(f"fefarm fe sweep: --theta {lo} {hi}: outside the envelope's foot_angle "
              f"[{env_lo}, {env_hi}] rad", file=sys.stderr)  # fmt: skip
        return 2
    rows = []
    thetas = np.linspace(lo, hi, int(n))
    for k, th in enumerate(thetas):
        y_top = model.onset_height(th)
        d_ball = model.indentation([[y_top, th]], toes=False)[0]
        depths = np.linspace(0.0, model.max_indentation(th), args.depth + 1)[1:]
        state = None
        for d in depths:
            y = y_top + d_ball - d  # heel/ball indentation d (toes may already be loaded)
            try:
                sol = model.solve(y, th, warm_start=state)
            except FootError as e:
                print(f"theta={th:.3f} y={y:.5f}: {type(e).__name__}: {e}", file=sys.stderr)
                continue
            state = sol.state
            rows.append([y, th, *sol.values, sol.newton_iterations, sol.seconds])
        print(f"[{k + 1}/{len(thetas)}] theta={th:.3f} done", file=sys.stderr, flush=True)
    if not rows:
        print("fefarm fe sweep: no pose was solved; nothing written", file=sys.stderr)
        return 1
    path = Path(args.output)
    cols = [*POSE, *OUTPUTS]
    with path.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow([*cols, "newton_iterations", "seconds"])
        w.writerows(rows)
    _sweep_png(np.array(rows), path.with_suffix(".png"))
    print(f"wrote {path} ({len(rows)} poses) and {path.with_suffix('.png')}")
    return 0


def _sweep_png(a, path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 2, figsize=(10, 7))
    names = ["force [N]", "moment [N m]", "peak pressure [kPa]", "peak von Mises [kPa]"]
    scale = [1, 1, 1e-3, 1e-3]
    for i, ax in enumerate(axes.ravel()):
        sc = ax.scatter(a[:, 1], a[:, 0] * 1e3, c=a[:, 2 + i] * scale[i], s=18, cmap="viridis")
        fig.colorbar(sc, ax=ax, label=names[i])
        ax.set_xlabel("foot_angle [rad]")
        ax.set_ylabel("talus_height [mm]")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def _show(args) -> int:
    from workers.foot import FootError
    from workers.foot.fields import plot_foot, write_vtu

    model = _model(args)
    try:
        sol = model.solve(args.y, args.theta)
    except FootError as e:
        print(f"{type(e).__name__}: {e}", file=sys.stderr)
        return 2
    print(f"wrote {plot_foot(model, sol, args.output)}")
    if args.vtk:
        print(f"wrote {write_vtu(model, sol.state, args.vtk)}")
    return 0


def _mesh(args) -> int:
    import numpy as np

    from workers.foot import FootModel

    for lv in MESH_LEVELS:
        m = FootModel.from_level(lv, tissue=_tissue(args))
        a = m.assembler
        print(
            f"{lv:>8}: {a.enodes.shape[0]} P2 triangles ({a.tissue_el.size} tissue, "
            f"{a.mtp_el.size} MTP), {a.nn} nodes, {a.ndof} DOFs, {m.contact.nodes.size} skin "
            f"contact nodes, fingerprint {m.fingerprint}"
        )
    if args.output:
        m = FootModel.from_level(args.mesh, tissue=_tissue(args))
        np.savez(args.output, p=m.mesh.p, t=m.mesh.t, material=m.mesh.material)
        print(f"wrote {args.output}")
    return 0


if __name__ == "__main__":
    from services.cli import main

    sys.exit(main(["fe", *sys.argv[1:]]))
