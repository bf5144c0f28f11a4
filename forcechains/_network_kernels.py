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


# Columns of the per-grain state: one row per grain keeps a find() on one cache line.
_PARENT, _SIZE, _MASK, _PIECE, _OX, _OY = 0, 1, 2, 3, 4, 5


@njit
def _find_kernel(parent, x):
    """Root of x in a plain parent array, with path halving."""
    while parent[x] != x:
        parent[x] = parent[parent[x]]
        x = parent[x]
    return x


@njit
def _find_node_kernel(node, x):
    """Root of x in the grain-state table, with path halving (no offsets)."""
    while node[x, 0] != x:
        node[x, 0] = node[node[x, 0], 0]
        x = node[x, 0]
    return x


@njit
def _find_offset_kernel(node, x, out):
    """Root of x; out[:] = image of x relative to its root. Full path compression."""
    r = x
    ox = 0
    oy = 0
    while node[r, 0] != r:
        ox += node[r, 4]
        oy += node[r, 5]
        r = node[r, 0]
    out[0] = ox
    out[1] = oy
    # second pass: point every grain on the path at the root with its total offset
    y = x
    while y != r and node[y, 0] != r:
        nxt = node[y, 0]
        sx = node[y, 4]
        sy = node[y, 5]
        node[y, 4] = ox
        node[y, 5] = oy
        node[y, 0] = r
        ox -= sx
        oy -= sy
        y = nxt
    return r


@njit
def _sweep_kernel(si, sj, sf, scut, simage, node_piece, n_pieces, boundary, mode):
    """Add bonds in decreasing force order, tied forces as one step, per piece.

    Parameters (plain arrays, bonds already in decreasing force order)
    si, sj : (m,) int64 grains; sf : (m,) float64 forces, non-increasing
    scut : (m,) bool bonds excluded from every piece (crossing the periodic boundary), or (0,)
    simage : (m, 2) int64 bond images (mode SPAN_WRAP), else any (1, 2)
    node_piece : (n_nodes,) int32 piece of each grain (-1: none); a bond is in piece p when
        both its grains are and it is not cut
    boundary : (n_nodes,) int64 side bit masks (mode SPAN_OPEN), else any (1,)

    Returns
    start, n_steps : (n_pieces,) int64 rows [start, start + n_steps) of each piece in the step
    arrays; thresholds (step force / the piece's mean force), m2 (sum over clusters but the
    largest of s^2, / N), m2c (the same / (n_clusters - 1), 0 below 2 clusters) : float64, and
    s_max, n_clusters : int64 step arrays; mean : (n_pieces,) float64 mean force (summed in
    decreasing force order, so a piece swept alone gives the same bits; 0 for a piece without
    bonds); n_bonds : (n_pieces,) int64; span_force : (n_pieces,) float64 force of the first
    spanning step (nan if none).
    """
    m = si.shape[0]
    n = node_piece.shape[0]
    use_cut = scut.shape[0] > 0
    # grain state: parent, bonds of the cluster (at the root; 0 = grain in no cluster), sides
    # touched (at the root), piece, image offset to the parent (x, y)
    # rows of 16 or 32 bytes stay inside one cache line
    node = np.zeros((n, 8 if mode == SPAN_WRAP else 4), np.int32)
    for x in range(n):
        node[x, _PARENT] = x
        node[x, _PIECE] = node_piece[x]
        if mode == SPAN_OPEN:
            node[x, _MASK] = boundary[x]
    s2 = np.zeros(n_pieces, np.int64)
    smax = np.zeros(n_pieces, np.int64)
    ncl = np.zeros(n_pieces, np.int64)
    n_steps = np.zeros(n_pieces, np.int64)
    spanned = np.zeros(n_pieces, np.bool_)
    span_force = np.full(n_pieces, np.nan)
    touched = np.zeros(n_pieces, np.bool_)
    touched_list = np.empty(n_pieces, np.int64)
    ua = np.zeros(2, np.int64)
    uc = np.zeros(2, np.int64)
    # first pass: bonds and mean force of each piece (summed in decreasing force order), so
    # every step is written once, in final form, into its piece's block of the outputs
    n_bonds = np.zeros(n_pieces, np.int64)
    force_sum = np.zeros(n_pieces, np.float64)
    for t in range(m):
        p = node[si[t], _PIECE]
        if p >= 0 and node[sj[t], _PIECE] == p and not (use_cut and scut[t]):
            n_bonds[p] += 1
            force_sum[p] += sf[t]
    mean = np.zeros(n_pieces, np.float64)
    start = np.zeros(n_pieces, np.int64)
    acc = 0
    for p in range(n_pieces):
        start[p] = acc
        acc += n_bonds[p]
        if n_bonds[p] > 0:
            mean[p] = force_sum[p] / np.float64(n_bonds[p])
    thresholds = np.empty(acc, np.float64)
    m2 = np.empty(acc, np.float64)
    m2c = np.empty(acc, np.float64)
    smax_out = np.empty(acc, np.int64)
    ncl_out = np.empty(acc, np.int64)
    n_touched = 0
    for t in range(m):
        f = sf[t]
        a = si[t]
        c = sj[t]
        p = node[a, _PIECE]
        if p >= 0 and node[c, _PIECE] == p and not (use_cut and scut[t]):
            if not touched[p]:
                touched[p] = True
                touched_list[n_touched] = p
                n_touched += 1
            if mode == SPAN_WRAP:
                ra = _find_offset_kernel(node, a, ua)
                rc = _find_offset_kernel(node, c, uc)
            else:
                ra = _find_node_kernel(node, a)
                rc = _find_node_kernel(node, c)
            if ra == rc:
                s = np.int64(node[ra, _SIZE])
                snew = s + 1
                node[ra, _SIZE] = snew
                s2[p] += 2 * s + 1
                if s == 0:
                    ncl[p] += 1
                if mode == SPAN_WRAP:
                    if ua[0] + simage[t, 0] != uc[0] or ua[1] + simage[t, 1] != uc[1]:
                        spanned[p] = True
                elif mode == SPAN_OPEN:
                    mk = node[ra, _MASK]
                    if (mk & 3) == 3 or (mk & 12) == 12:
                        spanned[p] = True
            else:
                sa = np.int64(node[ra, _SIZE])
                sc = np.int64(node[rc, _SIZE])
                snew = sa + sc + 1
                s2[p] += snew * snew - sa * sa - sc * sc
                ncl[p] += 1 - (1 if sa > 0 else 0) - (1 if sc > 0 else 0)
                # union by size; the offset keeps c's image equal to a's image + the bond's
                if sa >= sc:
                    root = ra
                    node[rc, _PARENT] = ra
                    if mode == SPAN_WRAP:
                        node[rc, _OX] = ua[0] + simage[t, 0] - uc[0]
                        node[rc, _OY] = ua[1] + simage[t, 1] - uc[1]
                else:
                    root = rc
                    node[ra, _PARENT] = rc
                    if mode == SPAN_WRAP:
                        node[ra, _OX] = uc[0] - simage[t, 0] - ua[0]
                        node[ra, _OY] = uc[1] - simage[t, 1] - ua[1]
                node[root, _SIZE] = snew
                if mode == SPAN_OPEN:
                    mk = node[ra, _MASK] | node[rc, _MASK]
                    node[root, _MASK] = mk
                    if (mk & 3) == 3 or (mk & 12) == 12:
                        spanned[p] = True
            if snew > smax[p]:
                smax[p] = snew
        if n_touched > 0 and (t + 1 == m or sf[t + 1] != f):
            for q in range(n_touched):
                p = touched_list[q]
                touched[p] = False
                row = start[p] + n_steps[p]
                n_steps[p] += 1
                rest = np.float64(s2[p] - smax[p] * smax[p])
                thresholds[row] = f / mean[p] if mean[p] > 0.0 else 0.0  # all-zero forces: refused by the caller
                m2[row] = rest / np.float64(n_bonds[p])
                m2c[row] = rest / np.float64(ncl[p] - 1) if ncl[p] > 1 else 0.0
                smax_out[row] = smax[p]
                ncl_out[row] = ncl[p]
                if spanned[p] and np.isnan(span_force[p]):
                    span_force[p] = f
            n_touched = 0
    return start, n_steps, thresholds, m2, m2c, smax_out, ncl_out, mean, n_bonds, span_force


@njit
def _labels_kernel(order, n_kept, i, j, n_nodes):
    """Cluster id of each of the first n_kept bonds of `order` (others -1), and cluster sizes.

    Ids are compact, numbered by the first (strongest) bond of each cluster.
    """
    m = order.shape[0]
    parent = np.arange(n_nodes).astype(np.int32)
    for t in range(n_kept):
        b = order[t]
        a = i[b]
        c = j[b]
        ra = _find_kernel(parent, a)
        rc = _find_kernel(parent, c)
        if ra != rc:
            # union by index keeps the kernel short; path halving keeps finds cheap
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
