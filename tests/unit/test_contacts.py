"""Contact networks of hand-made packings whose forces, images and rattlers are known exactly."""
import math

import numpy as np
import pytest

from forcechains.contacts import find_contacts, packing_stats, rattlers
from forcechains.packing import make_packing
from forcechains.errors import InvalidInputError
from forcechains.packing.potentials import normal_force
from forcechains.records import Packing


def _hertz(n, r1, r2):
    return (2.0 / 3.0) * math.sqrt(r1 * r2 / (r1 + r2)) * n ** 1.5


def test_row_forces_images_tangential_and_torque():
    # three disks of radius 1 on a periodic line (cell 5.7): each overlaps both neighbours by
    # 0.1, one bond through the boundary. Every left grain gets +t y from its right neighbour:
    # forces balance, torques (lever r - n/2 = 0.95) add up to 2 * 0.95 t on every grain.
    length = 5.7
    pos = np.array([[0.2, 1.0], [2.1, 1.0], [4.0, 1.0]])
    fn = _hertz(0.1, 1.0, 1.0)
    t = 0.1 * fn
    pairs = np.array([[0, 1], [1, 2], [0, 2]])
    ft = np.array([[0.0, t], [0.0, t], [0.0, -t]])  # on i from j; for (0, 2) grain 0 is the right one
    p = Packing(pos, np.ones(3), length, "hertz-mindlin", {"pressure": 1.0}, spring_pairs=pairs, spring_forces=ft)
    net = find_contacts(p)
    assert net.periodic and net.source == "packing" and net.n_contacts == 3
    assert not net.rattler.any()  # frictional rule: 2 contacts suffice
    np.testing.assert_allclose(net.force, fn, rtol=1e-12)
    np.testing.assert_allclose(net.tangential, t, rtol=1e-12)
    np.testing.assert_allclose(np.abs(net.branch[:, 0]), 1.9, rtol=1e-12)
    np.testing.assert_allclose(net.branch, pos[net.j] + net.image * length - pos[net.i], atol=1e-12)
    wrap = net.image[:, 0] != 0
    assert wrap.sum() == 1 and set(zip(net.i[wrap], net.j[wrap])) == {(0, 2)}
    np.testing.assert_array_equal(net.box, [length, length])
    st = packing_stats(p)
    assert st["residual"] < 1e-12
    assert st["torque_residual"] == pytest.approx(2 * 0.95 * t / fn, rel=1e-12)
    # the same contacts stored as (j, i) with the force on the other grain: identical result
    q = Packing(pos, np.ones(3), length, "hertz-mindlin", spring_pairs=pairs[:, ::-1].copy(), spring_forces=-ft)
    np.testing.assert_allclose(packing_stats(q)["torque_residual"], st["torque_residual"], rtol=1e-12)
    # frictionless, the same row is all rattlers (2 < 3 contacts): no bonds
    assert find_contacts(Packing(pos, np.ones(3), length, "hertz")).n_contacts == 0


def test_several_images_of_one_pair_in_a_tiny_cell():
    # two equal disks at the centre and corner of a cell of side 2.6: the centre disk touches the
    # corner disk's four images at distance 1.838 < 2
    length = 2.6
    p = Packing(np.array([[0.0, 0.0], [1.3, 1.3]]), np.ones(2), length, "harmonic", {"pressure": 1.0})
    net = find_contacts(p)
    assert net.n_contacts == 4
    assert sorted(map(tuple, net.image.tolist())) == [(-1, -1), (-1, 0), (0, -1), (0, 0)]
    np.testing.assert_allclose(net.force, 2.0 - math.hypot(1.3, 1.3), rtol=1e-12)
    st = packing_stats(p)
    assert st["n_rattlers"] == 0 and st["z"] == 4.0
    assert st["residual"] < 1e-12  # the four images cancel by symmetry
    # virial: sum F l / (2 A), harmonic p = p_2D
    want = 4 * (2.0 - math.hypot(1.3, 1.3)) * math.hypot(1.3, 1.3) / (2 * length ** 2)
    assert st["virial_pressure"] == pytest.approx(want, rel=1e-12)
    assert st["pressure_error"] == pytest.approx(want - 1.0, rel=1e-12)


def test_rattler_rule_is_iterative():
    # a triangle 0-1-2 with a pendant chain 2-3-4: 3 and 4 go, which leaves 2 with 2 contacts,
    # so it goes too, and then 0, 1 as well
    i = np.array([0, 1, 0, 2, 3])
    j = np.array([1, 2, 2, 3, 4])
    np.testing.assert_array_equal(rattlers(5, i, j, 3), [True] * 5)
    # a complete graph K4 survives: every grain has 3 contacts
    i4 = np.array([0, 0, 0, 1, 1, 2, 3])
    j4 = np.array([1, 2, 3, 2, 3, 3, 4])
    np.testing.assert_array_equal(rattlers(5, i4, j4, 3), [False] * 4 + [True])
    np.testing.assert_array_equal(rattlers(5, i4, j4, 2), [False] * 4 + [True])


def test_rattler_bonds_are_dropped_and_reported():
    # a hexagonal patch of 7 disks, centre overlapped by all 6, plus one disk touching only one
    length = 30.0
    ring = [(10 + 1.95 * math.cos(a), 10 + 1.95 * math.sin(a)) for a in np.arange(6) * math.pi / 3]
    pos = np.array([(10.0, 10.0)] + ring + [(10 + 3.85, 10.0)])
    p = Packing(pos, np.ones(8), length, "hertz")
    net = find_contacts(p)
    st = packing_stats(p)
    assert net.rattler[7]
    assert not np.any((net.i == 7) | (net.j == 7))
    assert st["n_rattler_bonds"] >= 1 and st["rattler_force_max"] > 0
    assert st["residual"] > 0  # the ring grains are not balanced: that is reported, not hidden


def test_normal_force_law():
    assert normal_force(0.1, 1.0, 1.0, "hertz") == pytest.approx(_hertz(0.1, 1.0, 1.0), rel=1e-14)
    assert normal_force(-0.1, 1.0, 1.0, "hertz") == 0.0
    assert normal_force(0.25, 1.0, 0.5, "harmonic") == 0.25


def test_bad_input():
    with pytest.raises(InvalidInputError, match="packing"):
        find_contacts("not a packing")


def test_sliding_flags_contacts_at_the_coulomb_cap():
    import dataclasses

    from forcechains.packing.dem import make_frictional_packing

    packing = make_frictional_packing(64, 1e-3, 0.2, seed=0, friction=0.5)
    mu = packing.params["friction"]
    net = find_contacts(packing)
    assert net.sliding is not None and not net.sliding.any()  # at rest no contact sits at the cap
    ratio = net.tangential / (mu * net.force)
    # Scale every spring so the most mobilised contact lands exactly on the cap.
    capped = dataclasses.replace(packing, spring_forces=packing.spring_forces / ratio.max())
    flagged = find_contacts(capped).sliding
    assert flagged.sum() == 1 and flagged[np.argmax(ratio)]
    assert find_contacts(make_packing(16, 1e-2, 0.2, seed=0)).sliding is None


def test_rattler_rule_follows_the_friction_coefficient():
    from forcechains.packing.dem import frictional_rattlers, make_frictional_packing

    packing = make_frictional_packing(64, 1e-3, 0.2, seed=2, friction=0.0)
    net = find_contacts(packing)
    i, j = packing.spring_pairs[:, 0], packing.spring_pairs[:, 1]
    # mu = 0 is frictionless: fewer than 3 contacts make a rattler, as in the DEM's own count
    np.testing.assert_array_equal(net.rattler, frictional_rattlers(64, i, j, 3))
    assert packing_stats(packing)["n_rattlers"] == int(frictional_rattlers(64, i, j, 3).sum())
