"""Sweep records, the grid step function, ensemble tables, LabelIndex and P(F)."""
import numpy as np
import pytest

from forcechains.errors import InvalidInputError
from forcechains.network import (
    DEFAULT_F_GRID,
    _force_order,
    LabelIndex,
    Sweep,
    ensemble_table,
    force_histogram,
    m2_on_grid,
    sweep,
)
from forcechains.records import ContactNetwork
from forcechains.sources.percolation import lattice_network


def _net(i, j, force, **kw):
    return ContactNetwork(max(max(i, default=-1), max(j, default=-1)) + 1, i, j, force, **kw)


def test_empty_and_single_bond():
    s = sweep(ContactNetwork(3, [], [], []))
    assert s.n_bonds == 0 and s.thresholds.size == 0 and np.isnan(s.f_span)
    np.testing.assert_array_equal(m2_on_grid(s, [0.0, 1.0]), 0.0)
    s = sweep(_net([0], [1], [2.5]))
    assert s.thresholds.tolist() == [1.0] and s.s_max.tolist() == [1] and s.m2.tolist() == [0.0]
    assert s.n_clusters.tolist() == [1] and s.mean_force == 2.5


@pytest.mark.parametrize("case", ["exponential", "rounded", "near_ties", "long_near_run", "zeros", "empty", "extremes"])
def test_force_order_is_non_increasing_with_ties_by_index(case):
    """The packed-key sort: exact order even where forces agree in the kept high bits."""
    rng = np.random.default_rng(3)
    f = {"exponential": rng.exponential(size=3000), "rounded": np.round(rng.exponential(size=3000), 1),
         # runs of forces that differ only in the lowest bits: short (insertion sort) and long
         "near_ties": np.concatenate([rng.exponential(size=3000), 1.0 + 2.0 ** -52 * rng.integers(0, 8, 20)]),
         "long_near_run": 1.0 + 2.0 ** -52 * rng.permutation(200), "zeros": np.array([0.0, -0.0, 0.0, -0.0, 1.0]),
         "empty": np.zeros(0), "extremes": np.array([5e-324, 0.0, 1e308, 1.0, 5e-324])}[case]
    order = _force_order(f)
    assert np.array_equal(np.sort(order), np.arange(f.size))
    fo = f[order]
    assert np.all(fo[:-1] >= fo[1:])
    tied = fo[:-1] == fo[1:]
    assert np.all(order[:-1][tied] < order[1:][tied])


def test_ties_are_one_step_and_self_loops_count():
    # two clusters of 2 bonds made at the same force, then a self-loop on grain 4
    net = ContactNetwork(6, [0, 1, 3, 4, 4], [1, 2, 4, 5, 4], [2.0, 2.0, 2.0, 2.0, 1.0])
    s = sweep(net)
    assert s.thresholds.size == 2
    assert s.s_max.tolist() == [2, 3] and s.n_clusters.tolist() == [2, 2]
    np.testing.assert_allclose(s.m2 * 5, [4, 4])  # the largest cluster is excluded
    np.testing.assert_allclose(s.m2_clusters, [4, 4])


def test_m2_on_grid_keeps_bonds_strictly_above_f():
    net = _net([0, 2, 4], [1, 3, 5], [3.0, 2.0, 1.0])  # mean 2
    s = sweep(net)  # thresholds 1.5, 1.0, 0.5 ; m2 = 0, 1/3, 2/3
    grid = [0.0, 0.5, 0.7, 1.0, 1.2, 1.5, 2.0]
    np.testing.assert_allclose(m2_on_grid(s, grid), [2 / 3, 1 / 3, 1 / 3, 0, 0, 0, 0])
    li = LabelIndex(net)
    for f, v in zip(grid, m2_on_grid(s, grid)):
        assert li.summary(f)["m2"] == v
        assert li.n_kept(f) == int(np.sum(net.force / 2.0 > f))


def test_variants_and_force_magnitude():
    net = ContactNetwork(4, [0, 1, 2], [1, 2, 3], [1.0, 1.0, 1.0], tangential=[1.0, 0.0, 0.0])
    s = sweep(net, force="magnitude")
    assert s.mean_force == pytest.approx((np.sqrt(2) + 2) / 3) and s.thresholds.size == 2
    with pytest.raises(InvalidInputError, match="force"):
        sweep(ContactNetwork(2, [0], [1], [1.0]), force="magnitude")
    with pytest.raises(InvalidInputError, match="variant"):
        sweep(net, variant="chi")
    c = sweep(net, variant="mean_s2_over_clusters")
    np.testing.assert_array_equal(m2_on_grid(c, [0.5]), c.m2_clusters[-1:])


def test_ensemble_table_grouped_errors_and_sizes():
    f = np.linspace(0, 2, 21)
    small = [sweep(lattice_network("square", 4, s)) for s in range(6)]
    big = [sweep(lattice_network("square", 8, s)) for s in range(3)]
    t = ensemble_table([big, small], f, groups=[[0, 1, 2], [0, 0, 1, 1, 2, 2]], set_name="x")
    assert t.sizes.tolist() == [32.0, 128.0]  # reordered to increasing N
    grid = np.array([m2_on_grid(s, f) for s in small])
    np.testing.assert_allclose(t.m2[0], grid.mean(axis=0))
    units = grid.reshape(3, 2, -1).mean(axis=1)
    np.testing.assert_allclose(t.m2_err[0], units.std(axis=0, ddof=1) / np.sqrt(3))
    np.testing.assert_array_equal(t.groups[0], [0, 0, 1, 1, 2, 2])
    assert np.all(np.isfinite(t.f_span[1]))
    with pytest.raises(InvalidInputError, match="distinct mean N"):
        ensemble_table([small, small], f)
    with pytest.raises(InvalidInputError, match="non-empty"):
        ensemble_table([[]], f)
    assert DEFAULT_F_GRID[0] == 0 and DEFAULT_F_GRID[-1] == 4 and DEFAULT_F_GRID.size == 401


def test_zero_forces_refused():
    with pytest.raises(InvalidInputError, match="positive mean force"):
        sweep(_net([0], [1], [0.0]))


def test_label_index_on_lattice_matches_sweep():
    net = lattice_network("triangular", 16, 3)
    li = LabelIndex(net)
    s = sweep(net)
    for f in (0.2, 1.0, 1.3, 1.6, 1.95):
        lab = li.labels(f)
        sizes = np.bincount(lab[lab >= 0])
        summ = li.summary(f)
        assert summ["n_clusters"] == sizes.size and summ["s_max"] == sizes.max() == sizes[0]
        assert summ["m2"] == m2_on_grid(s, [f])[0]
        assert summ["spans"] == (f < s.f_span)
        assert np.all(lab[net.force / s.mean_force <= f] == -1)


def test_force_histogram():
    nets = [lattice_network("square", 16, s) for s in range(3)]
    edges, dens = force_histogram(nets, 20)
    assert edges.shape == (21,) and dens.shape == (20,)
    assert np.sum(dens * np.diff(edges)) == pytest.approx(1.0)  # default edges hold every value
    edges, dens = force_histogram(nets, 20, f_max=2.0)
    assert 0.97 < np.sum(dens * np.diff(edges)) <= 1.0  # U(0,1)/sample mean: a little beyond 2, not renormalised
    np.testing.assert_allclose(dens[:-1], 0.5, atol=0.1)  # the top bin is thinned by the per-sample means
    edges, dens = force_histogram(nets[0], [0.0, 1.0])
    assert np.sum(dens) == pytest.approx(0.5, abs=0.05)  # half the mass lies beyond F = <F>
    with pytest.raises(InvalidInputError, match="component"):
        force_histogram(nets, 10, component="tangential")
    with pytest.raises(InvalidInputError, match="bins"):
        force_histogram(nets, [1.0])


def test_bad_arguments():
    with pytest.raises(InvalidInputError, match="network: expected a ContactNetwork"):
        sweep("x")
    with pytest.raises(InvalidInputError, match="sweep: expected a Sweep"):
        m2_on_grid(None, [0.0])
    assert isinstance(sweep(_net([0], [1], [1.0])), Sweep)
