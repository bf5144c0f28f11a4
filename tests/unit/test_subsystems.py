"""Recursive halving: bond bookkeeping, boundary flags, and the one-sort sweep of all levels."""
import dataclasses

import numpy as np
import pytest

from forcechains.errors import InvalidInputError
from forcechains.network import sweep
from forcechains.records import ContactNetwork
from forcechains.sources.percolation import lattice_network
from forcechains.subsystems import halve, sweep_levels
from reference import brute_sweep


def test_square_lattice_bond_counts_exact():
    L = 16
    net = lattice_network("square", L, 0)
    levels = halve(net, 5)
    assert [len(level) for level in levels] == [1, 2, 4, 8, 16]
    # a piece of a x b sites, open: (a-1) b horizontal + a (b-1) vertical bonds
    for k, level in enumerate(levels[1:], start=1):
        a, b = L // 2 ** ((k + 1) // 2), L // 2 ** (k // 2)
        for piece in level:
            assert piece.n_nodes == a * b
            assert piece.n_contacts == (a - 1) * b + a * (b - 1)
            assert not piece.periodic and piece.image is None
        assert sum(p.n_nodes for p in level) == net.n_nodes


def test_bonds_add_up_and_every_kept_bond_is_inside():
    net = lattice_network("triangular", 12, 3)
    for level in halve(net, 5)[1:]:
        kept = sum(p.n_contacts for p in level)
        # the missing bonds are exactly those with grains in different pieces or across the boundary
        assert kept < net.n_contacts
        for p in level:
            assert np.all(p.positions >= 0) and np.all(p.positions < p.box)
            d = p.positions[p.j] - p.positions[p.i]
            assert np.all(np.hypot(*d.T) < 1.0 + 1e-12)  # no bond jumps across the cell
        forces = np.sort(np.concatenate([p.force for p in level]))
        assert np.all(np.isin(forces, net.force))


def test_boundary_flags_one_diameter():
    net = lattice_network("square", 8, 0)
    piece = halve(net, 2)[1][0]  # 4 x 8 sites, x in [0, 4)
    x, y = piece.positions.T
    b = piece.boundary
    np.testing.assert_array_equal((b & 1) > 0, x < 1.0)
    np.testing.assert_array_equal((b & 2) > 0, x > 3.0)
    np.testing.assert_array_equal((b & 4) > 0, y < 1.0)
    np.testing.assert_array_equal((b & 8) > 0, y > 7.0)
    assert np.sum((b & 1) > 0) == np.sum((b & 2) > 0) == 8


def test_piece_spanning_against_brute_force():
    net = lattice_network("square", 8, 11)
    for level in halve(net, 4)[1:]:
        for p in level:
            s = sweep(p)
            ref = brute_sweep(p.n_nodes, p.i, p.j, p.force, boundary=p.boundary)
            assert np.isclose(s.f_span, ref["f_span"])
            np.testing.assert_array_equal(s.m2, ref["m2"])


@pytest.mark.parametrize("lattice", ["triangular", "square"])
def test_sweep_levels_bit_identical_to_pieces(lattice):
    net = lattice_network(lattice, 16, 5)
    fast = sweep_levels(net, 5)
    slow = [[sweep(p) for p in level] for level in halve(net, 5)]
    for a_level, b_level in zip(fast, slow):
        assert len(a_level) == len(b_level)
        for a, b in zip(a_level, b_level):
            for name in ("thresholds", "m2", "m2_clusters", "s_max", "n_clusters"):
                np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
            assert a.n_bonds == b.n_bonds and a.mean_force == b.mean_force
            assert a.f_span == b.f_span or (np.isnan(a.f_span) and np.isnan(b.f_span))


def test_cut_from_branch_or_positions_when_no_image():
    net = lattice_network("square", 8, 2)
    branch = net.positions[net.j] + net.image * net.box - net.positions[net.i]
    with_branch = dataclasses.replace(net, image=None, branch=branch)
    bare = dataclasses.replace(net, image=None)
    counts = [[p.n_contacts for p in level] for level in halve(net, 3)]
    assert counts == [[p.n_contacts for p in level] for level in halve(with_branch, 3)]
    assert counts == [[p.n_contacts for p in level] for level in halve(bare, 3)]


def test_needs_geometry():
    net = ContactNetwork(3, np.array([0, 1]), np.array([1, 2]), np.array([1.0, 2.0]))
    with pytest.raises(InvalidInputError, match="positions and box"):
        halve(net)
    with pytest.raises(InvalidInputError, match="levels"):
        halve(lattice_network("square", 4, 0), 0)


def test_prepare_kernel_matches_level_and_nests():
    """The finest hierarchical piece, packed side masks and bond levels of _prepare_kernel
    against _level level by level, on positions that hit the piece edges exactly."""
    from forcechains._network_kernels import _prepare_kernel
    from forcechains.network import _halve_order
    from forcechains.subsystems import _layout, _level

    net = lattice_network("triangular", 24, 1)
    rng = np.random.default_rng(2)
    pos = net.positions.copy()
    box = np.asarray(net.box, float)
    edges = np.array([box * q / 16 for q in range(17)])  # every piece edge up to level 8, and the box
    pos[: edges.shape[0]] = edges
    pos[edges.shape[0]: 2 * edges.shape[0]] = edges * (1 - 1e-16)
    pos[40:60] = rng.uniform(-3, 3, (20, 2)) * box  # outside the cell: wrapped
    net = dataclasses.replace(net, positions=pos)
    u, box, origin, cut, diameter = _layout(net)
    levels = 9
    hid, masks, depth = _prepare_kernel(net.positions, origin, box, diameter, levels, net.i, net.j, net.image,
                                        np.zeros(0, bool))
    slot = _halve_order(levels)
    for k in range(1, levels):
        piece, boundary, *_ = _level(u, box, k, diameter)
        q = hid >> (levels - 1 - k)  # hierarchical piece at level k, mapped to halve() order
        inverse = np.argsort(slot[2 ** k - 1: 2 ** (k + 1) - 1])
        np.testing.assert_array_equal(inverse[q], piece)
        np.testing.assert_array_equal((masks >> (4 * k)) & 15, boundary)
        inside = (piece[net.i] == piece[net.j]) & ~cut
        np.testing.assert_array_equal(depth >= k, inside)
    assert np.all((masks & 15) == 0)


def test_sweep_levels_on_grid_rows_are_m2_on_grid():
    from forcechains.network import m2_on_grid
    from forcechains.subsystems import sweep_levels_on_grid

    net = lattice_network("triangular", 16, 7)
    grid = np.linspace(0.0, 2.0, 21)
    for variant in ("sum_excl_largest_over_N", "mean_s2_over_clusters"):
        fast = sweep_levels_on_grid(net, 4, grid, variant=variant)
        for level, g in zip(sweep_levels(net, 4, variant=variant), fast):
            assert g.m2.shape == (len(level), 21) and g.variant == variant
            np.testing.assert_array_equal(g.m2, [m2_on_grid(s, grid) for s in level])
            np.testing.assert_array_equal(g.n_bonds, [s.n_bonds for s in level])
    with pytest.raises(InvalidInputError, match="f_grid: expected non-decreasing"):
        sweep_levels_on_grid(net, 2, [1.0, 0.5])


def test_wrap_kernel_is_np_mod_bit_for_bit():
    from forcechains._network_kernels import _wrap_kernel

    rng = np.random.default_rng(3)
    box = np.array([97.3, 41.1])
    pos = rng.normal(0.0, 300.0, (2000, 2))
    pos[:8] = [[0.0, -0.0], [97.3, 41.1], [-97.3, -41.1], [-1e-18, -1e-300], [97.3 - 1e-14, 82.2 - 1e-15],
               [5e-324, -5e-324], [194.6, -82.2], [1e300, -1e300]]
    origin = np.array([0.3, -1.7])
    ref = np.mod(pos - origin, box)
    ref = np.where(ref >= box, 0.0, ref)
    assert _wrap_kernel(pos, origin, box).tobytes() == ref.tobytes()
