"""Private numba kernels of the force-network sweep (Newman-Ziff union-find over sorted bonds).

Plain arrays in, plain arrays out, no validation: forcechains.network validates and wraps.
Cluster size = number of bonds. Several disjoint samples ("pieces", e.g. the subsystems of one
packing) are swept in one pass over one global force order: a grain belongs to one piece at most,
so the pieces share the union-find arrays without interfering.
"""
import numpy as np

from ._numba import njit

# Spanning modes of _sweep_kernel.
SPAN_NONE = 0
SPAN_OPEN = 1  # boundary bit masks: 1 left, 2 right, 4 bottom, 8 top
SPAN_WRAP = 2  # periodic images of the bonds: a cycle with non-zero winding wraps the torus


@njit
def _find_kernel(parent, x):
    """Root of x, with path halving (no offsets)."""
    while parent[x] != x:
        parent[x] = parent[parent[x]]
        x = parent[x]
    return x


@njit
def _find_offset_kernel(parent, offset, x, out):
    """Root of x; out[:] = image of x relative to its root. Full path compression."""
    r = x
    ox = 0
    oy = 0
    while parent[r] != r:
        ox += offset[r, 0]
        oy += offset[r, 1]
        r = parent[r]
    out[0] = ox
    out[1] = oy
    # second pass: point every node on the path at the root with its total offset
    y = x
    while parent[y] != r and y != r:
        nxt = parent[y]
        sx = offset[y, 0]
        sy = offset[y, 1]
        offset[y, 0] = ox
        offset[y, 1] = oy
        parent[y] = r
        ox -= sx
        oy -= sy
        y = nxt
    return r


@njit
def _sweep_kernel(order, i, j, force, piece, n_pieces, n_nodes, boundary, image, mode):
    """Add bonds in `order` (force descending), tied forces as one step, per piece.

    Parameters (plain arrays)
    order : (m,) int64 bond indices sorted by decreasing force
    i, j : (m,) int64 grains; force : (m,) float64
    piece : (m,) int64 piece of each bond, -1 for a bond in no piece
    boundary : (n_nodes,) int64 side bit masks (mode SPAN_OPEN), image : (m, 2) int64 (SPAN_WRAP)

    Returns
    start : (n_pieces,) int64 first row of each piece in the step arrays
    n_steps : (n_pieces,) int64 steps recorded per piece
    step_force : (m,) float64 force of each step; s2 : (m,) int64 sum of s^2 over clusters;
    s_max, n_clusters : (m,) int64; force_sum : (n_pieces,) float64 (summed in bond-index order);
    n_bonds : (n_pieces,) int64; span_force : (n_pieces,) float64 force of the first spanning step
    (nan if none).
    """
    m = order.shape[0]
    n_bonds = np.zeros(n_pieces, np.int64)
    force_sum = np.zeros(n_pieces, np.float64)
    for b in range(m):
        p = piece[b]
        if p >= 0:
            n_bonds[p] += 1
            force_sum[p] += force[b]
    start = np.zeros(n_pieces, np.int64)
    acc = 0
    for p in range(n_pieces):
        start[p] = acc
        acc += n_bonds[p]
    n_steps = np.zeros(n_pieces, np.int64)
    step_force = np.empty(m, np.float64)
    s2_out = np.empty(m, np.int64)
    smax_out = np.empty(m, np.int64)
    ncl_out = np.empty(m, np.int64)
    span_force = np.full(n_pieces, np.nan)

    parent = np.full(n_nodes, -1, np.int64)  # -1: grain not yet in any cluster
    size = np.zeros(n_nodes, np.int64)  # bonds of the cluster (at the root)
    mask = np.zeros(n_nodes, np.int64)  # sides touched by the cluster (at the root)
    offset = np.zeros((n_nodes if mode == SPAN_WRAP else 1, 2), np.int64)
    s2 = np.zeros(n_pieces, np.int64)
    smax = np.zeros(n_pieces, np.int64)
    ncl = np.zeros(n_pieces, np.int64)
    spanned = np.zeros(n_pieces, np.bool_)
    touched = np.zeros(n_pieces, np.bool_)
    touched_list = np.empty(n_pieces, np.int64)
    ua = np.zeros(2, np.int64)
    uc = np.zeros(2, np.int64)

    t = 0
    while t < m:
        f = force[order[t]]
        n_touched = 0
        while t < m and force[order[t]] == f:
            b = order[t]
            t += 1
            p = piece[b]
            if p < 0:
                continue
            if not touched[p]:
                touched[p] = True
                touched_list[n_touched] = p
                n_touched += 1
            a = i[b]
            c = j[b]
            for x in (a, c):
                if parent[x] < 0:
                    parent[x] = x
                    size[x] = 0
                    if mode == SPAN_OPEN:
                        mask[x] = boundary[x]
            if mode == SPAN_WRAP:
                ra = _find_offset_kernel(parent, offset, a, ua)
                rc = _find_offset_kernel(parent, offset, c, uc)
            else:
                ra = _find_kernel(parent, a)
                rc = _find_kernel(parent, c)
            if ra == rc:
                s = size[ra]
                size[ra] = s + 1
                s2[p] += 2 * s + 1
                if s == 0:
                    ncl[p] += 1
                snew = s + 1
                if mode == SPAN_WRAP:
                    if ua[0] + image[b, 0] != uc[0] or ua[1] + image[b, 1] != uc[1]:
                        spanned[p] = True
            else:
                sa = size[ra]
                sc = size[rc]
                snew = sa + sc + 1
                s2[p] += snew * snew - sa * sa - sc * sc
                ncl[p] += 1 - (1 if sa > 0 else 0) - (1 if sc > 0 else 0)
                # union by size; the offset keeps c's image equal to a's image + the bond's
                if sa >= sc:
                    parent[rc] = ra
                    size[ra] = snew
                    root = ra
                    if mode == SPAN_WRAP:
                        offset[rc, 0] = ua[0] + image[b, 0] - uc[0]
                        offset[rc, 1] = ua[1] + image[b, 1] - uc[1]
                else:
                    parent[ra] = rc
                    size[rc] = snew
                    root = rc
                    if mode == SPAN_WRAP:
                        offset[ra, 0] = uc[0] - image[b, 0] - ua[0]
                        offset[ra, 1] = uc[1] - image[b, 1] - ua[1]
                if mode == SPAN_OPEN:
                    mk = mask[ra] | mask[rc]
                    mask[root] = mk
                    if (mk & 3) == 3 or (mk & 12) == 12:
                        spanned[p] = True
            if mode == SPAN_OPEN and ra == rc:
                mk = mask[ra]
                if (mk & 3) == 3 or (mk & 12) == 12:
                    spanned[p] = True
            if snew > smax[p]:
                smax[p] = snew
        for q in range(n_touched):
            p = touched_list[q]
            touched[p] = False
            row = start[p] + n_steps[p]
            n_steps[p] += 1
            step_force[row] = f
            s2_out[row] = s2[p]
            smax_out[row] = smax[p]
            ncl_out[row] = ncl[p]
            if spanned[p] and np.isnan(span_force[p]):
                span_force[p] = f
    return start, n_steps, step_force, s2_out, smax_out, ncl_out, force_sum, n_bonds, span_force


@njit
def _labels_kernel(order, n_kept, i, j, n_nodes):
    """Cluster id of each of the first n_kept bonds of `order` (others -1), and cluster sizes.

    Ids are compact, numbered by the first (strongest) bond of each cluster.
    """
    m = order.shape[0]
    parent = np.full(n_nodes, -1, np.int64)
    for t in range(n_kept):
        b = order[t]
        a = i[b]
        c = j[b]
        if parent[a] < 0:
            parent[a] = a
        if parent[c] < 0:
            parent[c] = c
        ra = _find_kernel(parent, a)
        rc = _find_kernel(parent, c)
        if ra != rc:
            if ra < rc:
                parent[rc] = ra
            else:
                parent[ra] = rc
    cid = np.full(n_nodes, -1, np.int64)
    labels = np.full(m, -1, np.int64)
    sizes = np.zeros(n_kept, np.int64)
    n_cl = 0
    for t in range(n_kept):
        b = order[t]
        r = _find_kernel(parent, i[b])
        if cid[r] < 0:
            cid[r] = n_cl
            n_cl += 1
        labels[b] = cid[r]
        sizes[cid[r]] += 1
    return labels, sizes[:n_cl]
