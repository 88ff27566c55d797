"""Geometry of the sagittal 2nd-ray section of the foot (foot frame, SI units).

Foot frame: origin at the ankle (talus) point, x forward (toes), y up; at foot_angle = 0 the
sole line is y = -SOLE_DEPTH. The soft tissue is a band between an inner curve (rigid bone,
MTP joint gap, phalanx) and the skin, in three pieces along the foot: the heel arc (radial
about the calcaneus centre), the plantar span (vertical lines, x from the heel bottom to the
toe-tip centre) and the toe-tip arc (radial about the phalanx tip centre). Every number below
says where it comes from; "chosen" means no source fixes it (docs/fe_foot.md, geometry table).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
from numba import njit


@dataclass(frozen=True)
class FootGeometry:
    # ankle 70 mm above the sole line: musculoskeletal model contact points (-0.06|0.15, -0.07)
    sole_depth: float = 0.070
    # calcaneus plantar outline: circle (chosen centre) whose bottom leaves an 18 mm heel pad
    # (heel pad 18.8 mm mean, 20 +- 2 mm: docs/fe_foot.md, Geometry)
    heel_centre: tuple[float, float] = (-0.048, -0.032)
    calcaneus_radius: float = 0.020  # chosen (tuberosity curvature)
    heel_pad: float = 0.018
    heel_arc_start: float = np.deg2rad(150.0)  # posterior end of the modelled heel tissue (chosen)
    # midfoot: the bone plantar outline rises by an arch height, the skin by a smaller one (chosen)
    bone_arch: float = 0.016
    skin_arch: float = 0.010
    # 2nd metatarsal head: circle, 15 mm plantar pad under it (15.2 mm, Cavanagh 1999)
    mth_centre: tuple[float, float] = (0.125, -0.045)
    mth_radius: float = 0.010  # chosen
    mth_arc_end: float = np.deg2rad(300.0)  # bone tied to tissue up to this angle (chosen)
    # proximal phalanx .. distal: one rigid capsule from base centre to tip centre (chosen;
    # the toe tip ends near 0.19 m so that the foot is ~0.275 m long, Winter 0.152 H at 1.8 m)
    phalanx_base: tuple[float, float] = (0.1425, -0.0485)
    phalanx_tip: tuple[float, float] = (0.178, -0.0505)
    phalanx_radius: float = 0.0055
    toe_pad: float = 0.012  # pulp under the toe (chosen; skin bottom 2 mm above the sole line)
    toe_dorsal_skin: float = 0.003  # chosen
    toe_arc_end: float = np.deg2rad(100.0)  # dorsal end of the modelled toe tissue (chosen)
    # the skin under the MTP crease rises by this much (chosen)
    crease_rise: float = 0.004
    # MTP joint block (MTP material) between the metatarsal head and the phalanx base, above
    # the tissue band: layers as a fraction of the band's layers (with half as many the block
    # was too stiff to show the toe's second equilibrium, and the fine level was 4 % off in
    # forefoot force; docs/validation/fe_foot.md, One equilibrium)
    mtp_layers_fraction: float = 1.0
    mtp_top_mth_angle: float = np.deg2rad(30.0)  # block's dorsal corner on the metatarsal head
    mtp_top_phalanx_angle: float = np.deg2rad(150.0)  # and on the phalanx base (both chosen)
    # the phalanx base bears on the metatarsal head once their outlines come this close
    # (chosen: the outlines stand for subchondral bone, 2.35 mm apart unloaded, and most of the
    # space between is cartilage; with 0.5 mm the joint closed on the MTP block, whose crushed
    # dorsal corner snapped between two shapes; joint.py, docs/fe_foot.md)
    mtp_clearance: float = 2e-3
    thickness: float = 0.080  # out-of-plane thickness (paper)

    def as_dict(self) -> dict:
        return {k: (list(v) if isinstance(v, tuple) else float(v)) for k, v in asdict(self).items()}

    # ------------------------------------------------------------------ key x positions
    @property
    def x_heel(self) -> float:
        return self.heel_centre[0]

    @property
    def x_mth(self) -> float:
        return self.mth_centre[0]

    @property
    def x_mth_end(self) -> float:
        return self.mth_centre[0] + self.mth_radius * np.cos(self.mth_arc_end)

    @property
    def x_phalanx(self) -> float:
        return self.phalanx_base[0]

    @property
    def x_tip(self) -> float:
        return self.phalanx_tip[0]

    @property
    def phalanx_centre(self) -> np.ndarray:
        """Reference point of the phalanx rigid body (its rotation centre): the capsule midpoint."""
        return 0.5 * (np.asarray(self.phalanx_base) + np.asarray(self.phalanx_tip))

    # ------------------------------------------------------------------ curves
    def mth_point(self, phi: np.ndarray) -> np.ndarray:
        c = np.asarray(self.mth_centre)
        return c + self.mth_radius * np.stack([np.cos(phi), np.sin(phi)], axis=-1)

    def phalanx_base_point(self, phi: np.ndarray) -> np.ndarray:
        c = np.asarray(self.phalanx_base)
        return c + self.phalanx_radius * np.stack([np.cos(phi), np.sin(phi)], axis=-1)

    def heel_arc(self, phi: np.ndarray, t: np.ndarray) -> np.ndarray:
        """Points of the heel arc: angle phi [rad], t in [0, 1] from bone to skin."""
        r = self.calcaneus_radius + t * self.heel_pad
        c = np.asarray(self.heel_centre)
        return np.stack([c[0] + r * np.cos(phi), c[1] + r * np.sin(phi)], axis=-1)

    def bone_y(self, x: np.ndarray) -> np.ndarray:
        """Inner curve of the plantar span: bone, then joint gap, then phalanx (its lower line)."""
        x = np.asarray(x, dtype=float)
        y_heel = self.heel_centre[1] - self.calcaneus_radius
        cx, cy = self.mth_centre
        y_mth = cy - self.mth_radius
        xi = np.clip((x - self.x_heel) / (cx - self.x_heel), 0.0, 1.0)
        arch = y_heel + (y_mth - y_heel) * xi + self.bone_arch * np.sin(np.pi * xi) ** 2
        head = cy - np.sqrt(np.clip(self.mth_radius**2 - (x - cx) ** 2, 0.0, None))
        y_end = self.mth_centre[1] + self.mth_radius * np.sin(self.mth_arc_end)
        y_base = self.phalanx_base[1] - self.phalanx_radius
        y_tipb = self.phalanx_tip[1] - self.phalanx_radius
        x0, x1, x2 = self.x_mth_end, self.x_phalanx, self.x_tip
        gap = y_end + (y_base - y_end) * (x - x0) / (x1 - x0)
        toe = y_base + (y_tipb - y_base) * (x - x1) / (x2 - x1)
        return np.select([x <= cx, x <= x0, x <= x1], [arch, head, gap], toe)

    def skin_y(self, x: np.ndarray) -> np.ndarray:
        """Plantar skin of the plantar span (y of the undeformed skin at foot_angle 0)."""
        x = np.asarray(x, dtype=float)
        y0 = -self.sole_depth
        cx = self.mth_centre[0]
        xi = np.clip((x - self.x_heel) / (cx - self.x_heel), 0.0, 1.0)
        # sin^1.5: the heel and ball stay rounded (not flat) where the arch starts
        arch = y0 + self.skin_arch * np.sin(np.pi * xi) ** 1.5
        x_crease = self.x_phalanx + 0.3 * (self.x_tip - self.x_phalanx)
        y_crease = y0 + self.crease_rise
        y_toe = self.phalanx_tip[1] - self.phalanx_radius - self.toe_pad
        u = np.clip((x - cx) / (x_crease - cx), 0.0, 1.0)
        rise = y0 + (y_crease - y0) * np.sin(0.5 * np.pi * u) ** 2
        v = np.clip((x - x_crease) / (self.x_tip - x_crease), 0.0, 1.0)
        fall = y_crease + (y_toe - y_crease) * np.sin(0.5 * np.pi * v) ** 2
        return np.select([x <= cx, x <= x_crease], [arch, rise], fall)

    def toe_arc(self, phi: np.ndarray, t: np.ndarray) -> np.ndarray:
        """Points of the toe-tip arc, phi from -pi/2 (plantar) to toe_arc_end (dorsal)."""
        c = np.asarray(self.phalanx_tip)
        w = np.clip((phi + 0.5 * np.pi) / (self.toe_arc_end + 0.5 * np.pi), 0.0, 1.0)
        h = self.toe_pad + (self.toe_dorsal_skin - self.toe_pad) * np.sin(0.5 * np.pi * w) ** 2
        r = self.phalanx_radius + t * h
        return np.stack([c[0] + r * np.cos(phi), c[1] + r * np.sin(phi)], axis=-1)

    def bone_outline(self, n: int = 200) -> np.ndarray:
        """Closed polygon of the rigid bone (for figures): plantar outline plus a dorsal line."""
        phi = np.linspace(self.heel_arc_start, 1.5 * np.pi, n // 4)
        heel = self.heel_arc(phi, np.zeros_like(phi))
        x = np.linspace(self.x_heel, self.x_mth, n // 2)
        plantar = np.stack([x, self.bone_y(x)], axis=-1)
        c = np.asarray(self.mth_centre)
        phi = np.linspace(1.5 * np.pi, 2.5 * np.pi, n // 4)
        head = c + self.mth_radius * np.stack([np.cos(phi), np.sin(phi)], axis=-1)
        return np.vstack([heel, plantar, head, [[0.02, -0.01], [-0.03, 0.0]]])

    def phalanx_outline(self, n: int = 60) -> np.ndarray:
        b, t, r = np.asarray(self.phalanx_base), np.asarray(self.phalanx_tip), self.phalanx_radius
        ang = np.arctan2(*(t - b)[::-1])
        p1 = np.linspace(ang - 0.5 * np.pi, ang + 0.5 * np.pi, n // 2)
        p2 = np.linspace(ang + 0.5 * np.pi, ang + 1.5 * np.pi, n // 2)
        arc = lambda c, p: c + r * np.stack([np.cos(p), np.sin(p)], axis=-1)  # noqa: E731
        return np.vstack([arc(t, p1), arc(b, p2)])


@njit(cache=True)
def lowest_skin(skin: np.ndarray, foot_angle: np.ndarray) -> np.ndarray:
    """float64[n]: the lowest height (y) of the skin nodes skin[m, 2] (foot frame, relative to
    the ankle) rotated to each foot angle [rad]. Called on every integration stage for both
    feet of every simulation (contact test, envelope edge): compiled, and with numpy's own
    arithmetic per node (sin x + cos y, no fused multiply-add), so equal to it bit for bit."""
    out = np.empty(foot_angle.shape[0])
    for i in range(foot_angle.shape[0]):
        s, c = np.sin(foot_angle[i]), np.cos(foot_angle[i])
        low = np.inf
        for j in range(skin.shape[0]):
            h = s * skin[j, 0] + c * skin[j, 1]
            if h < low:
                low = h
        out[i] = low
    return out
