"""Reproducible mapped mesh of the foot tissue band (no external mesher).

The band is meshed as a structured grid of stations along the foot (heel arc, plantar span,
toe-tip arc) times layers from the inner curve (t = 0) to the skin (t = 1); each quad is split
into two triangles with alternating diagonals, and the triangles carry P2 elements. The same
level always gives the same mesh (pure function of the geometry and the level's sizes).
Station breakpoints fall exactly on the ends of the bone, the joint gap and the phalanx, so
every tie set is a set of whole element edges.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .geometry import FootGeometry

TISSUE, MTP = 0, 1

# skin element size [m] and layers through the tissue per level (the MTP joint block has
# mtp_layers_fraction of them)
LEVELS: dict[str, tuple[float, int]] = {
    "coarse": (0.0050, 4),
    "default": (0.0030, 8),
    "fine": (0.0015, 16),
}
# stations from the metatarsal head's bottom to the end of its bone tie are this many times
# denser: where the tie gives way to the MTP block the pad's stress gradient is steep (flat pose,
# peak von Mises default vs fine -14.9 % with uniform stations, -2.7 % with these;
# benchmarks/fe_mesh_convergence.py)
MTP_REFINEMENT = 2


@dataclass(frozen=True)
class BandMesh:
    """Vertices p[2, nv], triangles t[3, ne], per-element material, vertex role flags."""

    p: np.ndarray
    t: np.ndarray
    material: np.ndarray  # int8[ne]: TISSUE or MTP
    bone: np.ndarray  # int[k, 2]: vertex pairs of the edges tied to the rigid bone
    phalanx: np.ndarray  # int[k, 2]: edges tied to the phalanx body
    skin: np.ndarray  # int[k, 2]: skin edges (row t = 1)
    level: str
    size: float
    layers: int


def _divisions(length: float, size: float) -> int:
    return max(1, int(np.ceil(length / size - 1e-9)))


def _stations(g: FootGeometry, size: float):
    """Stations along the band: a list of (kind, parameter) and the region of each interval."""
    # heel arc (parameter: angle), measured along the skin
    phi_h = np.linspace(
        g.heel_arc_start,
        1.5 * np.pi,
        _divisions((1.5 * np.pi - g.heel_arc_start) * (g.calcaneus_radius + g.heel_pad), size) + 1,
    )
    # plantar span, breakpoints at MTH bottom, bone end, phalanx start, tip centre
    xs = [g.x_heel, g.x_mth, g.x_mth_end, g.x_phalanx, g.x_tip]
    xp = [np.array([xs[0]])]
    for k, (a, b) in enumerate(zip(xs[:-1], xs[1:], strict=True)):
        h = size / MTP_REFINEMENT if k == 1 else size  # under the metatarsal head
        xp.append(np.linspace(a, b, _divisions(b - a, h) + 1)[1:])
    xp = np.concatenate(xp)
    r_toe = g.phalanx_radius + 0.5 * (g.toe_pad + g.toe_dorsal_skin)
    phi_t = np.linspace(
        -0.5 * np.pi,
        g.toe_arc_end,
        _divisions((g.toe_arc_end + 0.5 * np.pi) * r_toe, size) + 1,
    )
    return phi_h, xp, phi_t


def build_mesh(geometry: FootGeometry, level: str) -> BandMesh:
    if level not in LEVELS:
        raise ValueError(f"mesh level {level!r} is not one of {sorted(LEVELS)}")
    size, nt = LEVELS[level]
    g = geometry
    grid, kind = _band_grid(g, size, nt)
    ns = grid.shape[0]
    idx = np.arange(ns * (nt + 1)).reshape(ns, nt + 1)
    p = grid.reshape(-1, 2).T.copy()
    a, b, c, d, even = _cells(idx)
    # counter-clockwise: stations run clockwise around the foot, layers outwards
    tri1 = np.where(even, [a, c, b], [a, d, b])
    tri2 = np.where(even, [a, d, c], [b, d, c])
    tris = np.concatenate([tri1, tri2], axis=1)
    material = np.full(tris.shape[1], TISSUE, dtype=np.int8)

    # tied edges: inner curve on the bone / phalanx and the cut ends of the band
    def along(k):  # inner-curve edges between consecutive stations both of kind k
        s = np.flatnonzero((kind[:-1] == k) & (kind[1:] == k))
        return np.stack([idx[s, 0], idx[s + 1, 0]], axis=1)

    def across(i, layers):
        return np.stack([idx[i, :layers], idx[i, 1 : layers + 1]], axis=1)

    bone_end = int(np.flatnonzero(kind == 0).max())
    phal_start = int(np.flatnonzero(kind == 2).min())
    bone = [along(0), across(0, nt)]
    phal = [along(2), across(ns - 1, nt)]
    skin = np.stack([idx[:-1, nt], idx[1:, nt]], axis=1)

    coons = _mtp_block(g, grid[bone_end : phal_start + 1, 0], nt)
    ng, nb = coons.shape[0] - 1, coons.shape[1] - 1
    bidx = np.empty((ng + 1, nb + 1), dtype=int)
    bidx[:, 0] = idx[bone_end : phal_start + 1, 0]
    bidx[:, 1:] = p.shape[1] + np.arange((ng + 1) * nb).reshape(ng + 1, nb)
    p = np.hstack([p, coons[:, 1:].reshape(-1, 2).T])
    a, b, c, d, even = _cells(bidx)
    block = np.concatenate(
        [np.where(even, [a, b, c], [a, b, d]), np.where(even, [a, c, d], [b, c, d])], axis=1
    )
    tris = np.concatenate([tris, block], axis=1)
    material = np.concatenate([material, np.full(block.shape[1], MTP, dtype=np.int8)])
    bone.append(np.stack([bidx[0, :-1], bidx[0, 1:]], axis=1))
    phal.append(np.stack([bidx[-1, :-1], bidx[-1, 1:]], axis=1))
    _orient_counter_clockwise(p, tris)
    bone, phal = np.vstack(bone), np.vstack(phal)
    return BandMesh(
        p=p,
        t=tris,
        material=material,
        bone=bone,
        phalanx=phal,
        skin=skin,
        level=level,
        size=size,
        layers=nt,
    )


def _band_grid(g: FootGeometry, size: float, nt: int) -> tuple[np.ndarray, np.ndarray]:
    """The band's nodes [stations, nt + 1 layers, 2] (heel arc, plantar span, toe arc) and each
    station's role on the inner curve: 0 bone, 1 gap, 2 phalanx."""
    phi_h, xp, phi_t = _stations(g, size)
    t = np.linspace(0.0, 1.0, nt + 1)
    heel = g.heel_arc(phi_h[:-1, None], t[None, :])  # (nh, nt+1, 2)
    yb, ys = g.bone_y(xp), g.skin_y(xp)
    plantar = np.stack(
        [
            np.broadcast_to(xp[:, None], (xp.size, nt + 1)),
            yb[:, None] + t[None, :] * (ys - yb)[:, None],
        ],
        axis=-1,
    )
    toe = g.toe_arc(phi_t[1:, None], t[None, :])
    grid = np.concatenate([heel, plantar, toe], axis=0)  # (ns, nt+1, 2)
    ns = grid.shape[0]
    # station roles on the inner curve
    nh = heel.shape[0]
    kind = np.zeros(ns, dtype=int)  # 0 bone, 1 gap, 2 phalanx
    xin = grid[:, 0, 0]
    in_plantar = np.arange(ns) >= nh
    in_toe = np.arange(ns) >= nh + xp.size
    tol = 1e-12
    kind[in_plantar & (xin > g.x_mth_end + tol)] = 1
    kind[in_plantar & (xin >= g.x_phalanx - tol)] = 2
    kind[in_toe] = 2
    return grid, kind


def _cells(idx: np.ndarray) -> tuple[np.ndarray, ...]:
    """Corners a = (i, j), b = (i + 1, j), c = (i + 1, j + 1), d = (i, j + 1) of every cell of
    the node grid idx, and whether the cell is even: the diagonals alternate."""
    i, j = np.meshgrid(np.arange(idx.shape[0] - 1), np.arange(idx.shape[1] - 1), indexing="ij")
    i, j = i.ravel(), j.ravel()
    return idx[i, j], idx[i + 1, j], idx[i + 1, j + 1], idx[i, j + 1], (i + j) % 2 == 0


def _mtp_block(g: FootGeometry, bottom: np.ndarray, nt: int) -> np.ndarray:
    """Nodes [ng + 1, nb + 1, 2] of the MTP joint block, a Coons patch.

    It fills the joint space above the gap, from the metatarsal head (left side, tied to the
    bone) to the phalanx base (right side, tied to the phalanx); its bottom is the band's inner
    curve across the gap (`bottom`, [ng + 1, 2]), its top (dorsal) a free straight edge."""
    nb = max(2, round(g.mtp_layers_fraction * nt))
    u = (bottom[:, 0] - bottom[0, 0]) / (bottom[-1, 0] - bottom[0, 0])
    v = np.linspace(0.0, 1.0, nb + 1)
    left = g.mth_point(g.mth_arc_end + v * (2 * np.pi + g.mtp_top_mth_angle - g.mth_arc_end))
    right = g.phalanx_base_point(1.5 * np.pi - v * (1.5 * np.pi - g.mtp_top_phalanx_angle))
    top = left[-1] + u[:, None] * (right[-1] - left[-1])
    U, V = u[:, None, None], v[None, :, None]
    return (
        (1 - V) * bottom[:, None]
        + V * top[:, None]
        + (1 - U) * left[None]
        + U * right[None]
        - (
            (1 - U) * (1 - V) * bottom[0]
            + U * (1 - V) * bottom[-1]
            + (1 - U) * V * left[-1]
            + U * V * right[-1]
        )
    )


def _orient_counter_clockwise(p: np.ndarray, tris: np.ndarray) -> None:
    """Swap the last two vertices of every clockwise triangle (in place)."""
    P = p[:, tris]
    area = (P[0, 1] - P[0, 0]) * (P[1, 2] - P[1, 0]) - (P[0, 2] - P[0, 0]) * (P[1, 1] - P[1, 0])
    tris[[1, 2]] = np.where(area < 0, tris[[2, 1]], tris[[1, 2]])
