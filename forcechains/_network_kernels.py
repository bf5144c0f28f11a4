"""Private numba kernels of the force-network sweep (Newman-Ziff union-find over sorted bonds).

Plain arrays in, plain arrays out, no validation: forcechains.network validates and wraps.
Cluster size = number of bonds. Every subsystem level of one packing is swept in one pass over
one global force order: pieces nest, so the clusters inside the finest pieces (one union-find
over grains) are the clusters of every level, joined at coarser levels only through the few
bonds cut by the finer pieces (small quick-find groups per level, see _sweep_kernel).
"""

import numpy as np

from ._numba import njit, njit_inline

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


@njit_inline
def _piece_state(k, q, top, p, s2f, nclf, smaxf, corr, ncorr, gmax):
    """sum of s^2, number of clusters and largest cluster of piece q of level k (global p)."""
    s2 = corr[p]
    ncl = ncorr[p]
    smax = gmax[p]
    for fq in range(q << (top - k), (q + 1) << (top - k)):
        s2 += s2f[fq]
        ncl += nclf[fq]
        if smaxf[fq] > smax:
            smax = smaxf[fq]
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
def _span(p, k, q, top, f, span_force, known):
    """Record that piece q of level k (global p) spans at force f (first time only)."""
    lo = q << (top - k)
    if (known[lo] >> (4 * k)) & 1:
        return
    span_force[p] = f
    for fq in range(lo, (q + 1) << (top - k)):
        known[fq] |= np.int64(1) << (4 * k)


@njit_inline
def _span_plain(mk, gdep, h, top, levels, f, span_force, known):
    """Record the levels above gdep at which a base cluster with packed sides mk spans."""
    sp = (mk & (mk >> 1) | (mk >> 2) & (mk >> 3)) & _NIBBLE_ONES & ~known[h]
    sp &= ~((np.int64(1) << (4 * (gdep + 1))) - 1)
    if sp != 0:
        for k in range(gdep + 1, levels):
            if (sp >> (4 * k)) & 1:
                _span((1 << k) - 1 + (h >> (top - k)), k, h >> (top - k), top, f, span_force, known)


@njit_inline
def _merge_groups_kernel(big, small, k, groot, gnext, gfirst, gcnt, goff, dx, dy):
    """Move the base roots of group slot `small` into `big` at level k (quick-find: every
    member points at its slot), shifting their images by (dx, dy) when goff is tracked."""
    y = gfirst[small]
    for _ in range(gcnt[small]):
        groot[y, k] = big
        if goff.shape[0] > 0:
            goff[y, 0] += dx
            goff[y, 1] += dy
        y = gnext[y, k]
    # splice the two member circles
    fb = gfirst[big]
    fs = gfirst[small]
    nb = gnext[fb, k]
    gnext[fb, k] = gnext[fs, k]
    gnext[fs, k] = nb
    gcnt[big] += gcnt[small]


@njit
def _sweep_kernel(order, bi, bj, bf, bimage, depth, hid, masks, levels, wrap0, grid, thresholds, m2, m2c,
                  smax_out, ncl_out):
    """Add bonds in decreasing force order, tied forces as one step, for every piece of every
    level at once.

    One union-find over grains ("base") takes the bonds inside a finest piece; its clusters are
    the clusters of every coarser level too, except where cut bonds join them: a bond cut at the
    finest level (or, at level 0, one with a periodic image) whose finest level is d joins, at
    each level k <= d, the groups holding its two base clusters. Groups are quick-find sets of
    base roots, one slot per group, so a base root reaches its group at each level in one load;
    a base root is in groups at levels 0..gdep (a prefix: a bond of level d lies in every
    coarser level). A level's sum of s^2 and cluster count are the sums over its finest pieces
    plus a per-piece correction kept by the group events; its largest cluster is the largest
    base cluster or group. A base bond in a cluster no cut bond touches costs one union-find
    step for all levels.

    Parameters (plain arrays in the network's bond order)
    order : (m,) bond indices in order of non-increasing force; bi, bj : (m,) grains;
    bf : (m,) forces; bimage : (m, 2) bond images (needed when level 0 wraps, or when it is the
    only level) or (0, 2); depth : (m,) finest level of each bond (_prepare_kernel; 0 across
    the boundary); hid : (n,) finest piece of each grain; masks : (n,) packed side masks
    (nibble 0: level 0's own, zero unless level 0 is open); levels : number of levels;
    wrap0 : level 0 spans by wrapping (images tracked) instead of by masks;
    grid : (G,) non-decreasing thresholds in units of each piece's mean force, or (0,);
    thresholds, m2, m2c : float64, smax_out, ncl_out : int64, the step outputs: (R,) with R >=
        m * levels, or (0,) when G > 0.

    Returns, per piece in hierarchical order, start, n_steps (rows of the step outputs),
    m2g, m2cg (P, G) (the state of the last step with threshold > grid value), mean force
    (summed in bond order), n_bonds and span_force (force of the first spanning step, nan if
    none). The step outputs hold thresholds (step force / the piece's mean), m2 (sum over
    clusters but the largest of s^2, / N), m2c (the same / (n_clusters - 1), 0 below 2
    clusters), s_max and n_clusters.
    """
    m = order.shape[0]
    n = hid.shape[0]
    L = levels
    top = L - 1
    F = 1 << top
    P = (1 << L) - 1
    G = grid.shape[0]
    use_image = bimage.shape[0] > 0
    # bonds and mean force of every piece, summed in the network's bond order (a piece of
    # halve() keeps that order, so a piece swept alone gives the same bits); cut bonds per level
    n_bonds = np.zeros(P, np.int64)
    force_sum = np.zeros(P, np.float64)
    n_cut = 0
    sum0 = 0.0
    for b in range(m):
        d = depth[b]
        f = bf[b]
        sum0 += f
        if d < top:
            n_cut += d + 1
        elif top == 0 and use_image and (bimage[b, 0] != 0 or bimage[b, 1] != 0):
            n_cut += 1
        if d > 0:
            h = hid[bi[b]]
            for k in range(1, d + 1):
                p = (1 << k) - 1 + (h >> (top - k))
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
    # base union-find over grains (uint32 ids)
    bpar = np.arange(n).astype(np.uint32)
    bsize = np.zeros(n, np.int64)
    bmask = masks.copy()
    gdep = np.full(n, -1, np.int64)  # base root: in groups at levels 0..gdep
    # groups: slot of each base root per level, member circles, and per-slot size, sides
    groot = np.empty((n, L), np.int64)
    gnext = np.empty((n, L), np.int64)
    n_slots = 2 * n_cut + 1
    gsz = np.empty(n_slots, np.int64)
    gmk = np.empty(n_slots, np.int64)
    gcnt = np.empty(n_slots, np.int64)
    gfirst = np.empty(n_slots, np.int64)
    goff = np.zeros((n if wrap0 else 0, 2), np.int64)  # image of a base root in its level-0 group
    used = 0
    # per finest piece: base sums; per piece: group corrections, largest group
    s2f = np.zeros(F, np.int64)
    nclf = np.zeros(F, np.int64)
    smaxf = np.zeros(F, np.int64)
    known = np.zeros(F, np.int64)  # bit 4k: the level-k piece holding this finest piece spans
    corr = np.zeros(P, np.int64)
    ncorr = np.zeros(P, np.int64)
    gmax = np.zeros(P, np.int64)
    span_force = np.full(P, np.nan)
    n_steps = np.zeros(P, np.int64)
    m2g = np.empty((P, G), np.float64)
    m2cg = np.empty((P, G), np.float64)
    gpos = np.full(P, G - 1, np.int64)  # next grid point to fill, from the top
    cutoff = np.empty(P, np.float64)
    for p in range(P):
        cutoff[p] = _grid_cut(grid, G - 1, mean[p])
    touched = np.zeros(P, np.bool_)
    touched_list = np.empty(P, np.int64)
    n_touched = 0
    for t in range(m):
        b = order[t]
        f = bf[b]
        a = np.uint32(bi[b])
        c = np.uint32(bj[b])
        d = depth[b]
        cut = d < top or (top == 0 and use_image and (bimage[b, 0] != 0 or bimage[b, 1] != 0))
        h = hid[a]
        for k in range(d + 1):
            p = (1 << k) - 1 + (h >> (top - k))
            if G > 0:
                # grid values at or above this bond's threshold keep the state before it
                if f <= cutoff[p]:
                    thr = f / mean[p]
                    g = gpos[p]
                    if g >= 0 and grid[g] >= thr:
                        s2, ncl, smx = _piece_state(k, h >> (top - k), top, p, s2f, nclf, smaxf, corr, ncorr, gmax)
                        rest = np.float64(s2 - smx * smx)
                        v = rest / np.float64(n_bonds[p])
                        vc = rest / np.float64(ncl - 1) if ncl > 1 else 0.0
                        while g >= 0 and grid[g] >= thr:
                            m2g[p, g] = v
                            m2cg[p, g] = vc
                            g -= 1
                        gpos[p] = g
                        cutoff[p] = _grid_cut(grid, g, mean[p])
            elif not touched[p]:
                touched[p] = True
                touched_list[n_touched] = p
                n_touched += 1
        ra = _find_kernel(bpar, a)
        rc = _find_kernel(bpar, c)
        sx = bsize[ra]
        sy = bsize[rc]
        if not cut and ra == rc:
            # base bond inside a base cluster: +1 there and in its groups
            bsize[ra] = sx + 1
            s2f[h] += 2 * sx + 1
            smaxf[h] = max(smaxf[h], sx + 1)
            gx = gdep[ra]
            for k in range(gx + 1):
                p = (1 << k) - 1 + (h >> (top - k))
                g = groot[ra, k]
                S = gsz[g]
                gsz[g] = S + 1
                corr[p] += 2 * (S - sx)
                gmax[p] = max(gmax[p], S + 1)
            if sx == 0:
                # a self-loop on a lone grain: a new cluster, and its sides now count
                nclf[h] += 1
                for k in range(gx + 1):
                    ncorr[(1 << k) - 1 + (h >> (top - k))] -= 1
                _span_plain(bmask[ra], gx, h, top, L, f, span_force, known)
        elif not cut:
            # base bond joining base clusters ra and rc into z
            snew = sx + sy + 1
            df2 = snew * snew - sx * sx - sy * sy
            dfn = 1 - (1 if sx > 0 else 0) - (1 if sy > 0 else 0)
            s2f[h] += df2
            nclf[h] += dfn
            smaxf[h] = max(smaxf[h], snew)
            if sx >= sy:
                z = ra
                bpar[rc] = ra
            else:
                z = rc
                bpar[ra] = rc
            bsize[z] = snew
            mk = bmask[ra] | bmask[rc]
            bmask[z] = mk
            gx = gdep[ra]
            gy = gdep[rc]
            lo = min(gx, gy)
            hi = max(gx, gy)
            for k in range(hi + 1):
                p = (1 << k) - 1 + (h >> (top - k))
                wrap = k == 0 and wrap0
                if k <= lo:
                    # both in groups at this level
                    g = groot[ra, k]
                    g2 = groot[rc, k]
                    SG = gsz[g]
                    if g == g2:
                        S = SG + 1
                        gsz[g] = S
                        corr[p] += 2 * SG + 1 - df2
                        ncorr[p] -= dfn
                        if wrap and (goff[ra, 0] != goff[rc, 0] or goff[ra, 1] != goff[rc, 1]):
                            _span(p, k, h >> (top - k), top, f, span_force, known)
                    else:
                        SH = gsz[g2]
                        S = SG + SH + 1
                        corr[p] += S * S - SG * SG - SH * SH - df2
                        ncorr[p] += -1 - dfn
                        # a base bond has no image: rc's image becomes ra's
                        dx = goff[ra, 0] - goff[rc, 0] if wrap else 0
                        dy = goff[ra, 1] - goff[rc, 1] if wrap else 0
                        mk2 = gmk[g] | gmk[g2]
                        if gcnt[g] >= gcnt[g2]:
                            _merge_groups_kernel(g, g2, k, groot, gnext, gfirst, gcnt, goff if wrap else goff[:0], dx, dy)
                        else:
                            _merge_groups_kernel(g2, g, k, groot, gnext, gfirst, gcnt, goff if wrap else goff[:0], -dx,
                                                 -dy)
                            g = g2
                        gsz[g] = S
                        gmk[g] = mk2
                else:
                    # one in a group (o), the other (u) plain: the group takes u in
                    o = ra if gx > gy else rc
                    u = rc if gx > gy else ra
                    su = sy if gx > gy else sx
                    so = sx if gx > gy else sy
                    g = groot[o, k]
                    SG = gsz[g]
                    S = SG + su + 1
                    corr[p] += S * S - SG * SG - su * su - df2
                    ncorr[p] += (1 if so > 0 else 0) - 1
                    gsz[g] = S
                    gmk[g] |= (bmask[u] >> (4 * k)) & 15
                    if z == u:
                        groot[u, k] = g
                        fg = gfirst[g]
                        gnext[u, k] = gnext[fg, k]
                        gnext[fg, k] = u
                        gcnt[g] += 1
                        if wrap:
                            goff[u, 0] = goff[o, 0]
                            goff[u, 1] = goff[o, 1]
                gmax[p] = max(gmax[p], S)
                gm_ = gmk[g]
                if (gm_ & 3) == 3 or (gm_ & 12) == 12:
                    _span(p, k, h >> (top - k), top, f, span_force, known)
            gdep[z] = hi
            _span_plain(mk, hi, h, top, L, f, span_force, known)
        else:
            # a cut bond: joins the groups of its base clusters at levels 0..d
            ix = bimage[b, 0] if use_image else 0
            iy = bimage[b, 1] if use_image else 0
            for k in range(d + 1):
                p = (1 << k) - 1 + (h >> (top - k))
                wrap = k == 0 and wrap0
                for e in range(2):
                    x = ra if e == 0 else rc
                    if gdep[x] < k and (e == 0 or rc != ra):
                        g = used
                        used += 1
                        groot[x, k] = g
                        gnext[x, k] = x
                        gfirst[g] = x
                        gcnt[g] = 1
                        gsz[g] = bsize[x]
                        gmk[g] = 0 if wrap else (bmask[x] >> (4 * k)) & 15
                        if wrap:
                            goff[x, 0] = 0
                            goff[x, 1] = 0
                g = groot[ra, k]
                g2 = groot[rc, k]
                SG = gsz[g]
                if g == g2:
                    S = SG + 1
                    gsz[g] = S
                    corr[p] += 2 * SG + 1
                    if SG == 0:
                        ncorr[p] += 1
                    if wrap and (goff[ra, 0] + ix != goff[rc, 0] or goff[ra, 1] + iy != goff[rc, 1]):
                        _span(p, k, h >> (top - k), top, f, span_force, known)
                else:
                    SH = gsz[g2]
                    S = SG + SH + 1
                    corr[p] += S * S - SG * SG - SH * SH
                    ncorr[p] += 1 - (1 if SG > 0 else 0) - (1 if SH > 0 else 0)
                    # rc's image becomes ra's plus the bond's
                    dx = goff[ra, 0] + ix - goff[rc, 0] if wrap else 0
                    dy = goff[ra, 1] + iy - goff[rc, 1] if wrap else 0
                    mk2 = gmk[g] | gmk[g2]
                    if gcnt[g] >= gcnt[g2]:
                        _merge_groups_kernel(g, g2, k, groot, gnext, gfirst, gcnt, goff if wrap else goff[:0], dx, dy)
                    else:
                        _merge_groups_kernel(g2, g, k, groot, gnext, gfirst, gcnt, goff if wrap else goff[:0], -dx, -dy)
                        g = g2
                    gsz[g] = S
                    gmk[g] = mk2
                gmax[p] = max(gmax[p], S)
                gm_ = gmk[g]
                if (gm_ & 3) == 3 or (gm_ & 12) == 12:
                    _span(p, k, h >> (top - k), top, f, span_force, known)
            gdep[ra] = max(gdep[ra], d)
            gdep[rc] = max(gdep[rc], d)
        if G == 0 and (t + 1 == m or bf[order[t + 1]] != f):
            for i in range(n_touched):
                p = touched_list[i]
                touched[p] = False
                k = 0
                while (1 << (k + 1)) - 1 <= p:
                    k += 1
                s2, ncl, smx = _piece_state(k, p - ((1 << k) - 1), top, p, s2f, nclf, smaxf, corr, ncorr, gmax)
                rest = np.float64(s2 - smx * smx)
                row = start[p] + n_steps[p]
                thresholds[row] = f / mean[p] if mean[p] > 0.0 else 0.0  # all-zero forces: refused by the caller
                m2[row] = rest / np.float64(n_bonds[p])
                m2c[row] = rest / np.float64(ncl - 1) if ncl > 1 else 0.0
                smax_out[row] = smx
                ncl_out[row] = ncl
                n_steps[p] += 1
            n_touched = 0
    if G > 0:
        for p in range(P):
            k = 0
            while (1 << (k + 1)) - 1 <= p:
                k += 1
            s2, ncl, smx = _piece_state(k, p - ((1 << k) - 1), top, p, s2f, nclf, smaxf, corr, ncorr, gmax)
            rest = np.float64(s2 - smx * smx)
            v = rest / np.float64(n_bonds[p]) if n_bonds[p] > 0 else 0.0
            vc = rest / np.float64(ncl - 1) if ncl > 1 else 0.0
            for g in range(gpos[p] + 1):
                m2g[p, g] = v
                m2cg[p, g] = vc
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
