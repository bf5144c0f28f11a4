"""Private numba kernels of the force-network sweep (Newman-Ziff union-find over sorted bonds).

Arrays (and namedtuples of arrays) in and out, no validation: forcechains.network validates
and wraps. Cluster size = number of bonds. Every subsystem level of one packing is swept in one
pass over one global force order: pieces nest, so the clusters inside the finest pieces (one
union-find over grains) are the clusters of every level, joined at coarser levels only through
the few bonds cut by the finer pieces (small quick-find groups per level, see _sweep_kernel).
"""

from collections import namedtuple

import numpy as np

from ._numba import njit, njit_inline, njit_no_refcount

# Spanning modes of _sweep_kernel.
SPAN_NONE = 0
SPAN_OPEN = 1  # boundary bit masks: 1 left, 2 right, 4 bottom, 8 top
SPAN_WRAP = 2  # periodic images of the bonds: a cycle with non-zero winding wraps the torus


# Pieces are numbered hierarchically inside the kernels: piece q of level k has global index
# 2^k - 1 + q, and its two halves at level k + 1 are 2q and 2q + 1; q = hid >> (levels-1-k), where
# hid is a grain's finest piece. Packed side masks hold 4 bits per level (bit 4k: left, +1 right,
# +2 bottom, +3 top of the grain's level-k piece).
_NIBBLE_ONES = 0x111111111111  # bit 4k for k < 12


@njit_inline
def _find_kernel(parent, x):
    """Root of x in a plain parent array, with path halving. Compiled per id type: with uint32
    ids numba drops its negative-index fix-up, which sits on the critical path of every find."""
    while parent[x] != x:
        parent[x] = parent[parent[x]]
        x = parent[x]
    return x


@njit
def _sort_keys_kernel(forces, bits):
    """uint64 keys whose ascending order is non-increasing force: the order-preserving bits of
    each force (complemented), with the low `bits` bits replaced by the bond index. Sorting
    these with numpy's vectorised sort is about twice as fast as np.argsort of the forces."""
    m = forces.shape[0]
    keys = np.empty(m, np.uint64)
    sign = np.uint64(1) << np.uint64(63)
    low = (np.uint64(1) << np.uint64(bits)) - np.uint64(1)
    one = np.zeros(1)
    ubits = one.view(np.uint64)
    for b in range(m):
        one[0] = forces[b] + 0.0  # -0.0 -> +0.0
        u = ubits[0]
        u = ~u if u & sign else u | sign  # ascending in the force
        keys[b] = (~u & ~low) | np.uint64(b)
    return keys


@njit
def _order_from_keys_kernel(keys, forces, bits):
    """Bond indices from sorted _sort_keys_kernel keys. Forces that agree in the kept high bits
    are put in exact non-increasing order (runs are rare and short); equal forces stay in index
    order."""
    m = keys.shape[0]
    low = (np.uint64(1) << np.uint64(bits)) - np.uint64(1)
    high = ~low
    order = np.empty(m, np.int64)
    for t in range(m):
        order[t] = np.int64(keys[t] & low)
    t = 0
    while t < m - 1:
        if (keys[t] & high) != (keys[t + 1] & high):
            t += 1
            continue
        s = t
        while t < m - 1 and (keys[t] & high) == (keys[t + 1] & high):
            t += 1
        if t - s < 32:
            for u in range(s + 1, t + 1):  # insertion sort, stable
                x = order[u]
                fx = forces[x]
                v = u - 1
                while v >= s and forces[order[v]] < fx:
                    order[v + 1] = order[v]
                    v -= 1
                order[v + 1] = x
        else:
            run = order[s:t + 1].copy()
            order[s:t + 1] = run[np.argsort(-forces[run], kind="mergesort")]
        t += 1
    return order


@njit_inline
def _wrap1(r, b):
    """np.mod(r, b) for b > 0, with a result equal to b set to 0 (as _wrap_kernel)."""
    if not (r >= 0.0 and r < b):  # already in the cell: fmod would return r itself
        r = np.fmod(r, b)
        if r < 0.0:
            r += b
    if r == 0.0:
        r = 0.0  # np.mod returns +0
    return 0.0 if r >= b else r


@njit
def _prepare_kernel(positions, origin, box, diameter, levels, bi, bj, image, cut):
    """Finest piece (hierarchical id), packed side masks of levels >= 1, and the finest level of
    every bond, in one pass (subsystems._level gives the same pieces and masks, level by level).

    positions (n, 2), origin (2,), box (2,) > 0; image (m, 2) bond images or (0, 2); cut (m,)
    bool bonds crossing the periodic boundary when image is (0, 2), else (0,).
    Returns hid (n,) int64, masks (n,) int64 (nibble 0 zero), depth (m,) int64: the finest
    level whose piece holds both grains (0 for a bond across the boundary).

    The cell of a grain at level k is its finest cell shifted right: the widths are the box over
    powers of 2, so u / w scales exactly and floor(2^s y) >> s = floor(y); the side masks use
    the float operations of _level at every level.
    """
    n = positions.shape[0]
    m = bi.shape[0]
    top = levels - 1
    xbf = levels // 2  # column bits at the finest level: level k has 2^ceil(k/2) columns
    ybf = top // 2
    nxf = 1 << xbf
    nyf = 1 << ybf
    wf0 = box[0] / np.float64(nxf)
    wf1 = box[1] / np.float64(nyf)
    w0 = np.empty(levels)
    w1 = np.empty(levels)
    e0 = np.empty(levels)  # w - diameter, as _level computes it
    e1 = np.empty(levels)
    for k in range(levels):
        w0[k] = box[0] / np.float64(1 << ((k + 1) // 2))
        w1[k] = box[1] / np.float64(1 << (k // 2))
        e0[k] = w0[k] - diameter
        e1[k] = w1[k] - diameter
    hid = np.zeros(n, np.int64)
    masks = np.zeros(n, np.int64)
    # blocks of grains, level by level inside a block (the inner loops vectorise)
    B = 256
    u0 = np.empty(B)
    u1 = np.empty(B)
    c0 = np.empty(B, np.int64)
    c1 = np.empty(B, np.int64)
    hb = np.empty(B, np.int64)
    mb = np.empty(B, np.int64)
    for lo in range(0, n, B):
        nb = min(B, n - lo)
        for i in range(nb):
            u0[i] = _wrap1(positions[lo + i, 0] - origin[0], box[0])
            u1[i] = _wrap1(positions[lo + i, 1] - origin[1], box[1])
            c0[i] = min(np.int64(u0[i] / wf0), nxf - 1)  # u >= 0: truncation is floor
            c1[i] = min(np.int64(u1[i] / wf1), nyf - 1)
            hb[i] = 0
            mb[i] = 0
        for k in range(1, levels):
            sx = xbf - (k + 1) // 2
            sy = ybf - k // 2
            odd = k % 2 == 1
            a0 = w0[k]
            a1 = w1[k]
            b0 = e0[k]
            b1 = e1[k]
            for i in range(nb):
                col = c0[i] >> sx
                row = c1[i] >> sy
                l0 = u0[i] - np.float64(col) * a0
                l1 = u1[i] - np.float64(row) * a1
                side = (np.int64(l0 < diameter) | (np.int64(l0 > b0) << 1) | (np.int64(l1 < diameter) << 2)
                        | (np.int64(l1 > b1) << 3))
                hb[i] = 2 * hb[i] + ((col if odd else row) & 1)
                mb[i] |= side << (4 * k)
        hid[lo:lo + nb] = hb[:nb]
        masks[lo:lo + nb] = mb[:nb]
    depth = np.zeros(m, np.int64)
    use_image = image.shape[0] > 0
    for b in range(m):
        if use_image:
            if image[b, 0] != 0 or image[b, 1] != 0:
                continue
        elif cut[b]:
            continue
        z = hid[bi[b]] ^ hid[bj[b]]
        d = top
        while z != 0:
            z >>= 1
            d -= 1
        depth[b] = d
    return hid, masks, depth


# ---------------------------------------------------------------- the sweep of every level

#: Bonds of _sweep_kernel, in the network's bond order: grains i, j and swept force (m,); image
#: (m, 2) (needed when level 0 wraps, or when it is the only level) or (0, 2); depth (m,) the
#: finest level of each bond (_prepare_kernel; 0 across the boundary).
SweepBonds = namedtuple("SweepBonds", ["i", "j", "force", "image", "depth"])
#: Per-step outputs of _sweep_kernel, filled in place, (R,) each with R >= m * levels, or (0,)
#: with a grid: thresholds (step force / the piece's mean), m2 (s^2 summed over the clusters but
#: the largest, / N), m2_clusters (the same / (n_clusters - 1), 0 below 2 clusters), float64;
#: s_max, n_clusters, int64.
StepColumns = namedtuple("StepColumns", ["thresholds", "m2", "m2_clusters", "s_max", "n_clusters"])
#: Per-piece results of _sweep_kernel, pieces in hierarchical order: start, n_steps (rows of
#: the step outputs); m2_grid, m2_clusters_grid (P, G), the state of the last step whose
#: threshold exceeds the grid value; mean_force (summed in bond order), n_bonds; span_force,
#: the force of the first spanning step (nan if none); span_size, the bonds of the piece's
#: largest cluster at the end of that step (nan if none).
PieceArrays = namedtuple("PieceArrays", ["start", "n_steps", "m2_grid", "m2_clusters_grid", "mean_force", "n_bonds",
                                         "span_force", "span_size"])

# The state of the sweep, one record per role.
# Per piece: n_bonds, mean force, start (first row of its step outputs), n_steps (rows so far).
_Pieces = namedtuple("_Pieces", ["n_bonds", "mean", "start", "n_steps"])
# The union-find over grains ("base"): parent, size (bonds), packed side masks of each root,
# and group_depth: a base root is in groups at levels 0..group_depth (-1: none).
_Base = namedtuple("_Base", ["parent", "size", "sides", "group_depth"])
# Groups of base roots, quick-find per level: slot (n, L) of a base root's group and next (n, L)
# member circles; per slot its size (bonds), sides (side mask at its level), count (base roots)
# and first member; image (n, 2) of a base root within its level-0 group (when level 0 wraps).
_Groups = namedtuple("_Groups", ["slot", "next", "size", "sides", "count", "first", "image"])
# Cluster sums. Per finest piece, over its base clusters: s2 (sum of s^2), n_clusters, s_max;
# per piece, what its groups change: s2_corr, n_clusters_corr, and group_max (largest group).
_Sums = namedtuple("_Sums", ["s2", "n_clusters", "s_max", "s2_corr", "n_clusters_corr", "group_max"])
# Spanning: known (F,), bit 4k set when the level-k piece holding this finest piece spans;
# force (P,), the force at which each piece first spans; size (P,), its largest cluster at the
# end of that step; pending (P,) and n_pending (1,), the pieces that first span in the current
# step (their size is read when the step's tied bonds are all in).
_Spans = namedtuple("_Spans", ["known", "force", "size", "pending", "n_pending"])
# Grid outputs: next (P,) grid point to fill, from the top; cutoff (P,) (_grid_cut); m2,
# m2_clusters (P, G).
_Grid = namedtuple("_Grid", ["next", "cutoff", "m2", "m2_clusters"])
# Everything _add_bonds changes; touched, touched_list: the pieces the current step changed.
_State = namedtuple("_State", ["base", "groups", "sums", "spans", "grid", "touched", "touched_list"])


@njit_inline
def _piece(k, h, top):
    """Global index of the level-k piece holding finest piece h."""
    return (1 << k) - 1 + (h >> (top - k))


@njit_inline
def _level(p):
    """Level of the piece of global index p."""
    k = 0
    while (1 << (k + 1)) - 1 <= p:
        k += 1
    return k


@njit_inline
def _is_cut(b, d, top, image):
    """Bond b (finest level d) is cut by the finest pieces or, with one level, has an image."""
    return d < top or (top == 0 and image.shape[0] > 0 and (image[b, 0] != 0 or image[b, 1] != 0))


@njit_inline
def _piece_state(k, q, top, p, sums):
    """sum of s^2, number of clusters and largest cluster of piece q of level k (global p)."""
    s2 = sums.s2_corr[p]
    ncl = sums.n_clusters_corr[p]
    smax = sums.group_max[p]
    for fq in range(q << (top - k), (q + 1) << (top - k)):
        s2 += sums.s2[fq]
        ncl += sums.n_clusters[fq]
        if sums.s_max[fq] > smax:
            smax = sums.s_max[fq]
    return s2, ncl, smax


@njit_inline
def _grid_cut(grid, g, mean):
    """A raw force above which f / mean > grid[g] surely holds (inf: always test exactly)."""
    if g < 0:
        return -1.0
    if grid[g] == 0.0:
        return 0.0 if mean <= 1.0 else np.inf
    c = grid[g] * mean * (1.0 + 1e-14)
    return c if (grid[g] > 1e-290 and c > 1e-290 and c < 1e300) else np.inf


@njit_inline
def _span(k, h, top, f, spans):
    """Record that the level-k piece holding finest piece h spans at force f (first time only)."""
    q = h >> (top - k)
    lo = q << (top - k)
    if (spans.known[lo] >> (4 * k)) & 1:
        return
    p = (1 << k) - 1 + q
    spans.force[p] = f
    spans.pending[spans.n_pending[0]] = p
    spans.n_pending[0] += 1
    for fq in range(lo, (q + 1) << (top - k)):
        spans.known[fq] |= np.int64(1) << (4 * k)


@njit_inline
def _span_sizes(top, sums, spans):
    """At the end of a step, the largest cluster of every piece that first spans in it."""
    for i in range(spans.n_pending[0]):
        p = spans.pending[i]
        k = _level(p)
        _, _, smax = _piece_state(k, p - ((1 << k) - 1), top, p, sums)
        spans.size[p] = np.float64(smax)
    spans.n_pending[0] = 0


@njit_inline
def _span_plain(mk, gdep, h, top, levels, f, spans):
    """Record the levels above gdep at which a base cluster with packed sides mk spans."""
    sp = (mk & (mk >> 1) | (mk >> 2) & (mk >> 3)) & _NIBBLE_ONES & ~spans.known[h]
    sp &= ~((np.int64(1) << (4 * (gdep + 1))) - 1)
    if sp != 0:
        for k in range(gdep + 1, levels):
            if (sp >> (4 * k)) & 1:
                _span(k, h, top, f, spans)


@njit_inline
def _across(sides):
    """A side mask holding two opposite sides."""
    return (sides & 3) == 3 or (sides & 12) == 12


@njit_inline
def _piece_totals(bonds, hid, top):
    """The _Pieces record (n_steps zero) and the number of (cut bond, level) joins, which
    bounds the group slots.

    Forces are summed in the network's bond order: a piece of halve() keeps that order, so a
    piece swept alone gives the same bits.
    """
    m = bonds.i.shape[0]
    P = (1 << (top + 1)) - 1
    n_bonds = np.zeros(P, np.int64)
    force_sum = np.zeros(P, np.float64)
    n_cut = 0
    sum0 = 0.0
    for b in range(m):
        d = bonds.depth[b]
        f = bonds.force[b]
        sum0 += f
        if _is_cut(b, d, top, bonds.image):
            n_cut += d + 1
        if d > 0:
            h = hid[bonds.i[b]]
            for k in range(1, d + 1):
                p = _piece(k, h, top)
                n_bonds[p] += 1
                force_sum[p] += f
    n_bonds[0] = m
    force_sum[0] = sum0
    mean = np.zeros(P, np.float64)
    start = np.zeros(P, np.int64)
    acc = 0
    for p in range(P):
        start[p] = acc
        acc += n_bonds[p]
        if n_bonds[p] > 0:
            mean[p] = force_sum[p] / np.float64(n_bonds[p])
    return _Pieces(n_bonds, mean, start, np.zeros(P, np.int64)), n_cut


@njit_inline
def _new_state(masks, levels, n_cut, wrap0, grid, mean):
    """The _State before the first bond."""
    n = masks.shape[0]
    F = 1 << (levels - 1)
    P = mean.shape[0]
    G = grid.shape[0]
    base = _Base(np.arange(n).astype(np.uint32), np.zeros(n, np.int64), masks.copy(), np.full(n, -1, np.int64))
    n_slots = 2 * n_cut + 1
    groups = _Groups(np.empty((n, levels), np.int64), np.empty((n, levels), np.int64), np.empty(n_slots, np.int64),
                     np.empty(n_slots, np.int64), np.empty(n_slots, np.int64), np.empty(n_slots, np.int64),
                     np.zeros((n if wrap0 else 0, 2), np.int64))
    sums = _Sums(np.zeros(F, np.int64), np.zeros(F, np.int64), np.zeros(F, np.int64), np.zeros(P, np.int64),
                 np.zeros(P, np.int64), np.zeros(P, np.int64))
    spans = _Spans(np.zeros(F, np.int64), np.full(P, np.nan), np.full(P, np.nan), np.empty(P, np.int64),
                   np.zeros(1, np.int64))
    cutoff = np.empty(P, np.float64)
    for p in range(P):
        cutoff[p] = _grid_cut(grid, G - 1, mean[p])
    gridded = _Grid(np.full(P, G - 1, np.int64), cutoff, np.empty((P, G), np.float64), np.empty((P, G), np.float64))
    return _State(base, groups, sums, spans, gridded, np.zeros(P, np.bool_), np.empty(P, np.int64))


@njit_inline
def _grid_before_bond(f, h, d, top, grid, pieces, sums, gridded):
    """Give the grid points at or above f / mean of every piece holding the bond (levels 0..d)
    the state before it."""
    for k in range(d + 1):
        p = _piece(k, h, top)
        if f <= gridded.cutoff[p]:
            thr = f / pieces.mean[p]
            g = gridded.next[p]
            if g >= 0 and grid[g] >= thr:
                s2, ncl, smx = _piece_state(k, h >> (top - k), top, p, sums)
                rest = np.float64(s2 - smx * smx)
                v = rest / np.float64(pieces.n_bonds[p])
                vc = rest / np.float64(ncl - 1) if ncl > 1 else 0.0
                while g >= 0 and grid[g] >= thr:
                    gridded.m2[p, g] = v
                    gridded.m2_clusters[p, g] = vc
                    g -= 1
                gridded.next[p] = g
                gridded.cutoff[p] = _grid_cut(grid, g, pieces.mean[p])


@njit
def _grid_after_last(top, grid, pieces, sums, gridded):
    """Give the grid points below every threshold of a piece its final state."""
    for p in range(pieces.n_bonds.shape[0]):
        k = _level(p)
        s2, ncl, smx = _piece_state(k, p - ((1 << k) - 1), top, p, sums)
        rest = np.float64(s2 - smx * smx)
        v = rest / np.float64(pieces.n_bonds[p]) if pieces.n_bonds[p] > 0 else 0.0
        vc = rest / np.float64(ncl - 1) if ncl > 1 else 0.0
        for g in range(gridded.next[p] + 1):
            gridded.m2[p, g] = v
            gridded.m2_clusters[p, g] = vc


@njit_inline
def _touch(h, d, top, touched, touched_list, n_touched):
    """Note the pieces holding the bond (levels 0..d) as changed by this step; returns their count."""
    for k in range(d + 1):
        p = _piece(k, h, top)
        if not touched[p]:
            touched[p] = True
            touched_list[n_touched] = p
            n_touched += 1
    return n_touched


@njit_inline
def _write_steps(f, top, touched, touched_list, n_touched, pieces, sums, steps):
    """One row of step outputs for every piece the step at force f changed."""
    for i in range(n_touched):
        p = touched_list[i]
        touched[p] = False
        k = _level(p)
        s2, ncl, smx = _piece_state(k, p - ((1 << k) - 1), top, p, sums)
        rest = np.float64(s2 - smx * smx)
        row = pieces.start[p] + pieces.n_steps[p]
        mean = pieces.mean[p]
        steps.thresholds[row] = f / mean if mean > 0.0 else 0.0  # all-zero forces: refused by the caller
        steps.m2[row] = rest / np.float64(pieces.n_bonds[p])
        steps.m2_clusters[row] = rest / np.float64(ncl - 1) if ncl > 1 else 0.0
        steps.s_max[row] = smx
        steps.n_clusters[row] = ncl
        pieces.n_steps[p] += 1


@njit_inline
def _merge_groups(big, small, k, groups, track_image, dx, dy):
    """Move the base roots of group slot `small` into `big` at level k (quick-find: every
    member points at its slot), shifting their images by (dx, dy) when tracked."""
    y = groups.first[small]
    for _ in range(groups.count[small]):
        groups.slot[y, k] = big
        if track_image:
            groups.image[y, 0] += dx
            groups.image[y, 1] += dy
        y = groups.next[y, k]
    # splice the two member circles
    fb = groups.first[big]
    fs = groups.first[small]
    nb = groups.next[fb, k]
    groups.next[fb, k] = groups.next[fs, k]
    groups.next[fs, k] = nb
    groups.count[big] += groups.count[small]


@njit_inline
def _open_group(x, k, g, wrap, base, groups):
    """Group slot g at level k, holding base root x alone."""
    groups.slot[x, k] = g
    groups.next[x, k] = x
    groups.first[g] = x
    groups.count[g] = 1
    groups.size[g] = base.size[x]
    groups.sides[g] = 0 if wrap else (base.sides[x] >> (4 * k)) & 15
    if wrap:
        groups.image[x, 0] = 0
        groups.image[x, 1] = 0


@njit_inline
def _join_groups(k, h, top, ra, rc, ix, iy, wrap, df2, dfn, groups, sums):
    """Join, at level k, the groups of base roots ra and rc through one bond (image (ix, iy)
    from ra to rc), given the change df2 of sum s^2 and dfn of the cluster count that the
    finest piece already counts. Returns the joined group's slot, and whether the bond closes a
    cycle that winds the torus."""
    p = _piece(k, h, top)
    g = groups.slot[ra, k]
    g2 = groups.slot[rc, k]
    SG = groups.size[g]
    winds = False
    if g == g2:
        S = SG + 1
        groups.size[g] = S
        sums.s2_corr[p] += 2 * SG + 1 - df2
        sums.n_clusters_corr[p] += (1 if SG == 0 else 0) - dfn
        winds = wrap and (groups.image[ra, 0] + ix != groups.image[rc, 0]
                          or groups.image[ra, 1] + iy != groups.image[rc, 1])
    else:
        SH = groups.size[g2]
        S = SG + SH + 1
        sums.s2_corr[p] += S * S - SG * SG - SH * SH - df2
        sums.n_clusters_corr[p] += 1 - (1 if SG > 0 else 0) - (1 if SH > 0 else 0) - dfn
        # rc's image becomes ra's plus the bond's
        dx = groups.image[ra, 0] + ix - groups.image[rc, 0] if wrap else 0
        dy = groups.image[ra, 1] + iy - groups.image[rc, 1] if wrap else 0
        sides = groups.sides[g] | groups.sides[g2]
        if groups.count[g] < groups.count[g2]:
            g, g2, dx, dy = g2, g, -dx, -dy  # the group with more base roots takes the other in
        _merge_groups(g, g2, k, groups, wrap, dx, dy)
        groups.size[g] = S
        groups.sides[g] = sides
    sums.group_max[p] = max(sums.group_max[p], S)
    return g, winds


@njit_inline
def _group_takes_cluster(k, h, top, o, u, su, so, z, df2, wrap, base, groups, sums):
    """At level k, the group of base root o takes in base cluster u (in no group at this
    level; so, su: the bonds of o and u) through a base bond that made z their root. Returns
    the group's slot."""
    p = _piece(k, h, top)
    g = groups.slot[o, k]
    SG = groups.size[g]
    S = SG + su + 1
    sums.s2_corr[p] += S * S - SG * SG - su * su - df2
    sums.n_clusters_corr[p] += (1 if so > 0 else 0) - 1
    sums.group_max[p] = max(sums.group_max[p], S)
    groups.size[g] = S
    groups.sides[g] |= (base.sides[u] >> (4 * k)) & 15
    if z == u:
        # the new base root joins the group's member circle
        groups.slot[u, k] = g
        fg = groups.first[g]
        groups.next[u, k] = groups.next[fg, k]
        groups.next[fg, k] = u
        groups.count[g] += 1
        if wrap:
            groups.image[u, 0] = groups.image[o, 0]
            groups.image[u, 1] = groups.image[o, 1]
    return g


@njit_inline
def _add_bond_in_cluster(r, h, f, top, levels, base, groups, sums, spans):
    """A base bond inside base cluster r: one more bond there and in its groups; on a lone
    grain (a self-loop) a new cluster, whose sides now count."""
    sx = base.size[r]
    base.size[r] = sx + 1
    sums.s2[h] += 2 * sx + 1
    sums.s_max[h] = max(sums.s_max[h], sx + 1)
    gx = base.group_depth[r]
    for k in range(gx + 1):
        p = _piece(k, h, top)
        g = groups.slot[r, k]
        S = groups.size[g]
        groups.size[g] = S + 1
        sums.s2_corr[p] += 2 * (S - sx)
        sums.group_max[p] = max(sums.group_max[p], S + 1)
    if sx == 0:
        sums.n_clusters[h] += 1
        for k in range(gx + 1):
            sums.n_clusters_corr[_piece(k, h, top)] -= 1
        _span_plain(base.sides[r], gx, h, top, levels, f, spans)


@njit_inline
def _join_base_clusters(ra, rc, h, f, top, levels, wrap0, base, groups, sums, spans):
    """A base bond joining base clusters ra and rc: union by size, then their groups join at
    the levels where both are in one, and one's group takes the other in where only it is."""
    sx = base.size[ra]
    sy = base.size[rc]
    snew = sx + sy + 1
    df2 = snew * snew - sx * sx - sy * sy
    dfn = 1 - (1 if sx > 0 else 0) - (1 if sy > 0 else 0)
    sums.s2[h] += df2
    sums.n_clusters[h] += dfn
    sums.s_max[h] = max(sums.s_max[h], snew)
    if sx >= sy:
        z = ra
        base.parent[rc] = ra
    else:
        z = rc
        base.parent[ra] = rc
    base.size[z] = snew
    mk = base.sides[ra] | base.sides[rc]
    base.sides[z] = mk
    gx = base.group_depth[ra]
    gy = base.group_depth[rc]
    lo = min(gx, gy)
    hi = max(gx, gy)
    for k in range(lo + 1):  # a base bond has no image
        g, winds = _join_groups(k, h, top, ra, rc, 0, 0, k == 0 and wrap0, df2, dfn, groups, sums)
        if winds or _across(groups.sides[g]):
            _span(k, h, top, f, spans)
    o, u, su, so = (ra, rc, sy, sx) if gx > gy else (rc, ra, sx, sy)
    for k in range(lo + 1, hi + 1):
        g = _group_takes_cluster(k, h, top, o, u, su, so, z, df2, k == 0 and wrap0, base, groups, sums)
        if _across(groups.sides[g]):
            _span(k, h, top, f, spans)
    base.group_depth[z] = hi
    _span_plain(mk, hi, h, top, levels, f, spans)


@njit_inline
def _add_cut_bond(ra, rc, d, h, f, ix, iy, top, wrap0, used, base, groups, sums, spans):
    """A cut bond (image (ix, iy)) joins the groups of base roots ra and rc at levels 0..d,
    opening a group for a root that has none there yet. Returns the group slots used."""
    for k in range(d + 1):
        wrap = k == 0 and wrap0
        if base.group_depth[ra] < k:
            _open_group(ra, k, used, wrap, base, groups)
            used += 1
        if base.group_depth[rc] < k and rc != ra:
            _open_group(rc, k, used, wrap, base, groups)
            used += 1
        g, winds = _join_groups(k, h, top, ra, rc, ix, iy, wrap, 0, 0, groups, sums)
        if winds or _across(groups.sides[g]):
            _span(k, h, top, f, spans)
    base.group_depth[ra] = max(base.group_depth[ra], d)
    base.group_depth[rc] = max(base.group_depth[rc], d)
    return used


@njit_no_refcount
def _add_bonds(order, bonds, hid, top, wrap0, grid, pieces, state, steps):
    """The sweep proper: every bond in force order into `state`, with per-step outputs at the
    end of each step of tied forces, or grid points filled before each bond."""
    base, groups, sums, spans, gridded = state.base, state.groups, state.sums, state.spans, state.grid
    touched, touched_list = state.touched, state.touched_list
    m = order.shape[0]
    G = grid.shape[0]
    use_image = bonds.image.shape[0] > 0
    used = 0  # group slots
    n_touched = 0
    for t in range(m):
        b = order[t]
        f = bonds.force[b]
        a = np.uint32(bonds.i[b])
        c = np.uint32(bonds.j[b])
        d = bonds.depth[b]
        h = hid[a]
        if G > 0:
            _grid_before_bond(f, h, d, top, grid, pieces, sums, gridded)
        else:
            n_touched = _touch(h, d, top, touched, touched_list, n_touched)
        ra = _find_kernel(base.parent, a)
        rc = _find_kernel(base.parent, c)
        if _is_cut(b, d, top, bonds.image):
            ix = bonds.image[b, 0] if use_image else 0
            iy = bonds.image[b, 1] if use_image else 0
            used = _add_cut_bond(ra, rc, d, h, f, ix, iy, top, wrap0, used, base, groups, sums, spans)
        elif ra == rc:
            _add_bond_in_cluster(ra, h, f, top, top + 1, base, groups, sums, spans)
        else:
            _join_base_clusters(ra, rc, h, f, top, top + 1, wrap0, base, groups, sums, spans)
        if G == 0 and (t + 1 == m or bonds.force[order[t + 1]] != f):
            _write_steps(f, top, touched, touched_list, n_touched, pieces, sums, steps)
            n_touched = 0
        if spans.n_pending[0] > 0 and (t + 1 == m or bonds.force[order[t + 1]] != f):
            _span_sizes(top, sums, spans)


@njit
def _sweep_kernel(order, bonds, hid, masks, levels, wrap0, grid, steps):
    """Add bonds in decreasing force order, tied forces as one step, for every piece of every
    level at once.

    One union-find over grains ("base") takes the bonds inside a finest piece; its clusters are
    the clusters of every coarser level too, except where cut bonds join them: a bond cut at the
    finest level (or, at level 0, one with a periodic image) whose finest level is d joins, at
    each level k <= d, the groups holding its two base clusters. Groups are quick-find sets of
    base roots, one slot per group, so a base root reaches its group at each level in one load;
    a base root is in groups at levels 0..group_depth (a prefix: a bond of level d lies in every
    coarser level). A level's sum of s^2 and cluster count are the sums over its finest pieces
    plus a per-piece correction kept by the group events; its largest cluster is the largest
    base cluster or group. A base bond in a cluster no cut bond touches costs one union-find
    step for all levels.

    order : (m,) bond indices in order of non-increasing force; bonds : SweepBonds; hid : (n,)
    finest piece of each grain; masks : (n,) packed side masks (nibble 0: level 0's own, zero
    unless level 0 is open); levels : number of levels; wrap0 : level 0 spans by wrapping
    (images tracked) instead of by masks; grid : (G,) non-decreasing thresholds in units of each
    piece's mean force, or (0,) for per-step outputs; steps : StepColumns, written when G = 0.
    Returns PieceArrays. (_piece_totals, _new_state and _add_bonds are inlined here: as in one
    function, the optimiser sees that the state arrays are distinct allocations.)
    """
    top = levels - 1
    pieces, n_cut = _piece_totals(bonds, hid, top)
    state = _new_state(masks, levels, n_cut, wrap0, grid, pieces.mean)
    _add_bonds(order, bonds, hid, top, wrap0, grid, pieces, state, steps)
    if grid.shape[0] > 0:
        _grid_after_last(top, grid, pieces, state.sums, state.grid)
    return PieceArrays(pieces.start, pieces.n_steps, state.grid.m2, state.grid.m2_clusters, pieces.mean,
                       pieces.n_bonds, state.spans.force, state.spans.size)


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
