"""Periodic square cell: minimum image and a cell-list neighbour search.

Units: lengths in the mean radius R (any consistent length unit works here).

Convention for periodic images: a pair (i, j) with integer image ``s`` (shape (2,)) has the branch
vector ``x_j + s * box_length - x_i``. In a cell at least three cutoffs wide a pair is within
range at one image at most (its minimum image). In smaller cells (N = 2 or 3 grains, extreme
compression) a grain can touch several images of another grain, or its own image: the image
search returns every such image, the pair search keeps each pair once.
"""
from __future__ import annotations

import math

import numpy as np

from . import _check
from ._numba import njit
from .errors import InvalidInputError


def minimum_image(delta, box_length):
    """Map separation vectors onto their nearest periodic image.

    Parameters
    ----------
    delta : (..., 2) array_like, float64
        Separations x_j - x_i.
    box_length : float
        Side of the periodic square cell, > 0.

    Returns
    -------
    ndarray, float64, same shape: each component in [-box_length/2, box_length/2].
    """
    box_length = _check.real("box_length", box_length, 0.0, low_open=True)
    delta = _check.array("delta", delta, np.float64, None)
    return delta - box_length * np.round(delta / box_length)


@njit
def _grow(buf, size):
    new = np.empty((2 * buf.shape[0],) + buf.shape[1:], dtype=buf.dtype)
    new[:size] = buf[:size]
    return new


@njit
def _neighbor_images_kernel(positions, radii, box_length, skin):
    """All (i, j, image) with i <= j and |x_j + image*L - x_i| < r_i + r_j + skin.

    i == j appears only for a grain within range of its own image (once per +/- image pair,
    the one with image_x > 0, or image_x == 0 and image_y > 0). Positions need not be wrapped.
    Returns (i, j) int64 (m,) and image int64 (m, 2).
    """
    n = positions.shape[0]
    length = box_length
    cap = 8 * n + 16
    out_i = np.empty(cap, dtype=np.int64)
    out_j = np.empty(cap, dtype=np.int64)
    out_s = np.empty((cap, 2), dtype=np.int64)
    m = 0
    if n == 0:
        return out_i[:0], out_j[:0], out_s[:0]
    rmax = radii.max()
    cut_max = 2.0 * rmax + skin
    ncell = int(math.floor(length / cut_max))
    if ncell >= 3:
        head = -np.ones(ncell * ncell, dtype=np.int64)
        count = np.zeros(ncell * ncell, dtype=np.int64)
        nxt = np.empty(n, dtype=np.int64)
        for p in range(n - 1, -1, -1):
            cx = int(math.floor(positions[p, 0] / length * ncell)) % ncell
            cy = int(math.floor(positions[p, 1] / length * ncell)) % ncell
            c = cy * ncell + cx
            nxt[p] = head[c]
            head[c] = p
            count[c] += 1
        # half shell: the cell itself and 4 of its 8 neighbours, so each cell pair is seen once
        offx = (0, 1, -1, 0, 1)
        offy = (0, 0, 1, 1, 1)
        # the number of candidate pairs bounds the output: allocate once, never grow
        bound = 0
        for cy in range(ncell):
            for cx in range(ncell):
                c = cy * ncell + cx
                bound += count[c] * (count[c] - 1) // 2
                for q in range(1, 5):
                    bound += count[c] * count[((cy + offy[q]) % ncell) * ncell + (cx + offx[q]) % ncell]
        ci = np.empty(bound, dtype=np.int64)
        cj = np.empty(bound, dtype=np.int64)
        cs = np.empty((bound, 2), dtype=np.int64)
        for cy in range(ncell):
            for cx in range(ncell):
                c = cy * ncell + cx
                for q in range(5):
                    c2 = ((cy + offy[q]) % ncell) * ncell + (cx + offx[q]) % ncell
                    a = head[c]
                    while a >= 0:
                        b = nxt[a] if q == 0 else head[c2]
                        while b >= 0:
                            dx = positions[b, 0] - positions[a, 0]
                            dy = positions[b, 1] - positions[a, 1]
                            sx = -math.floor(dx / length + 0.5)
                            sy = -math.floor(dy / length + 0.5)
                            dx += sx * length
                            dy += sy * length
                            cut = radii[a] + radii[b] + skin
                            if dx * dx + dy * dy < cut * cut:
                                if a < b:
                                    ci[m] = a
                                    cj[m] = b
                                    cs[m, 0] = int(sx)
                                    cs[m, 1] = int(sy)
                                else:
                                    ci[m] = b
                                    cj[m] = a
                                    cs[m, 0] = -int(sx)
                                    cs[m, 1] = -int(sy)
                                m += 1
                            b = nxt[b]
                        a = nxt[a]
        return ci[:m].copy(), cj[:m].copy(), cs[:m].copy()
    else:
        reach = int(math.ceil(cut_max / length)) + 1
        for a in range(n):
            for b in range(a, n):
                dx0 = positions[b, 0] - positions[a, 0]
                dy0 = positions[b, 1] - positions[a, 1]
                sx0 = -math.floor(dx0 / length + 0.5)
                sy0 = -math.floor(dy0 / length + 0.5)
                cut = radii[a] + radii[b] + skin
                for ex in range(-reach, reach + 1):
                    for ey in range(-reach, reach + 1):
                        sx = int(sx0) + ex
                        sy = int(sy0) + ey
                        if a == b and not (sx > 0 or (sx == 0 and sy > 0)):
                            continue
                        dx = dx0 + sx * length
                        dy = dy0 + sy * length
                        if dx * dx + dy * dy < cut * cut:
                            if m == out_i.shape[0]:
                                out_i = _grow(out_i, m)
                                out_j = _grow(out_j, m)
                                out_s = _grow(out_s, m)
                            out_i[m] = a
                            out_j[m] = b
                            out_s[m, 0] = sx
                            out_s[m, 1] = sy
                            m += 1
    return out_i[:m].copy(), out_j[:m].copy(), out_s[:m].copy()


@njit
def _neighbor_pairs_kernel(positions, radii, box_length, skin):
    """All pairs i < j, each once, with some periodic image closer than r_i + r_j + skin.

    Returns (i, j) int64 arrays of equal length, in cell order (deterministic).
    """
    ii, jj, _ = _neighbor_images_kernel(positions, radii, box_length, skin)
    m = 0
    for k in range(ii.shape[0]):
        if ii[k] == jj[k]:
            continue
        if m > 0 and ii[m - 1] == ii[k] and jj[m - 1] == jj[k]:
            continue  # several images of one pair (tiny cells) are consecutive
        ii[m] = ii[k]
        jj[m] = jj[k]
        m += 1
    return ii[:m].copy(), jj[:m].copy()


def _validated(positions, radii, box_length, skin):
    box_length = _check.real("box_length", box_length, 0.0, low_open=True)
    skin = _check.real("skin", skin, 0.0)
    positions = _check.array("positions", positions, np.float64, (None, 2))
    radii = _check.array("radii", radii, np.float64, (positions.shape[0],))
    if radii.size and radii.min() <= 0:
        raise InvalidInputError(f"radii: expected positive values, got {radii.min()!r}")
    return positions, radii, box_length, skin


def neighbor_pairs(positions, radii, box_length, skin=0.0):
    """Pairs of disks closer than r_i + r_j + skin in a periodic square cell.

    Parameters
    ----------
    positions : (n, 2) array_like, float64
        Disk centres (need not be wrapped into the cell).
    radii : (n,) array_like, float64, > 0
    box_length : float, > 0
    skin : float, >= 0
        Extra range, e.g. a Verlet-list skin.

    Returns
    -------
    i, j : (m,) int64, sorted lexicographically, i < j, each pair once.
    """
    ii, jj = _neighbor_pairs_kernel(*_validated(positions, radii, box_length, skin))
    order = np.lexsort((jj, ii))
    return ii[order], jj[order]


def neighbor_images(positions, radii, box_length, skin=0.0):
    """Every periodic image within range: what a force loop in a tiny cell needs.

    Same parameters as `neighbor_pairs`. Returns i, j (m,) int64 with i <= j and image (m, 2)
    int64 such that x_j + image * box_length - x_i is the branch vector; sorted by (i, j, image).
    """
    ii, jj, ss = _neighbor_images_kernel(*_validated(positions, radii, box_length, skin))
    order = np.lexsort((ss[:, 1], ss[:, 0], jj, ii))
    return ii[order], jj[order], ss[order]
