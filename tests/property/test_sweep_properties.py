"""The sweep against the brute-force reference on random graphs (hypothesis)."""
import numpy as np
from hypothesis import given, settings, strategies as st

from forcechains.network import LabelIndex, m2_on_grid, sweep
from forcechains.records import ContactNetwork
from reference import brute_labels, brute_sweep


@st.composite
def graphs(draw, max_nodes=12, max_bonds=24):
    """Random multigraphs: ties (few force levels), self-loops, isolated grains, side masks,
    periodic images; down to a single bond and the empty network."""
    n = draw(st.integers(1, max_nodes))
    m = draw(st.integers(0, max_bonds))
    ij = st.integers(0, n - 1)
    i = np.array(draw(st.lists(ij, min_size=m, max_size=m)), np.int64)
    j = np.array(draw(st.lists(ij, min_size=m, max_size=m)), np.int64)
    levels = draw(st.integers(1, 6))
    force = np.array(draw(st.lists(st.integers(1, levels), min_size=m, max_size=m)), float) * 0.37
    boundary = np.array(draw(st.lists(st.integers(0, 15), min_size=n, max_size=n)), np.int64)
    image = np.array(draw(st.lists(st.tuples(st.integers(-1, 1), st.integers(-1, 1)), min_size=m, max_size=m)),
                     np.int64).reshape(m, 2)
    return n, i, j, force, boundary, image


def _compare(s, ref):
    assert s.n_bonds == ref["n_bonds"]
    np.testing.assert_allclose(s.thresholds, ref["thresholds"], rtol=1e-12)
    np.testing.assert_array_equal(s.m2, ref["m2"])
    np.testing.assert_allclose(s.m2_clusters, ref["m2_clusters"], rtol=1e-14)
    np.testing.assert_array_equal(s.s_max, ref["s_max"])
    np.testing.assert_array_equal(s.n_clusters, ref["n_clusters"])
    if np.isnan(ref["f_span"]):
        assert np.isnan(s.f_span)
    else:
        assert np.isclose(s.f_span, ref["f_span"], rtol=1e-12)


@settings(max_examples=150, deadline=None)
@given(graphs())
def test_open_sweep_equals_brute_force(g):
    n, i, j, force, boundary, _ = g
    net = ContactNetwork(n, i, j, force, boundary=boundary)
    _compare(sweep(net), brute_sweep(n, i, j, force, boundary=boundary))


@settings(max_examples=150, deadline=None)
@given(graphs())
def test_periodic_sweep_equals_brute_force(g):
    n, i, j, force, _, image = g
    net = ContactNetwork(n, i, j, force, image=image, periodic=True)
    _compare(sweep(net), brute_sweep(n, i, j, force, image=image))


@settings(max_examples=100, deadline=None)
@given(graphs(), st.randoms(use_true_random=False))
def test_relabelling_invariant(g, rnd):
    n, i, j, force, boundary, image = g
    perm_nodes = np.array(rnd.sample(range(n), n), np.int64)
    perm_bonds = np.array(rnd.sample(range(len(i)), len(i)), np.int64)
    a = sweep(ContactNetwork(n, i, j, force, image=image, periodic=True))
    # relabel grains, reorder bonds, and reverse some bonds (i <-> j, image -> -image)
    flip = np.array([rnd.random() < 0.5 for _ in range(len(i))], bool)
    i2, j2 = np.where(flip, j, i)[perm_bonds], np.where(flip, i, j)[perm_bonds]
    im2 = np.where(flip[:, None], -image, image)[perm_bonds]
    b = sweep(ContactNetwork(n, perm_nodes[i2], perm_nodes[j2], force[perm_bonds], image=im2, periodic=True))
    np.testing.assert_allclose(a.thresholds, b.thresholds, rtol=1e-12)
    for name in ("m2", "m2_clusters", "s_max", "n_clusters"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    assert np.isnan(a.f_span) == np.isnan(b.f_span)


@settings(max_examples=100, deadline=None)
@given(graphs())
def test_monotone(g):
    n, i, j, force, boundary, _ = g
    s = sweep(ContactNetwork(n, i, j, force, boundary=boundary))
    assert np.all(np.diff(s.thresholds) < 0)
    assert np.all(np.diff(s.s_max) >= 0)
    assert np.all(s.m2 >= 0) and np.all(s.m2_clusters >= 0)
    assert len(s.thresholds) == len(set(force.tolist()))
    if len(i):
        # at the lowest threshold every bond is in a cluster: the clusters other than the largest
        # hold rest = N - s_max bonds, and N m2 (their sum of squared sizes) lies in [rest, rest^2]
        rest = len(i) - int(s.s_max[-1])
        assert rest - 1e-9 <= s.m2[-1] * len(i) <= rest**2 + 1e-9


@settings(max_examples=100, deadline=None)
@given(graphs(), st.floats(0.0, 1.0))
def test_label_index_agrees(g, u):
    n, i, j, force, boundary, _ = g
    net = ContactNetwork(n, i, j, force, boundary=boundary)
    idx = LabelIndex(net)
    s = sweep(net)
    # a threshold strictly between two force levels (or above all / below all)
    cands = np.concatenate([[-0.5], np.sort(np.unique(s.thresholds)), [10.0]]) if len(i) else np.array([-0.5, 1.0])
    q = int(u * (len(cands) - 1))
    f = 0.5 * (cands[q] + cands[min(q + 1, len(cands) - 1)]) if q + 1 < len(cands) else cands[q]
    labels = idx.labels(f)
    parts = {}
    for b, c in enumerate(labels):
        if c >= 0:
            parts.setdefault(c, set()).add(b)
    assert {frozenset(v) for v in parts.values()} == brute_labels(n, i, j, force, f)
    summ = idx.summary(f)
    sizes = np.bincount(labels[labels >= 0]) if np.any(labels >= 0) else np.zeros(0, int)
    assert summ["n_clusters"] == len(sizes)
    assert summ["s_max"] == (sizes.max() if len(sizes) else 0)
    if len(sizes):
        assert sizes[0] == sizes.max()  # id 0 is the largest
        assert summ["m2"] == float(np.sum(np.sort(sizes)[:-1] ** 2)) / len(i)
    assert summ["m2"] == m2_on_grid(s, [f])[0]


@st.composite
def placed_graphs(draw, max_nodes=40, max_bonds=80):
    """Random multigraphs on grains placed in a periodic box: bonds between any two grains (so
    many cross piece borders), images in {-1, 0, 1}^2 (non-zero: cut from every piece), ties."""
    n = draw(st.integers(1, max_nodes))
    m = draw(st.integers(0, max_bonds))
    ij = st.integers(0, n - 1)
    i = np.array(draw(st.lists(ij, min_size=m, max_size=m)), np.int64)
    j = np.array(draw(st.lists(ij, min_size=m, max_size=m)), np.int64)
    force = np.array(draw(st.lists(st.integers(1, draw(st.integers(1, 8))), min_size=m, max_size=m)), float) * 0.37
    xy = np.array(draw(st.lists(st.floats(0.0, 0.999), min_size=2 * n, max_size=2 * n))).reshape(n, 2) * [8.0, 5.0]
    image = np.array(draw(st.lists(st.sampled_from([(0, 0)] * 4 + [(1, 0), (0, -1), (1, 1)]), min_size=m, max_size=m)),
                     np.int64).reshape(m, 2)
    periodic = draw(st.booleans())
    return n, i, j, force, xy, image, periodic


@settings(max_examples=120, deadline=None)
@given(placed_graphs(), st.integers(1, 6))
def test_one_pass_levels_equal_each_piece_swept_alone(g, levels):
    """sweep_levels (one pass, nested union-find) and sweep_levels_on_grid against halve() +
    sweep of every piece on its own, bit for bit."""
    from forcechains.subsystems import halve, sweep_levels, sweep_levels_on_grid

    n, i, j, force, xy, image, periodic = g
    radii = np.full(n, 0.4)
    if periodic:
        net = ContactNetwork(n, i, j, force, image=image, periodic=True, positions=xy, radii=radii, box=np.array([8.0, 5.0]))
    else:
        boundary = ((xy[:, 0] < 1) * 1 + (xy[:, 0] > 7) * 2 + (xy[:, 1] < 1) * 4 + (xy[:, 1] > 4) * 8).astype(np.int64)
        net = ContactNetwork(n, i, j, force, periodic=False, positions=xy, radii=radii, box=np.array([8.0, 5.0]),
                             boundary=boundary)
    pieces = halve(net, levels)
    grid = np.linspace(0.0, 3.0, 31)
    alone = [[sweep(p) for p in level] for level in pieces]
    fast = sweep_levels(net, levels)
    on_grid = sweep_levels_on_grid(net, levels, grid)
    assert [len(a) for a in fast] == [len(a) for a in alone] == [g.m2.shape[0] for g in on_grid]
    for a_level, b_level, g_level in zip(fast, alone, on_grid):
        for q, (a, b) in enumerate(zip(a_level, b_level)):
            for name in ("thresholds", "m2", "m2_clusters", "s_max", "n_clusters"):
                assert getattr(a, name).dtype == getattr(b, name).dtype
                np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
            assert a.n_bonds == b.n_bonds == g_level.n_bonds[q] and a.mean_force == b.mean_force
            np.testing.assert_array_equal([a.f_span, g_level.f_span[q]], [b.f_span, b.f_span])
            np.testing.assert_array_equal(g_level.m2[q], m2_on_grid(b, grid))


@settings(max_examples=100, deadline=None)
@given(graphs(), st.sampled_from(["sum_excl_largest_over_N", "mean_s2_over_clusters"]))
def test_sweep_on_grid_equals_m2_on_grid(g, variant):
    from forcechains.network import sweep_on_grid

    n, i, j, force, _, image = g
    net = ContactNetwork(n, i, j, force, image=image, periodic=True)
    grid = np.concatenate([[0.0], np.sort(force / (force.mean() if len(force) else 1.0)), [0.5, 5.0]])
    grid.sort()
    s = sweep(net, variant=variant)
    fast = sweep_on_grid(net, grid, variant=variant)
    np.testing.assert_array_equal(fast.m2[0], m2_on_grid(s, grid))
    np.testing.assert_array_equal(fast.f_span, [s.f_span])
    assert fast.n_bonds[0] == s.n_bonds and fast.mean_force[0] == s.mean_force
