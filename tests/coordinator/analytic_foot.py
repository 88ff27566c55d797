"""An analytic foot for tests and benchmarks: a rigid sole line on a nonlinear Winkler foundation.

The sole is the segment from heel (-0.06, -0.07) to toe (0.15, -0.07) m in the foot frame (the
musculoskeletal foot). A sole point s (foot x) is at height h(s) = y + s sin(theta) - 0.07
cos(theta); where it is below the ground it carries the line load p = k d^2 [N/m], d = -h.
Force and moment about the ankle are the exact integrals (closed form, C2 in the pose through
the contact edge):

    force = int p ds,   moment = int (s cos(theta) + 0.07 sin(theta)) p ds   (CCW +)

k = 1.1e8 N/m^3 gives 370 N on a flat foot 4 mm deep (docs/dynamics.md).
peak_pressure = max p / 0.08 m (the FE foot's thickness); peak_von_mises = 0.5 peak_pressure is
only a placeholder with the right units. A pose with the sole above the ground gives exactly zero.
"""

from __future__ import annotations

import numpy as np

HEEL, TOE, DEPTH, WIDTH = -0.06, 0.15, 0.07, 0.08


class AnalyticFoot:
    def __init__(self, stiffness: float = 1.1e8) -> None:
        self.k = stiffness
        self.calls = 0
        self.poses = 0

    def loads(
        self, y: np.ndarray, theta: np.ndarray, rates: np.ndarray | None = None
    ) -> np.ndarray:
        self.calls += 1
        self.poses += len(y)
        c, s = np.cos(theta), np.sin(theta)
        d_heel = DEPTH * c - y - HEEL * s  # penetration at heel and toe; linear in between
        d_toe = DEPTH * c - y - TOE * s
        # the loaded part of the sole runs from x1 to x2, penetration d1 to d2 (clipped at 0)
        cross = HEEL + (TOE - HEEL) * d_heel / np.where(d_heel == d_toe, 1.0, d_heel - d_toe)
        x1 = np.where(d_heel >= 0.0, HEEL, cross)
        x2 = np.where(d_toe >= 0.0, TOE, cross)
        d1, d2 = np.maximum(d_heel, 0.0), np.maximum(d_toe, 0.0)
        length = np.where((d1 > 0.0) | (d2 > 0.0), x2 - x1, 0.0)
        # exact integrals of d^2 and x d^2 for d linear on [x1, x2]
        i0 = length * (d1 * d1 + d1 * d2 + d2 * d2) / 3.0
        i1 = length * (x1 * (3 * d1 * d1 + 2 * d1 * d2 + d2 * d2)
                       + x2 * (d1 * d1 + 2 * d1 * d2 + 3 * d2 * d2)) / 12.0  # fmt: skip
        pressure = self.k * np.maximum(d1, d2) ** 2 / WIDTH
        return np.stack(
            (self.k * i0, self.k * (c * i1 + DEPTH * s * i0), pressure, 0.5 * pressure), axis=1
        )
