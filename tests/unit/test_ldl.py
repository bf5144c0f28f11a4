"""packing._ldl: block LDL^T solves against numpy, the positive-definiteness test, the order."""
import numpy as np
import pytest

from forcechains.packing import _ldl


def _random_blocks(rng, m, pairs):
    """Dense symmetric (2m, 2m) matrix with symmetric 2x2 off-diagonal blocks on `pairs`
    (a pair may repeat, as several images of one pair do), and its blocks as lists."""
    a = np.zeros((2 * m, 2 * m))
    offd = []
    for g, h in pairs:
        s = rng.normal(size=(2, 2))
        s = s + s.T
        offd.append((g, h, s))
        a[2 * g:2 * g + 2, 2 * h:2 * h + 2] += s
        a[2 * h:2 * h + 2, 2 * g:2 * g + 2] += s
    for g in range(m):
        s = rng.normal(size=(2, 2))
        a[2 * g:2 * g + 2, 2 * g:2 * g + 2] += s + s.T
    return a, offd


def _layout(a, offd, order):
    """The matrix a in `_assemble_kernel`'s layout, in elimination order `order`."""
    m = order.size
    rank = np.empty(m, dtype=np.int64)
    rank[order] = np.arange(m)
    cols = [[] for _ in range(m)]
    for g, h, s in offd:
        cols[max(rank[g], rank[h])].append((min(rank[g], rank[h]), s))
    ptr = np.zeros(m + 1, dtype=np.int64)
    ptr[1:] = np.cumsum([len(c) for c in cols])
    row = np.array([r for c in cols for r, _ in c], dtype=np.int32)
    val = np.array([(s[0, 0], s[0, 1], s[1, 1]) for c in cols for _, s in c]).reshape(-1, 3)
    diag = np.array([(a[2 * g, 2 * g], a[2 * g, 2 * g + 1], a[2 * g + 1, 2 * g + 1]) for g in order])
    return ptr, row, val, diag


def _case(seed, m=9, npairs=16):
    rng = np.random.default_rng(seed)
    pairs = [tuple(rng.choice(m, 2, replace=False)) for _ in range(npairs)]
    pairs.append(pairs[0])  # a repeated pair
    a, offd = _random_blocks(rng, m, pairs)
    return rng, a, offd


def _shifted(a, lowest):
    """a + t I with smallest eigenvalue `lowest` (the off-diagonal blocks are unchanged)."""
    shift = lowest - np.linalg.eigvalsh(a)[0]
    return a + shift * np.eye(a.shape[0])


@pytest.mark.parametrize("seed", range(4))
@pytest.mark.parametrize("lowest", [1.0, 1e-3])
def test_positive_definite_solve_matches_numpy(seed, lowest):
    rng, a, offd = _case(seed)
    a = _shifted(a, lowest)
    m = a.shape[0] // 2
    order = rng.permutation(m)
    ldl = _ldl.factor_blocks(*_layout(a, offd, order), order)
    assert ldl is not None
    rhs = rng.normal(size=(m, 2))
    expected = np.linalg.solve(a, rhs.ravel()).reshape(m, 2)
    scale = np.abs(expected).max()
    np.testing.assert_allclose(ldl.solve(rhs), expected, rtol=0, atol=1e-9 * scale)


@pytest.mark.parametrize("seed", range(4))
def test_indefinite_is_reported(seed):
    rng, a, offd = _case(seed)
    # one eigenvalue just below zero while every diagonal block stays positive definite, so only
    # the elimination can find it
    a = _shifted(a, -1e-3)
    m = a.shape[0] // 2
    assert all(np.linalg.eigvalsh(a[2 * g:2 * g + 2, 2 * g:2 * g + 2])[0] > 0 for g in range(m))
    order = rng.permutation(m)
    assert _ldl.factor_blocks(*_layout(a, offd, order), order) is None


def _hessian(m, free, pi, pj, bond, force, stiff, length, normal):
    """Dense Hessian of the contact energy over the free grains, written out pair by pair."""
    h = np.zeros((2 * m, 2 * m))
    for q in np.flatnonzero(bond):
        nn = np.outer(normal[q], normal[q])
        k = stiff[q] * nn - force[q] / length[q] * (np.eye(2) - nn)
        for g, h_, sign in ((pi[q], pi[q], 1), (pj[q], pj[q], 1), (pi[q], pj[q], -1), (pj[q], pi[q], -1)):
            if pi[q] == pj[q] or free[g] < 0 or free[h_] < 0:
                continue
            h[2 * free[g]:2 * free[g] + 2, 2 * free[h_]:2 * free[h_] + 2] += sign * k
    return h


def test_bond_hessian_solve_matches_dense():
    rng = np.random.default_rng(3)
    n = 12
    pi = rng.integers(0, n, 60).astype(np.int32)
    pj = rng.integers(0, n, 60).astype(np.int32)
    pj[0] = pi[0]  # a grain's bond to its own image adds nothing
    bond = rng.random(60) < 0.8
    angle = rng.uniform(0, 2 * np.pi, 60)
    normal = np.stack([np.cos(angle), np.sin(angle)], axis=1)
    stiff = rng.uniform(1.0, 2.0, 60)
    force = rng.uniform(0.0, 0.01, 60)
    length = rng.uniform(1.6, 2.4, 60)
    free = -np.ones(n, dtype=np.int64)
    keep = np.array([g for g in range(n) if g not in (2, 7)])  # two grains held fixed
    free[keep] = rng.permutation(keep.size)
    m = keep.size
    dense = _hessian(m, free, pi, pj, bond, force, stiff, length, normal)
    assert np.linalg.eigvalsh(dense)[0] > 1e-3  # the case is positive definite
    xy = rng.uniform(0, 10, (m, 2))
    ldl = _ldl.factor_bonds(xy, free, pi, pj, bond, force, stiff, length, normal)
    assert ldl is not None
    assert np.array_equal(np.sort(ldl.order), np.arange(m))
    rhs = rng.normal(size=(m, 2))
    np.testing.assert_allclose(ldl.solve(rhs), np.linalg.solve(dense, rhs.ravel()).reshape(m, 2), rtol=0,
                               atol=1e-10 * np.abs(np.linalg.solve(dense, rhs.ravel())).max())
    # a large tension makes the same network unstable
    assert _ldl.factor_bonds(xy, free, pi, pj, bond, 50.0 * length * stiff, stiff, length, normal) is None


def test_nested_dissection_orders_a_lattice_with_less_fill():
    # a w x w square lattice with diagonals: the row-by-row order fills a band of width w
    w = 40
    g = np.arange(w * w).reshape(w, w)
    a = np.concatenate([g[:, :-1].ravel(), g[:-1, :].ravel(), g[:-1, :-1].ravel()])
    b = np.concatenate([g[:, 1:].ravel(), g[1:, :].ravel(), g[1:, 1:].ravel()])
    xy = np.stack(np.divmod(np.arange(w * w), w), axis=1).astype(float)
    ptr, adj = _ldl._adjacency_kernel(w * w, a, b)
    order = _ldl._nested_dissection_kernel(xy, ptr, adj)
    assert np.array_equal(np.sort(order), np.arange(w * w))

    def fill(order):
        rank = np.empty(w * w, dtype=np.int64)
        rank[order] = np.arange(w * w)
        ones = np.ones(a.size)
        force, stiff, length = 0.0 * ones, ones, ones
        normal = np.tile([0.6, 0.8], (a.size, 1))
        blocks = _ldl._assemble_kernel(rank, a, b, ones > 0, force, stiff, length, normal, w * w)
        lp = _ldl._factor_kernel(*blocks)[1]  # the counts come before any pivot
        return lp[-1]

    natural = fill(np.arange(w * w))
    nested = fill(order)
    assert nested < 0.7 * natural
