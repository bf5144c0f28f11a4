"""Private numba kernels of the force-network sweep (Newman-Ziff union-find over sorted bonds).

Plain arrays in, plain arrays out, no validation: forcechains.network validates and wraps.
Cluster size = number of bonds. Every subsystem level of one packing is swept in one pass over
one global force order: a grain belongs to exactly one piece per level, so one union-find table
per level over the global grain ids serves all pieces of that level without interference.
"""

import numpy as np

from ._numba import njit

# Spanning modes of _sweep_kernel.
SPAN_NONE = 0
SPAN_OPEN = 1  # boundary bit masks: 1 left, 2 right, 4 bottom, 8 top
SPAN_WRAP = 2  # periodic images of the bonds: a cycle with non-zero winding wraps the torus


# Fields of the per-grain, per-level state node[x, level, :]: parent, bonds of the cluster (at the
# root; 0 = grain in no cluster), then the image offset to the parent (SPAN_WRAP levels) or the
# sides touched (at the root, SPAN_OPEN) and the grain's piece.
_PARENT, _SIZE, _MASK, _PIECE, _OX, _OY = 0, 1, 2, 3, 2, 3


@njit
def _find_kernel(parent, x):
    """Root of x in a plain parent array, with path halving."""
    while parent[x] != x:
        parent[x] = parent[parent[x]]
        x = parent[x]
    return x


@njit
def _find_node_kernel(node, k, x):
    """Root of x at level k of the grain-state table, with path halving (no offsets)."""
    while node[x, k, 0] != x:
        node[x, k, 0] = node[node[x, k, 0], k, 0]
        x = node[x, k, 0]
    return x


@njit
def _find_offset_kernel(node, k, x, out):
    """Root of x at level k; out[:] = image of x relative to its root. Full path compression."""
    r = x
    ox = 0
    oy = 0
    while node[r, k, 0] != r:
        ox += node[r, k, _OX]
        oy += node[r, k, _OY]
        r = node[r, k, 0]
    out[0] = ox
    out[1] = oy
    # second pass: point every grain on the path at the root with its total offset
    y = x
    while y != r and node[y, k, 0] != r:
        nxt = node[y, k, 0]
        sx = node[y, k, _OX]
        sy = node[y, k, _OY]
        node[y, k, _OX] = ox
        node[y, k, _OY] = oy
        node[y, k, 0] = r
        ox -= sx
        oy -= sy
        y = nxt
    return r


@njit
def _sweep_kernel(order, bi, bj, bf, bcut, bimage, piece, n_pieces, boundary, modes, grid, thresholds, m2, m2c,
                  smax_out, ncl_out):
    """Add bonds in decreasing force order, tied forces as one step, at every level at once.

    Level 0 is one piece holding every grain; each piece of level k + 1 lies inside one piece of
    level k (the caller checks it). Then a cluster of level k + 1 lies inside one cluster of
    level k, and the level-k root of a grain is found from its level-(k+1) root: only the finest
    find walks far, the coarser ones start next to it in memory (grain-major table). Cluster
    sizes, sides and images are those of independent union-find per piece: the partition is the
    same, only the trees differ.

    Parameters (plain arrays in the network's bond order; gathered here, once)
    order : (m,) int64 bond indices in order of non-increasing force
    bi, bj : (m,) int64 grains; bf : (m,) float64 forces
    bcut : (m,) bool bonds excluded from every level >= 1 (they must include every bond with a
        non-zero image), or (0,)
    bimage : (m, 2) int64 bond images (level 0 in mode SPAN_WRAP), else any (1, 2)
    piece : (L, n_nodes) int32 piece of each grain at each level >= 1 (-1: none; row 0 ignored);
        a bond is in piece p of level k when both its grains are and it is not cut
    n_pieces : (L,) int64 pieces per level (n_pieces[0] = 1)
    boundary : (L, n_nodes) int64 side bit masks of the SPAN_OPEN levels
    modes : (L,) int64 span mode of each level (SPAN_WRAP at level 0 only)
    grid : (G,) non-decreasing thresholds in units of each piece's mean force, or (0,)
    thresholds, m2, m2c : float64, smax_out, ncl_out : int64, the step outputs, filled here:
        (R,) with R >= the total number of steps (at most m * L), or (0,) when G > 0. The caller
        allocates them (one block of memory: fewer page faults than five fresh arrays).

    Pieces are numbered globally, level by level. Fills the step arrays (rows [start, start +
    n_steps) of each piece) with thresholds (step force / the piece's mean force), m2 (sum over
    clusters but the largest of s^2, / N), m2c (the same / (n_clusters - 1), 0 below 2
    clusters), s_max and n_clusters, and returns
    start, n_steps : (P,) int64; m2g, m2cg : (P, G) m2 and m2c
    on the grid (the state of the last step with threshold > grid value; (P, 0) when G = 0);
    mean : (P,) float64 mean force (summed in decreasing force order, so a piece swept alone
    gives the same bits; 0 for a piece without bonds); n_bonds : (P,) int64; span_force : (P,)
    float64 force of the first spanning step (nan if none).
    """
    m = order.shape[0]
    n = piece.shape[1]
    L = piece.shape[0]
    G = grid.shape[0]
    use_cut = bcut.shape[0] > 0
    wrap = modes[0] == SPAN_WRAP
    base = np.zeros(L + 1, np.int64)
    for k in range(L):
        base[k + 1] = base[k] + n_pieces[k]
    P = base[L]
    node = np.zeros((n, L, 4), np.int32)
    for x in range(n):
        for k in range(L):
            node[x, k, _PARENT] = x
            if k > 0:
                node[x, k, _PIECE] = piece[k, x]
            if modes[k] == SPAN_OPEN:
                node[x, k, _MASK] = boundary[k, x]
    s2 = np.zeros(P, np.int64)
    smax = np.zeros(P, np.int64)
    ncl = np.zeros(P, np.int64)
    n_steps = np.zeros(P, np.int64)
    spanned = np.zeros(P, np.bool_)
    span_force = np.full(P, np.nan)
    touched = np.zeros(P, np.bool_)
    touched_list = np.empty(P, np.int64)
    ua = np.zeros(2, np.int64)
    uc = np.zeros(2, np.int64)
    # first pass: the finest level of each bond (levels nest: a bond in a piece of level k is in
    # the enclosing piece of every coarser level), and bonds and mean force of each piece (summed
    # in decreasing force order), so every step is written once, in final form, into its
    # piece's block of the outputs
    depth = np.zeros(m, np.int8)
    si = np.empty(m, np.int32)
    sj = np.empty(m, np.int32)
    sf = np.empty(m, np.float64)
    simage = np.zeros((m if wrap else 0, 2), np.int64)
    n_bonds = np.zeros(P, np.int64)
    force_sum = np.zeros(P, np.float64)
    for t in range(m):
        b = order[t]
        a = bi[b]
        c = bj[b]
        si[t] = a
        sj[t] = c
        sf[t] = bf[b]
        if wrap:
            simage[t, 0] = bimage[b, 0]
            simage[t, 1] = bimage[b, 1]
        d = 0
        if not (use_cut and bcut[b]):
            for k in range(1, L):
                q = node[a, k, _PIECE]
                if q < 0 or node[c, k, _PIECE] != q:
                    break
                d = k
        depth[t] = d
        for k in range(d + 1):
            p = base[k] + (node[a, k, _PIECE] if k > 0 else 0)
            n_bonds[p] += 1
            force_sum[p] += sf[t]
    mean = np.zeros(P, np.float64)
    start = np.zeros(P, np.int64)
    acc = 0
    for p in range(P):
        start[p] = acc
        acc += n_bonds[p]
        if n_bonds[p] > 0:
            mean[p] = force_sum[p] / np.float64(n_bonds[p])
    m2g = np.empty((P, G), np.float64)
    m2cg = np.empty((P, G), np.float64)
    gpos = np.full(P, G - 1, np.int64)  # next grid point to fill, from the top
    last = np.zeros(P, np.float64)  # m2 and m2c of the last step (grid mode)
    lastc = np.zeros(P, np.float64)
    n_touched = 0
    for t in range(m):
        f = sf[t]
        d = depth[t]
        # roots level by level, finest first: the level-k root of a grain is the level-k root of
        # its level-(k+1) root, so coarse finds start next to the data just touched
        ra = si[t]
        rc = sj[t]
        for k in range(L - 1, -1, -1):
            mode = modes[k]
            # grains already in one cluster of a finer level are in one cluster here: one find
            same = ra == rc
            if mode == SPAN_WRAP:
                # offsets are relative to the finer root: its cluster holds uncut bonds only
                ra = _find_offset_kernel(node, k, ra, ua)
                if same:
                    rc = ra
                    uc[0] = ua[0]
                    uc[1] = ua[1]
                else:
                    rc = _find_offset_kernel(node, k, rc, uc)
            else:
                ra = _find_node_kernel(node, k, ra)
                rc = ra if same else _find_node_kernel(node, k, rc)
            if k > d:
                continue
            p = base[k] + (node[si[t], k, _PIECE] if k > 0 else 0)
            if not touched[p]:
                touched[p] = True
                touched_list[n_touched] = p
                n_touched += 1
            if ra == rc:
                s = np.int64(node[ra, k, _SIZE])
                snew = s + 1
                node[ra, k, _SIZE] = snew
                s2[p] += 2 * s + 1
                if s == 0:
                    ncl[p] += 1
                if mode == SPAN_WRAP:
                    if ua[0] + simage[t, 0] != uc[0] or ua[1] + simage[t, 1] != uc[1]:
                        spanned[p] = True
                elif mode == SPAN_OPEN:
                    mk = node[ra, k, _MASK]
                    if (mk & 3) == 3 or (mk & 12) == 12:
                        spanned[p] = True
            else:
                sa = np.int64(node[ra, k, _SIZE])
                sc = np.int64(node[rc, k, _SIZE])
                snew = sa + sc + 1
                s2[p] += snew * snew - sa * sa - sc * sc
                ncl[p] += 1 - (1 if sa > 0 else 0) - (1 if sc > 0 else 0)
                # union by size; the offset keeps c's image equal to a's image + the bond's.
                # ra, rc stay the start points of the next coarser level (still valid there).
                if sa >= sc:
                    root = ra
                    node[rc, k, _PARENT] = ra
                    if mode == SPAN_WRAP:
                        node[rc, k, _OX] = ua[0] + simage[t, 0] - uc[0]
                        node[rc, k, _OY] = ua[1] + simage[t, 1] - uc[1]
                else:
                    root = rc
                    node[ra, k, _PARENT] = rc
                    if mode == SPAN_WRAP:
                        node[ra, k, _OX] = uc[0] - simage[t, 0] - ua[0]
                        node[ra, k, _OY] = uc[1] - simage[t, 1] - ua[1]
                node[root, k, _SIZE] = snew
                if mode == SPAN_OPEN:
                    mk = node[ra, k, _MASK] | node[rc, k, _MASK]
                    node[root, k, _MASK] = mk
                    if (mk & 3) == 3 or (mk & 12) == 12:
                        spanned[p] = True
            if snew > smax[p]:
                smax[p] = snew
        if n_touched > 0 and (t + 1 == m or sf[t + 1] != f):
            for q in range(n_touched):
                p = touched_list[q]
                touched[p] = False
                rest = np.float64(s2[p] - smax[p] * smax[p])
                thr = f / mean[p] if mean[p] > 0.0 else 0.0  # all-zero forces: refused by the caller
                v = rest / np.float64(n_bonds[p])
                vc = rest / np.float64(ncl[p] - 1) if ncl[p] > 1 else 0.0
                if G == 0:
                    row = start[p] + n_steps[p]
                    thresholds[row] = thr
                    m2[row] = v
                    m2c[row] = vc
                    smax_out[row] = smax[p]
                    ncl_out[row] = ncl[p]
                else:
                    # grid values at or above this threshold keep the state before this step
                    g = gpos[p]
                    while g >= 0 and grid[g] >= thr:
                        m2g[p, g] = last[p]
                        m2cg[p, g] = lastc[p]
                        g -= 1
                    gpos[p] = g
                    last[p] = v
                    lastc[p] = vc
                n_steps[p] += 1
                if spanned[p] and np.isnan(span_force[p]):
                    span_force[p] = f
            n_touched = 0
    for p in range(P):
        for g in range(gpos[p] + 1):
            m2g[p, g] = last[p]
            m2cg[p, g] = lastc[p]
    return start, n_steps, m2g, m2cg, mean, n_bonds, span_force


@njit
def _wrap_kernel(positions, origin, box):
    """np.mod(positions - origin, box) with results equal to box set to 0, bit for bit.

    np.mod of floats is fmod (exact) moved by +box when its sign differs from box's; done
    here in one pass instead of numpy's divmod loop (ten times slower). box > 0.
    """
    n = positions.shape[0]
    u = np.empty((n, 2), np.float64)
    for x in range(n):
        for d in range(2):
            b = box[d]
            r = np.fmod(positions[x, d] - origin[d], b)
            if r == 0.0:
                r = 0.0  # numpy returns +0 for a positive box
            elif r < 0.0:
                r += b
            u[x, d] = 0.0 if r >= b else r
    return u


@njit
def _pieces_kernel(u, box, diameter, levels):
    """Piece id of every grain at levels 1 .. levels-1 and its side masks (subsystems._level).

    u : (n, 2) wrapped positions; returns piece (levels, n) int32 (row 0: every grain in piece 0),
    boundary (levels, n) int64 (row 0 zero), with the same float operations as _level, and
    whether every grain's piece at level k lies inside its piece at level k - 1 (it does: the
    widths are the box over powers of 2, so the cell indices scale exactly; _sweep_kernel
    relies on it, so it is checked, not assumed).
    """
    n = u.shape[0]
    piece = np.zeros((levels, n), np.int32)
    boundary = np.zeros((levels, n), np.int64)
    nested = True
    for k in range(1, levels):
        nx = 2 ** ((k + 1) // 2)
        ny = 2 ** (k // 2)
        w0 = box[0] / np.float64(nx)
        w1 = box[1] / np.float64(ny)
        for x in range(n):
            c0 = min(np.int64(np.floor(u[x, 0] / w0)), nx - 1)
            c1 = min(np.int64(np.floor(u[x, 1] / w1)), ny - 1)
            piece[k, x] = c1 * nx + c0
            l0 = u[x, 0] - np.float64(c0) * w0
            l1 = u[x, 1] - np.float64(c1) * w1
            mk = 0
            if l0 < diameter:
                mk += 1
            if l0 > w0 - diameter:
                mk += 2
            if l1 < diameter:
                mk += 4
            if l1 > w1 - diameter:
                mk += 8
            boundary[k, x] = mk
            # the enclosing cell one level up: level k halved the columns (k odd) or the rows
            if k % 2 == 1:
                up = c1 * (nx >> 1) + (c0 >> 1)
            else:
                up = (c1 >> 1) * nx + c0
            if up != piece[k - 1, x]:
                nested = False
    return piece, boundary, nested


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
