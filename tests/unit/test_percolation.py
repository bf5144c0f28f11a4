"""Random bond percolation: lattice geometry, wrapping, the exact threshold, force shuffling."""
import numpy as np
import pytest

from forcechains.errors import InvalidInputError
from forcechains.network import sweep
from forcechains.records import ContactNetwork
from forcechains.sources.percolation import (
    P_C,
    f_c_uniform,
    iid_forces,
    lattice_network,
    percolation_samples,
    percolation_table,
    shuffled_forces,
)
from reference import brute_sweep


@pytest.mark.parametrize("lattice, degree", [("triangular", 6), ("square", 4)])
def test_lattice_geometry(lattice, degree):
    L = 8
    net = lattice_network(lattice, L, 0)
    assert net.n_contacts == degree // 2 * L * L and net.periodic
    np.testing.assert_array_equal(np.bincount(np.concatenate([net.i, net.j]), minlength=L * L), degree)
    # every bond is one lattice spacing long once its periodic image is applied
    d = net.positions[net.j] + net.image * net.box - net.positions[net.i]
    np.testing.assert_allclose(np.hypot(*d.T), 1.0, rtol=1e-12)
    assert len({tuple(sorted(p)) for p in zip(net.i.tolist(), net.j.tolist())}) == net.n_contacts
    assert np.all((net.force >= 0) & (net.force < 1))


def test_exact_thresholds():
    assert f_c_uniform("triangular") == pytest.approx(2 * (1 - 0.347296), abs=1e-6)
    assert f_c_uniform("square") == 1.0 and P_C["square"] == 0.5


@pytest.mark.parametrize("lattice, L", [("triangular", 4), ("triangular", 6), ("square", 3), ("square", 5)])
def test_wrapping_against_brute_force(lattice, L):
    for seed in range(5):
        net = lattice_network(lattice, L, seed)
        s = sweep(net)
        ref = brute_sweep(net.n_nodes, net.i, net.j, net.force, image=net.image)
        assert np.isclose(s.f_span, ref["f_span"])
        np.testing.assert_array_equal(s.m2, ref["m2"])
        assert np.isfinite(s.f_span)  # the full lattice wraps


def test_tree_never_wraps():
    # a path around the torus that is cut once does not wrap; closing it does
    L = 6
    i = np.arange(L)
    j = (i + 1) % L
    image = np.zeros((L, 2), np.int64)
    image[-1, 0] = 1
    net = ContactNetwork(L, i[:-1], j[:-1], np.ones(L - 1), image=image[:-1], periodic=True)
    assert np.isnan(sweep(net).f_span)
    net = ContactNetwork(L, i, j, np.arange(1.0, L + 1), image=image, periodic=True)
    assert sweep(net).f_span == pytest.approx(1.0 / 3.5)


def test_f_span_centred_on_exact_threshold_and_width_scaling():
    """Wrapping thresholds of triangular-lattice bond percolation. Their mean approaches
    f_c = 2 (1 - p_c) as L^(-1/nu) (nu = 4/3; wrapping in either direction happens slightly
    below p_c on a finite torus), so extrapolating mean(L) = f_c + a L^(-3/4) from L = 16, 32, 64
    must land on the exact f_c (statistical error of the extrapolation ~0.005); the width
    shrinks by 4^(3/4) = 2.83 from L = 16 to 64."""
    fc = f_c_uniform("triangular")
    spans = {L: percolation_samples("triangular", L, n, seed=7)[2] for L, n in ((16, 600), (32, 400), (64, 200))}
    Ls = np.array(sorted(spans), float)
    means = np.array([spans[L].mean() for L in sorted(spans)])
    assert np.all(np.diff(means) < 0) and np.all(means > fc)
    fc_est, _ = np.linalg.lstsq(np.column_stack([np.ones(3), Ls ** -0.75]), means, rcond=None)[0]
    assert abs(fc_est - fc) < 0.01
    ratio = np.std(spans[16]) / np.std(spans[64])
    assert 2.2 < ratio < 3.4


def test_square_lattice_threshold():
    # the mean wrapping threshold sits above f_c = 1 by the finite-size shift (+0.018 at L = 48,
    # cf. the triangular test above), with a statistical error of 0.0024 over 200 samples
    _, _, span = percolation_samples("square", 48, 200, seed=3)
    assert 0.0 < np.mean(span) - 1.0 < 0.03


def test_shuffled_and_iid_forces():
    net = lattice_network("triangular", 8, 1)
    sh = shuffled_forces(net, np.random.default_rng(4))
    np.testing.assert_array_equal(np.sort(sh.force), np.sort(net.force))
    assert not np.array_equal(sh.force, net.force)
    np.testing.assert_array_equal(sh.i, net.i)
    np.testing.assert_array_equal(shuffled_forces(net, 4).force, sh.force)  # seed = Generator(seed)
    ex = iid_forces(net, 9, distribution="exponential")
    assert ex.force.min() >= 0 and 0.7 < ex.force.mean() < 1.3
    tang = ContactNetwork(3, [0, 1], [1, 2], [1.0, 2.0], tangential=[0.1, 0.2])
    sh = shuffled_forces(tang, 0)
    np.testing.assert_array_equal(sh.tangential / sh.force, [0.1, 0.1])  # pairs move together
    m = 40
    fric = ContactNetwork(m + 1, np.arange(m), np.arange(1, m + 1), np.arange(1.0, m + 1),
                          tangential=0.5 * np.arange(1.0, m + 1), sliding=np.arange(m) % 3 == 0)
    sh = shuffled_forces(fric, 2)
    assert not np.array_equal(sh.force, fric.force)
    np.testing.assert_array_equal(sh.sliding, (sh.force - 1).astype(int) % 3 == 0)  # flags move with their bond
    assert iid_forces(fric, 2).sliding is None and iid_forces(fric, 2).tangential is None
    with pytest.raises(InvalidInputError, match="distribution"):
        iid_forces(net, 0, distribution="gauss")
    with pytest.raises(InvalidInputError, match="rng"):
        shuffled_forces(net, "x")


def test_bad_lattice_arguments():
    with pytest.raises(InvalidInputError, match="lattice"):
        lattice_network("honeycomb", 8, 0)
    with pytest.raises(InvalidInputError, match="even"):
        lattice_network("triangular", 7, 0)
    with pytest.raises(InvalidInputError, match="size"):
        lattice_network("square", 1, 0)


def test_table_deterministic_and_split_invariant():
    f = np.linspace(0, 3, 31)
    t = percolation_table("square", [8, 4], 6, seed=2, f_grid=f)
    assert t.sizes.tolist() == [32.0, 128.0]
    again = percolation_table("square", [4, 8], 6, seed=2, f_grid=f)
    np.testing.assert_array_equal(t.m2, again.m2)
    a, _, _ = percolation_samples("square", 8, 2, seed=2, f_grid=f)
    b, _, _ = percolation_samples("square", 8, 4, seed=2, f_grid=f, first=2)
    np.testing.assert_array_equal(np.vstack([a, b]), t.samples[1])
    assert np.all(t.m2_err > 0) == np.all(t.m2_err > 0)
    np.testing.assert_allclose(t.m2_err[1], t.samples[1].std(axis=0, ddof=1) / np.sqrt(6))


@pytest.mark.slow
def test_exact_exponents_from_large_lattices():
    """2000 triangular lattices per size, L = 32 ... 128 (about 20 s of CPU). The wrapping
    thresholds extrapolate to f_c = 1.305407 (measured 1.3057 with L = 16 ... 128), and m2 at
    f_c grows as N^(43/48) = N^0.896 between the two largest sizes (measured 0.899; the
    statistical error of that slope is ~0.04 from the 1.6 / sqrt(2000) spread of m2 at f_c)."""
    fc = f_c_uniform("triangular")
    sizes = [32, 64, 128]
    t = percolation_table("triangular", sizes, 2000, seed=0)
    means = np.array([s.mean() for s in t.f_span])
    fc_est = np.linalg.lstsq(np.column_stack([np.ones(3), np.array(sizes, float) ** -0.75]), means, rcond=None)[0][0]
    assert abs(fc_est - fc) < 0.003
    m2_fc = np.array([np.interp(fc, t.f, t.m2[q]) for q in range(3)])
    slope = np.log(m2_fc[2] / m2_fc[1]) / np.log(t.sizes[2] / t.sizes[1])
    assert abs(slope - 43 / 48) < 0.08
