"""Sparse LDL^T of the packing Hessian in 2x2 blocks (one block row per grain), in numba.

The Newton polish (fire.py) needs, for the Hessian H of the load-bearing network, solves with
H and a proof of its inertia: H = L D L^T without pivoting exists with every pivot > 0 exactly
when H is positive definite (Sylvester), so the first pivot <= 0 ends the factorisation and
says the state is not a stable minimum.

Memory is what this module is for: the factor holds, per nonzero 2x2 block of L, four float64
and one int32 index (36 bytes), and nothing else of size nnz(L); the matrix is assembled as
its upper block triangle (one block per bond, three float64 since a bond's block is
symmetric). A scalar LU of the same matrix stores L and U and per entry a 4-byte index.

Ordering: geometric nested dissection (George, SIAM J. Numer. Anal. 10, 345 (1973)) of the
bond graph with the grain positions. A set of grains is split at the median of x or of y,
whichever gives the smaller separator: the grains of one side that have a bond to the other
side (the smaller such set of the two sides). Both halves are ordered first, recursively, then
the separator. Separators are defined on the graph, not by lines, so the periodic cell needs
no special case (the first cut of the torus is two lines, found as such). In 2D this bounds
the fill by O(N log N) and the work by O(N^1.5).

Factorisation: the up-looking algorithm of Davis' LDL (ACM TOMS 31, 587 (2005)) on blocks:
elimination tree and column counts first (the exact size of L), then row k of L by a sparse
triangular solve whose pattern is the reach of row k of A in the elimination tree.
"""
from typing import NamedTuple

import numpy as np

from .._numba import njit

#: sets of at most this many grains are not split further
LEAF = 8


@njit
def _adjacency_kernel(m, a, b):
    """CSR adjacency (ptr, idx) of the graph on 0..m-1 with edges (a[e], b[e]) (a != b)."""
    deg = np.zeros(m + 1, dtype=np.int64)
    for e in range(a.shape[0]):
        deg[a[e] + 1] += 1
        deg[b[e] + 1] += 1
    for v in range(m):
        deg[v + 1] += deg[v]
    idx = np.empty(deg[m], dtype=np.int32)
    fill = deg[:m].copy()
    for e in range(a.shape[0]):
        idx[fill[a[e]]] = b[e]
        fill[a[e]] += 1
        idx[fill[b[e]]] = a[e]
        fill[b[e]] += 1
    return deg, idx


@njit
def _boundary(order, lo, hi, side, part, label, ptr, idx, s):
    """Number of grains of order[lo:hi] on side s with a neighbour in the set on the other side."""
    count = 0
    for t in range(lo, hi):
        v = order[t]
        if side[v] != s:
            continue
        for q in range(ptr[v], ptr[v + 1]):
            u = idx[q]
            if part[u] == label and side[u] != s:
                count += 1
                break
    return count


@njit
def _split(xy, order, lo, hi, d, side):
    """Mark side[v] = (xy[v, d] >= median) over order[lo:hi]; False if one side is empty."""
    vals = np.empty(hi - lo)
    for t in range(lo, hi):
        vals[t - lo] = xy[order[t], d]
    med = np.median(vals)
    ones = 0
    for t in range(lo, hi):
        v = order[t]
        side[v] = 1 if xy[v, d] >= med else 0
        ones += side[v]
    return 0 < ones < hi - lo


@njit
def _nested_dissection_kernel(xy, ptr, idx, leaf=LEAF):
    """Elimination order (int64 (m,)) of the graph (ptr, idx) on grains at positions xy (m, 2)."""
    m = xy.shape[0]
    order = np.arange(m)
    part = np.zeros(m, dtype=np.int64)
    side = np.zeros(m, dtype=np.int8)
    sep = np.zeros(m, dtype=np.int8)
    buf = np.empty(m, dtype=np.int64)
    # depth-first: each popped set pushes at most two smaller ones
    stack = np.empty((m + 2, 2), dtype=np.int64)
    stack[0, 0] = 0
    stack[0, 1] = m
    top = 1
    label = 0
    while top > 0:
        top -= 1
        lo = stack[top, 0]
        hi = stack[top, 1]
        if hi - lo <= leaf:
            continue
        label += 1
        for t in range(lo, hi):
            part[order[t]] = label
        best = hi - lo + 1
        best_d = -1
        best_s = 0
        for d in range(2):
            if not _split(xy, order, lo, hi, d, side):
                continue
            for s in range(2):
                count = _boundary(order, lo, hi, side, part, label, ptr, idx, s)
                if count < best:
                    best = count
                    best_d = d
                    best_s = s
        if best_d < 0:
            continue
        _split(xy, order, lo, hi, best_d, side)
        for t in range(lo, hi):
            v = order[t]
            sep[v] = 0
            if side[v] != best_s:
                continue
            for q in range(ptr[v], ptr[v + 1]):
                u = idx[q]
                if part[u] == label and side[u] != best_s:
                    sep[v] = 1
                    break
        # order[lo:hi] becomes [side 0 | side 1 | separator], each in its previous order
        w = lo
        for s in range(2):
            start = w
            for t in range(lo, hi):
                v = order[t]
                if sep[v] == 0 and side[v] == s:
                    buf[w] = v
                    w += 1
            if w > start:
                stack[top, 0] = start
                stack[top, 1] = w
                top += 1
        for t in range(lo, hi):
            v = order[t]
            if sep[v] == 1:
                buf[w] = v
                w += 1
        for t in range(lo, hi):
            order[t] = buf[t]
    return order


@njit
def _assemble_kernel(rank, pi, pj, bond, force, stiff, length, normal, m):
    """Upper block triangle of the Hessian of U in elimination order.

    rank[g] is the elimination position of grain g (-1: no degree of freedom, pinned or
    rattler). Listed pair q (pi[q], pj[q]) with bond[q] contributes the symmetric block
    K = k n n^T - (F / l)(1 - n n^T) (k = dF/dn, n the unit normal), added to both diagonal
    blocks and subtracted from the (i, j) blocks; a grain's bond to its own image adds nothing.
    Returns (ptr (m+1,), row int32 (nnz,), val (nnz, 3): the blocks above the diagonal by column
    as (a00, a01, a11), several images of one pair as separate entries) and diag (m, 3).
    """
    diag = np.zeros((m, 3))
    ptr = np.zeros(m + 1, dtype=np.int64)
    for q in range(pi.shape[0]):
        i = pi[q]
        j = pj[q]
        if not bond[q] or i == j:
            continue
        ri = rank[i]
        rj = rank[j]
        if ri >= 0 and rj >= 0:
            ptr[max(ri, rj) + 1] += 1
    for k in range(m):
        ptr[k + 1] += ptr[k]
    row = np.empty(ptr[m], dtype=np.int32)
    val = np.empty((ptr[m], 3))
    fill = ptr[:m].copy()
    for q in range(pi.shape[0]):
        i = pi[q]
        j = pj[q]
        if not bond[q] or i == j:
            continue
        nx = normal[q, 0]
        ny = normal[q, 1]
        t = force[q] / length[q]
        kxx = stiff[q] * nx * nx - t * (1.0 - nx * nx)
        kyy = stiff[q] * ny * ny - t * (1.0 - ny * ny)
        kxy = (stiff[q] + t) * nx * ny
        ri = rank[i]
        rj = rank[j]
        for r in (ri, rj):
            if r >= 0:
                diag[r, 0] += kxx
                diag[r, 1] += kxy
                diag[r, 2] += kyy
        if ri >= 0 and rj >= 0:
            col = max(ri, rj)
            p = fill[col]
            fill[col] += 1
            row[p] = min(ri, rj)
            val[p, 0] = -kxx
            val[p, 1] = -kxy
            val[p, 2] = -kyy
    return ptr, row, val, diag


@njit
def _factor_kernel(ptr, row, val, diag):
    """Block LDL^T of the matrix from `_assemble_kernel`: (ok, Lp, Li, Lx, Dinv).

    L is stored by block column without its unit diagonal: column i holds the blocks L_ki
    (k > i, rows Li[Lp[i]:Lp[i+1]], each [[l00, l01], [l10, l11]] as Lx[p, 0:4]); Dinv[k] holds
    the inverse of the 2x2 pivot block as (e00, e01, e11). ok is False, and the factor
    incomplete, at the first scalar pivot that is not > 0 (H not positive definite).
    """
    m = diag.shape[0]
    parent = np.empty(m, dtype=np.int64)
    flag = np.empty(m, dtype=np.int64)
    count = np.zeros(m, dtype=np.int64)
    # elimination tree and the number of blocks in each column of L
    for k in range(m):
        parent[k] = -1
        flag[k] = k
        for p in range(ptr[k], ptr[k + 1]):
            i = row[p]
            while flag[i] != k:
                if parent[i] == -1:
                    parent[i] = k
                count[i] += 1
                flag[i] = k
                i = parent[i]
    lp = np.zeros(m + 1, dtype=np.int64)
    for k in range(m):
        lp[k + 1] = lp[k] + count[k]
    li = np.empty(lp[m], dtype=np.int32)
    lx = np.empty((lp[m], 4))
    dinv = np.zeros((m, 3))
    y = np.zeros((m, 4))
    pattern = np.empty(m, dtype=np.int64)
    count[:] = 0
    for k in range(m):
        # row k of L: solve L w = A[:k, k] on the reach of A's column k in the tree
        top = m
        flag[k] = k
        for p in range(ptr[k], ptr[k + 1]):
            i = row[p]
            y[i, 0] += val[p, 0]
            y[i, 1] += val[p, 1]
            y[i, 2] += val[p, 1]
            y[i, 3] += val[p, 2]
            n_up = 0
            while flag[i] != k:
                pattern[n_up] = i
                n_up += 1
                flag[i] = k
                i = parent[i]
            while n_up > 0:
                top -= 1
                n_up -= 1
                pattern[top] = pattern[n_up]
        d00 = diag[k, 0]
        d01 = diag[k, 1]
        d11 = diag[k, 2]
        for t in range(top, m):
            i = pattern[t]
            w00 = y[i, 0]
            w01 = y[i, 1]
            w10 = y[i, 2]
            w11 = y[i, 3]
            y[i, 0] = 0.0
            y[i, 1] = 0.0
            y[i, 2] = 0.0
            y[i, 3] = 0.0
            end = lp[i] + count[i]
            for p in range(lp[i], end):
                r = li[p]
                y[r, 0] -= lx[p, 0] * w00 + lx[p, 1] * w10
                y[r, 1] -= lx[p, 0] * w01 + lx[p, 1] * w11
                y[r, 2] -= lx[p, 2] * w00 + lx[p, 3] * w10
                y[r, 3] -= lx[p, 2] * w01 + lx[p, 3] * w11
            # L_ki = w^T D_i^-1, D_k -= L_ki w
            e00 = dinv[i, 0]
            e01 = dinv[i, 1]
            e11 = dinv[i, 2]
            l00 = w00 * e00 + w10 * e01
            l01 = w00 * e01 + w10 * e11
            l10 = w01 * e00 + w11 * e01
            l11 = w01 * e01 + w11 * e11
            d00 -= l00 * w00 + l01 * w10
            d01 -= l00 * w01 + l01 * w11
            d11 -= l10 * w01 + l11 * w11
            li[end] = k
            lx[end, 0] = l00
            lx[end, 1] = l01
            lx[end, 2] = l10
            lx[end, 3] = l11
            count[i] += 1
        # the two scalar pivots of the block: d00 and its Schur complement
        if not d00 > 0.0:
            return False, lp, li, lx, dinv
        s11 = d11 - d01 * d01 / d00
        if not s11 > 0.0:
            return False, lp, li, lx, dinv
        det = d00 * s11
        dinv[k, 0] = d11 / det
        dinv[k, 1] = -d01 / det
        dinv[k, 2] = d00 / det
    return True, lp, li, lx, dinv


@njit
def _solve_kernel(lp, li, lx, dinv, order, rhs):
    """x (m, 2) with H x = rhs (m, 2); rows of rhs and x are grains, order their elimination order."""
    m = dinv.shape[0]
    z = np.empty((m, 2))
    for t in range(m):
        z[t, 0] = rhs[order[t], 0]
        z[t, 1] = rhs[order[t], 1]
    for i in range(m):
        a = z[i, 0]
        b = z[i, 1]
        for p in range(lp[i], lp[i + 1]):
            r = li[p]
            z[r, 0] -= lx[p, 0] * a + lx[p, 1] * b
            z[r, 1] -= lx[p, 2] * a + lx[p, 3] * b
    for i in range(m):
        a = z[i, 0]
        b = z[i, 1]
        z[i, 0] = dinv[i, 0] * a + dinv[i, 1] * b
        z[i, 1] = dinv[i, 1] * a + dinv[i, 2] * b
    for i in range(m - 1, -1, -1):
        a = z[i, 0]
        b = z[i, 1]
        for p in range(lp[i], lp[i + 1]):
            r = li[p]
            a -= lx[p, 0] * z[r, 0] + lx[p, 2] * z[r, 1]
            b -= lx[p, 1] * z[r, 0] + lx[p, 3] * z[r, 1]
        z[i, 0] = a
        z[i, 1] = b
    x = np.empty((m, 2))
    for t in range(m):
        x[order[t], 0] = z[t, 0]
        x[order[t], 1] = z[t, 1]
    return x


# --- Python API (the kernels above take and return plain arrays) ---------------------------


class BlockLDL(NamedTuple):
    """A positive definite factor H = P L D L^T P^T; rows of H are the m free grains.

    lp, li, lx: L by block column (see `_factor_kernel`); dinv (m, 3): inverse pivot blocks;
    order (m,): order[t] is the grain eliminated t-th.
    """

    lp: np.ndarray
    li: np.ndarray
    lx: np.ndarray
    dinv: np.ndarray
    order: np.ndarray

    @property
    def nbytes(self):
        """Bytes held by the factor (L, the pivots and the order)."""
        return sum(a.nbytes for a in self)

    def solve(self, rhs):
        """x (m, 2) with H x = rhs (m, 2), rows indexed like the grains given to the factoriser."""
        return _solve_kernel(self.lp, self.li, self.lx, self.dinv, self.order, np.ascontiguousarray(rhs, dtype=np.float64))


def factor_blocks(ptr, row, val, diag, order):
    """BlockLDL of a matrix already in elimination order (the layout of `_assemble_kernel`), or None.

    None means H is not positive definite (a pivot <= 0). `order` is only stored (for solve);
    for a matrix given in its own order pass np.arange(m).
    """
    ok, lp, li, lx, dinv = _factor_kernel(ptr, row, val, diag)
    if not ok:
        return None
    return BlockLDL(lp, li, lx, dinv, np.ascontiguousarray(order, dtype=np.int64))


def factor_bonds(xy, free, pi, pj, bond, force, stiff, length, normal):
    """BlockLDL of the Hessian of the contact energy over the free grains, or None if not positive definite.

    free[g] is grain g's row (0..m-1) or -1 (pinned, rattler); xy (m, 2) the free grains'
    positions (for the nested-dissection order); the pair arrays as in fire.py's pair state,
    bonds where `bond`. The order is found on the bond graph, then the matrix is assembled
    directly in that order, so only L (and O(bonds) of input) is ever held.
    """
    m = xy.shape[0]
    b = np.flatnonzero(bond)
    ri, rj = free[pi[b]], free[pj[b]]
    edge = (ri >= 0) & (rj >= 0) & (ri != rj)
    ptr, adj = _adjacency_kernel(m, ri[edge], rj[edge])
    del b, ri, rj, edge
    order = _nested_dissection_kernel(np.ascontiguousarray(xy, dtype=np.float64), ptr, adj)
    del ptr, adj
    position = np.empty(m, dtype=np.int64)
    position[order] = np.arange(m)
    rank = np.where(free >= 0, position[np.maximum(free, 0)], -1)
    del position
    return factor_blocks(*_assemble_kernel(rank, pi, pj, bond, force, stiff, length, normal, m), order)
