"""General flat-ensemble sampler: constraints kept, agreement with the wheel sampler, bad input."""
import numpy as np
import pytest
from scipy import stats

from forcechains.errors import InfeasibleForcesError, InvalidInputError
from forcechains.records import ContactNetwork
from forcechains.sources import flat
from forcechains.sources import snooker as sk
from forcechains.sources._snooker_kernels import _wheel_moves_kernel


def triangular_torus(lx, ly, force=1.0):
    """A periodic triangular lattice of lx * ly disks of diameter 2 (ly even), all forces equal."""
    idx = lambda k, r: (r % ly) * lx + (k % lx)  # noqa: E731
    i, j = [], []
    for r in range(ly):
        for k in range(lx):
            up = (k, k - 1) if r % 2 == 0 else (k + 1, k)
            for kk, rr in ((k + 1, r), (up[0], r + 1), (up[1], r + 1)):
                i.append(idx(k, r))
                j.append(idx(kk, rr))
    pos = np.array([(2.0 * k + (r % 2), np.sqrt(3.0) * r) for r in range(ly) for k in range(lx)])
    box = np.array([2.0 * lx, np.sqrt(3.0) * ly])
    i, j = np.array(i), np.array(j)
    branch = pos[j] - pos[i]
    image = -np.round(branch / box).astype(np.int64)
    branch = branch + image * box
    return ContactNetwork(lx * ly, i, j, np.full(i.size, force), branch=branch, image=image, positions=pos,
                          box=box, periodic=True, source="lattice")


def test_torus_constraints_are_kept():
    net = triangular_torus(6, 6)
    s = flat.FlatSampler(net, seed=1)
    # 3n bonds, rank 2n - 2 (two global translations) + 3 stress rows
    assert s.dimension == net.n_contacts - (2 * net.n_nodes - 2) - 3
    target = flat.virial(net)
    s.sweep(2000)
    assert s.residual() < 1e-12
    assert s.forces.min() >= 0
    np.testing.assert_allclose(flat.virial(net, s.forces), target, rtol=0, atol=1e-12 * target[0])
    # equal bond lengths: a fixed virial trace is a fixed mean force
    assert s.forces.mean() == pytest.approx(1.0, rel=1e-12)
    assert s.forces.std() > 0.3
    assert s.reproject() < 1e-12


def test_snooker_via_the_general_sampler_matches_the_wheel_sampler():
    g = sk.snooker_geometry(6)
    net = sk.to_network(g, np.ones(g.n_bonds))
    s = flat.FlatSampler(net, seed=3, external=sk.wall_load(g).reshape(-1, 2))
    assert s.dimension == g.n_wheels
    s.sweep(200)
    x = np.empty((3000, g.n_bonds))
    for q in range(3000):
        s.sweep(20)
        x[q] = s.forces
    assert sk.check_forces(g, s.forces)["max_residual_rel"] < 1e-12
    rng = np.random.default_rng(4)
    y = np.empty((3000, g.n_bonds))
    for q in range(3000):
        f = np.ones(g.n_bonds)
        _wheel_moves_kernel(f, np.zeros(g.n_wheels), g.wheels, rng, 60 * g.n_wheels)
        y[q] = f
    # two independent sampling schemes of one polytope; a spoke and a rim; alpha = 1e-3 each
    for b in (int(g.wheels[0, 0]), int(g.wheels[4, 8])):
        assert stats.ks_2samp(x[:, b], y[:, b]).pvalue > 1e-3 / 2
    # and it is not trivially so: a different bond's marginal is told apart
    assert stats.ks_2samp(x[:, int(g.wheels[0, 0])], y[:, 0]).pvalue < 1e-6


def test_deterministic():
    net = triangular_torus(4, 4)
    a = flat.run_flat_chain(net, 2, 3, 10, seed=9)
    b = flat.run_flat_chain(net, 2, 3, 10, seed=9)
    np.testing.assert_array_equal(a[-1].force, b[-1].force)
    assert a[-1].source == "flat" and a[-1].periodic


def test_infeasible_networks():
    net = triangular_torus(4, 4)
    # a grain hanging on one bond can only carry zero force on it
    n = net.n_nodes
    dangling = ContactNetwork(
        n + 1, np.r_[net.i, 0], np.r_[net.j, n], np.r_[net.force, 1.0],
        branch=np.vstack([net.branch, [0.0, 0.7]]), periodic=True,
    )
    with pytest.raises(InfeasibleForcesError, match="some contact must carry zero force"):
        flat.FlatSampler(dangling, seed=0)
    # an open network without loads balances only with zero forces
    open_net = ContactNetwork(net.n_nodes, net.i, net.j, net.force, branch=net.branch, periodic=False)
    with pytest.raises(InfeasibleForcesError):
        flat.FlatSampler(open_net, seed=0)


def test_bad_input():
    net = triangular_torus(4, 4)
    bare = ContactNetwork(net.n_nodes, net.i, net.j, net.force)
    with pytest.raises(InvalidInputError, match="network.branch: expected branch vectors"):
        flat.FlatSampler(bare, seed=0)
    with pytest.raises(InvalidInputError, match="external: expected shape"):
        flat.FlatSampler(net, seed=0, external=np.zeros((3, 2)))
    with pytest.raises(InvalidInputError, match="burn_in: expected an integer >= 0, got -1"):
        flat.run_flat_chain(net, 1, 1, -1, 0)


def test_start_from_the_network_forces():
    net = triangular_torus(4, 4)
    s = flat.FlatSampler(net, seed=0, start="network")
    np.testing.assert_allclose(s.forces, 1.0, rtol=1e-13)
    zero = ContactNetwork(net.n_nodes, net.i, net.j, np.r_[0.0, net.force[1:]], branch=net.branch, periodic=True)
    with pytest.raises(InvalidInputError, match="start: expected strictly positive network forces, got 0.0"):
        flat.FlatSampler(zero, seed=0, start="network")
