"""Hertz-Mindlin DEM (forcechains.packing.dem): small systems, every check independent of the
kernel where possible (forces re-derived with numpy from the output Packing)."""
import math

import numpy as np
import pytest

from forcechains.errors import ConvergenceError, InvalidInputError
from forcechains.packing import dem
from forcechains.packing._dem_kernels import DemCoefficients, _dem_steps_kernel


def static_forces(packing):
    """Elastic Hertz normal + stored Mindlin forces and torques per grain, in numpy.

    Returns (net force (n, 2), net torque (n,), F_n (m,), |F_t| (m,)) at the touching pairs.
    """
    pos, radii, length = packing.positions, packing.radii, packing.box_length
    i, j = packing.spring_pairs[:, 0], packing.spring_pairs[:, 1]
    d = pos[j] - pos[i]
    d -= length * np.round(d / length)
    r = np.linalg.norm(d, axis=1)
    ov = radii[i] + radii[j] - r
    assert np.all(ov > 0)
    nrm = d / r[:, None]
    fn = (2.0 / 3.0) * np.sqrt(radii[i] * radii[j] / (radii[i] + radii[j])) * ov**1.5
    ftv = packing.spring_forces
    # the stored tangential force is perpendicular to the contact normal
    assert np.allclose((ftv * nrm).sum(axis=1), 0.0, atol=1e-15)
    t = np.stack([-nrm[:, 1], nrm[:, 0]], axis=1)
    ft = (ftv * t).sum(axis=1)
    on_i = -fn[:, None] * nrm + ftv
    net = np.zeros_like(pos)
    np.add.at(net, i, on_i)
    np.add.at(net, j, -on_i)
    torque = np.zeros(len(radii))
    np.add.at(torque, i, (radii[i] - ov / 2) * ft)
    np.add.at(torque, j, (radii[j] - ov / 2) * ft)
    return net, torque, fn, np.abs(ft), r


@pytest.fixture(scope="module")
def packing():
    return dem.make_frictional_packing(100, 1e-3, 0.2, seed=3, friction=0.5)


def test_shear_stiffness_factor():
    # G* = G / (2 (2 - nu)), G = E / (2 (1 + nu)), E' = E / (1 - nu^2) = 1
    nu = 0.3
    e = 1 - nu**2
    g = e / (2 * (1 + nu))
    assert dem.shear_stiffness_factor(nu) == pytest.approx(8 * g / (2 * (2 - nu)), rel=1e-14)
    assert dem.shear_stiffness_factor(0.3) == pytest.approx(0.8235294117647058)


@pytest.mark.parametrize(
    "kwargs, needle",
    [
        (dict(n_particles=5), "n_particles: expected an integer >= 16, got 5"),
        (dict(pressure=-1e-3), "pressure: expected"),
        (dict(friction=-0.1), "friction: expected a finite number in [0.0, inf], got -0.1"),
        (dict(polydispersity=0.7), "polydispersity: expected"),
        (dict(force_tol=0.0), "force_tol: expected"),
        (dict(poisson=0.6), "poisson: expected"),
        (dict(seed=1.5), "seed: expected an integer, got 1.5"),
    ],
)
def test_bad_input_names_the_value(kwargs, needle):
    args = dict(n_particles=32, pressure=1e-3)
    args.update(kwargs)
    with pytest.raises(InvalidInputError) as err:
        dem.make_frictional_packing(**args)
    assert needle in str(err.value)
    assert "\n" not in str(err.value)


def test_static_criterion_recomputed_from_the_output(packing):
    info = packing.info
    assert info["converged"] and info["ke_per_grain"] < 1e-12
    net, torque, fn, ft, r = static_forces(packing)
    mean_fn = fn.mean()
    # the same tolerances the run was asked for (defaults of docs/science.md, Packings), measured independently
    assert np.linalg.norm(net, axis=1).max() / mean_fn < 1e-6
    assert np.abs(torque).max() / mean_fn < 1e-6
    p = np.sum(fn * r) / (4 * packing.box_length**2)
    assert abs(p / 1e-3 - 1) < 1e-4
    assert info["pressure"] == pytest.approx(p, rel=1e-12)


def test_coulomb_cap_and_tangential_size(packing):
    net, torque, fn, ft, r = static_forces(packing)
    mu = packing.params["friction"]
    assert np.all(ft <= mu * fn * (1 + 1e-12))
    assert ft.max() > 0.5 * mu * fn[ft.argmax()]  # friction is really mobilised
    assert info_close(packing.info["mean_ft_over_mean_fn"], ft.mean() / fn.mean())


def info_close(a, b):
    return a == pytest.approx(b, rel=1e-12)


def test_coordination_and_rattlers(packing):
    info = packing.info
    i, j = packing.spring_pairs.T
    assert info["z"] == pytest.approx(2 * len(i) / 100)
    # frictional at low pressure: between isostatic-with-friction (3) and frictionless (4)
    assert 3.0 < info["z_no_rattlers"] < 4.0
    ratt = dem.frictional_rattlers(100, i, j, 2)
    assert info["n_rattlers"] == ratt.sum()
    # every remaining grain has >= 2 contacts among non-rattlers
    keep = ~(ratt[i] | ratt[j])
    count = np.bincount(i[keep], minlength=100) + np.bincount(j[keep], minlength=100)
    assert np.all(count[~ratt] >= 2)


def test_rattler_rule_is_iterated():
    # a chain 0-1-2 hanging on grain 3 which has 3 more contacts (4, 5, 6 are singly bonded)
    i = np.array([0, 1, 2, 3, 3, 3])
    j = np.array([1, 2, 3, 4, 5, 6])
    ratt = dem.frictional_rattlers(7, i, j, 2)
    assert ratt.all()  # peeling leaves removes everything: a tree has no stable core
    i = np.array([0, 1, 2, 2])
    j = np.array([1, 2, 0, 3])
    assert dem.frictional_rattlers(4, i, j, 2).tolist() == [False, False, False, True]
    assert dem.frictional_rattlers(4, i, j, 3).all()


def test_friction_lowers_z():
    z = {}
    for mu in (0.0, 1.0):
        pk = dem.make_frictional_packing(100, 1e-3, 0.2, seed=5, friction=mu)
        z[mu] = pk.info["z_no_rattlers"]
        if mu == 0.0:
            assert np.all(pk.spring_forces == 0.0)
    assert z[0.0] > 4.0  # frictionless, above isostatic at finite pressure
    assert z[1.0] < z[0.0] - 0.5


def test_deterministic_bit_identical():
    a = dem.make_frictional_packing(48, 1e-3, 0.2, seed=11, friction=0.5)
    b = dem.make_frictional_packing(48, 1e-3, 0.2, seed=11, friction=0.5)
    c = dem.make_frictional_packing(48, 1e-3, 0.2, seed=12, friction=0.5)
    assert np.array_equal(a.positions, b.positions)
    assert np.array_equal(a.spring_pairs, b.spring_pairs)
    assert np.array_equal(a.spring_forces, b.spring_forces)
    assert a.box_length == b.box_length
    assert not np.array_equal(a.radii, c.radii)


def test_budget_exhausted_raises_with_state():
    with pytest.raises(ConvergenceError) as err:
        dem.make_frictional_packing(32, 1e-3, 0.2, seed=1, max_steps=2000)
    state = err.value.state
    assert state.law == "hertz-mindlin" and state.n_particles == 32
    assert not state.info["converged"]
    assert "not static after" in str(err.value)


@pytest.mark.parametrize("pressure, friction", [(1e-5, 0.5), (1e-1, 0.5), (1e-3, 10.0)])
def test_hard_cases_small(pressure, friction):
    pk = dem.make_frictional_packing(48, pressure, 0.2, seed=2, friction=friction)
    net, torque, fn, ft, r = static_forces(pk)
    assert np.linalg.norm(net, axis=1).max() / fn.mean() < 1e-6
    assert np.abs(torque).max() / fn.mean() < 1e-6
    assert np.all(ft <= friction * fn * (1 + 1e-12))
    assert pk.info["pressure_error"] < 1e-4


# --- the integrator itself: two-grain collisions and energy bookkeeping --------------------


def _state(positions, radii, length, velocities, omegas):
    st = dem._State(np.asarray(positions, float), np.asarray(radii, float), length, 0.5)
    st.vel[:] = velocities
    st.omg[:] = omegas
    return st


def _coef(dt, mu, damping_time=0.0, drag=0.0):
    return DemCoefficients(dt=dt, mu=mu, kt_factor=dem.shear_stiffness_factor(0.3), tau_n=damping_time,
                           tau_t=damping_time, drag=drag, p_target=1e-3, rate_max=0.0, err_width=0.1, skin=0.5,
                           r_max=1.2, r_min=0.8)


def _run(st, coef, n_steps, chunk=100):
    out = []
    done = 0
    while done < n_steps:
        res = _dem_steps_kernel(st.pos, st.vel, st.omg, st.frc, st.trq, st.disp, st.box, st.radii,
                                st.mass, st.inertia, st.pi, st.pj, st.ft, st.ap, coef,
                                min(chunk, n_steps - done), True)
        done += res[0]
        if res[1]:
            st.rebuild()
        out.append(res)
    return out


def _momenta(st):
    p = (st.mass[:, None] * st.vel).sum(axis=0)
    lz = (st.mass * (st.pos[:, 0] * st.vel[:, 1] - st.pos[:, 1] * st.vel[:, 0])).sum() + (st.inertia * st.omg).sum()
    ke = 0.5 * (st.mass * (st.vel**2).sum(axis=1)).sum() + 0.5 * (st.inertia * st.omg**2).sum()
    return p, lz, ke


def test_oblique_collision_conserves_momenta_and_dissipates():
    # two disks meet off-centre while spinning: friction couples spin and translation;
    # linear and angular momentum (orbital + spin) are conserved exactly by construction
    # (lever arms r_i - n/2 sum to the centre distance), energy can only be lost.
    st = _state([[10.0, 10.0], [12.5, 11.2]], [1.0, 0.9], 30.0, [[0.05, 0.0], [-0.05, 0.0]], [0.02, -0.03])
    p0, l0, ke0 = _momenta(st)
    _run(st, _coef(0.05, 0.5, damping_time=1.0), 4000)
    p1, l1, ke1 = _momenta(st)
    gap = np.linalg.norm(st.pos[1] - st.pos[0]) - 1.9
    assert gap > 0 and st.vel[0, 1] < -1e-3  # they met, were deflected, and separated (no wrap)
    assert np.allclose(p1, p0, atol=1e-15)
    assert l1 == pytest.approx(l0, rel=1e-10)  # round-off over 4000 steps of |x||p| ~ 10 |L|
    assert ke1 < ke0
    assert abs(st.omg[0] - 0.02) > 1e-3  # the spin really changed through the tangential force


def test_head_on_elastic_collision_restitution():
    # no damping, no friction: a head-on Hertz collision is perfectly elastic (e = 1 to O(dt^2))
    st = _state([[10.0, 10.0], [12.5, 10.0]], [1.0, 1.0], 30.0, [[0.01, 0.0], [-0.01, 0.0]], [0.0, 0.0])
    _run(st, _coef(0.1, 0.0), 6000)
    e = (st.vel[1, 0] - st.vel[0, 0]) / 0.02
    assert e == pytest.approx(1.0, abs=1e-4)
    st = _state([[10.0, 10.0], [12.5, 10.0]], [1.0, 1.0], 30.0, [[0.01, 0.0], [-0.01, 0.0]], [0.0, 0.0])
    _run(st, _coef(0.1, 0.0, damping_time=2.0), 6000)
    e = (st.vel[1, 0] - st.vel[0, 0]) / 0.02
    assert 0.0 < e < 0.9


def test_energy_conserved_without_damping_and_friction():
    """Velocity Verlet, fixed cell, mu = 0, no dashpot, no drag: a compressed 50-grain packing
    with random velocities keeps E = KE + sum (4/15) sqrt(R*) n^(5/2) over 1e5 steps.

    Tolerance: the Verlet shadow-energy oscillation is O((omega dt)^2) of the vibrational
    energy; with dt = 0.05 sqrt(m*/k_max) we accept 1e-4 relative, and require no drift
    (first and last tenth agree to 1e-5 relative).
    """
    pk = dem.make_frictional_packing(50, 1e-2, 0.2, seed=4, friction=0.0)
    st = dem._State(pk.positions, pk.radii, pk.box_length, 0.5)
    rng = np.random.default_rng(0)
    st.vel[:] = rng.normal(0.0, 0.02, (50, 2))
    st.omg[:] = 0.0
    ov_max = st.contacts()[3].max()
    k_max = math.sqrt(0.5 * pk.radii.max() * 2 * ov_max)
    dt = 0.05 * math.sqrt(0.5 * math.pi * pk.radii.min() ** 2 / k_max)
    coef = _coef(dt, 0.0)
    coef = coef._replace(r_max=float(pk.radii.max()), r_min=float(pk.radii.min()))
    _run(st, coef, 1)  # forces of the start
    energies = []
    for res in _run(st, coef, 100_000, chunk=1000):
        energies.append(res[2] + res[4])  # kinetic + Hertz energy after the call's last step
    energies = np.array(energies)
    e0 = energies[0]
    assert np.abs(energies / e0 - 1).max() < 1e-4
    tenth = len(energies) // 10
    assert abs(energies[-tenth:].mean() / energies[:tenth].mean() - 1) < 1e-5
    assert st.rebuilds > 1 or np.abs(st.disp).max() > 0  # grains really moved


def test_friction_without_damping_never_creates_energy():
    """mu = 0.5, no dashpot, no drag, fixed cell: E = KE + Hertz + sum F_t^2 / (2 k_t) is the
    energy of the incremental Mindlin spring; sliding and the unloading rescaling can only remove
    it. It must never rise by more than the Verlet oscillation (1e-5 E at this dt, see above)
    and must fall (grains shaken by random velocities slide)."""
    pk = dem.make_frictional_packing(50, 1e-2, 0.2, seed=4, friction=0.5)
    st = dem._State(pk.positions, pk.radii, pk.box_length, 0.5)
    i, j = pk.spring_pairs.T
    where = np.searchsorted(st.pi * 50 + st.pj, i * 50 + j)
    d = pk.positions[j] - pk.positions[i]
    d -= pk.box_length * np.round(d / pk.box_length)
    r = np.linalg.norm(d, axis=1)
    t = np.stack([-d[:, 1], d[:, 0]], axis=1) / r[:, None]
    st.ft[where] = (pk.spring_forces * t).sum(axis=1)  # start from the packing's own springs
    st.ap[where] = np.sqrt(pk.radii[i] * pk.radii[j] / (pk.radii[i] + pk.radii[j]) * (pk.radii[i] + pk.radii[j] - r))
    rng = np.random.default_rng(0)
    st.vel[:] = rng.normal(0.0, 0.02, (50, 2))
    st.omg[:] = rng.normal(0.0, 0.02, 50)
    ktf = dem.shear_stiffness_factor(0.3)
    k_max = math.sqrt(0.5 * pk.radii.max() * 2 * st.contacts()[3].max())
    coef = _coef(0.05 * math.sqrt(0.5 * math.pi * pk.radii.min() ** 2 / k_max), 0.5)
    coef = coef._replace(r_max=float(pk.radii.max()), r_min=float(pk.radii.min()))
    _run(st, coef, 1)
    energies = []
    for _ in range(50):
        res = _run(st, coef, 400, chunk=400)[-1]
        live = st.ap > 0
        energies.append(res[2] + res[4] + np.sum(st.ft[live] ** 2 / (2 * ktf * st.ap[live])))
    energies = np.array(energies)
    assert np.diff(energies).max() < 2e-5 * energies[0]
    assert energies[-1] < 0.95 * energies[0]


def _reference_forces(pos, vel, omg, radii, mass, inertia, length, ft, ap, pairs, dt, mu, ktf, tau, drag):
    """Naive per-pair transcription of the contact law (module docstring of dem.py)."""
    frc = -drag * mass[:, None] * vel
    trq = -drag * inertia * omg
    ft = ft.copy()
    for k, (i, j) in enumerate(pairs):
        d = pos[j] - pos[i]
        d -= length * np.round(d / length)
        r = np.linalg.norm(d)
        ov = radii[i] + radii[j] - r
        if ov <= 0:
            ft[k] = 0.0
            continue
        n = d / r
        t = np.array([-n[1], n[0]])
        a = math.sqrt(radii[i] * radii[j] / (radii[i] + radii[j]) * ov)
        fn_el = 2 / 3 * a * ov
        li, lj = radii[i] - ov / 2, radii[j] - ov / 2
        dv = vel[j] - vel[i]
        vn = dv @ n
        vt = dv @ t - (omg[i] * li + omg[j] * lj)
        fn = max(fn_el - tau * a * vn, 0.0)
        f = ft[k] * (a / ap[k] if ap[k] > a else 1.0) + ktf * a * vt * dt
        cap = mu * fn_el
        if abs(f) >= cap:
            f = math.copysign(cap, f)
            ftot = f
        else:
            ftot = min(max(f + tau * ktf * a * vt, -cap), cap)
        ft[k] = f
        on_i = -fn * n + ftot * t
        frc[i] += on_i
        frc[j] -= on_i
        trq[i] += li * ftot
        trq[j] += lj * ftot
    return frc, trq, ft


def test_kernel_step_matches_naive_reference():
    rng = np.random.default_rng(7)
    n, length = 40, 12.0
    radii = rng.uniform(0.8, 1.2, n)
    st = _state(rng.uniform(0, length, (n, 2)), radii, length, rng.normal(0, 0.05, (n, 2)), rng.normal(0, 0.05, n))
    fn_guess = 0.05
    st.ft[:] = rng.uniform(-1, 1, st.ft.shape) * 0.5 * fn_guess  # some above the cap, some below
    st.ap[:] = rng.uniform(0.0, 0.5, st.ap.shape)  # some contacts unload (a < ap)
    pos0, vel0, omg0, ft0, ap0 = st.pos.copy(), st.vel.copy(), st.omg.copy(), st.ft.copy(), st.ap.copy()
    dt, mu, tau, drag = 0.02, 0.5, 1.5, 0.01
    coef = _coef(dt, mu, damping_time=tau, drag=drag)
    out = _dem_steps_kernel(st.pos, st.vel, st.omg, st.frc, st.trq, st.disp, st.box, st.radii, st.mass,
                            st.inertia, st.pi, st.pj, st.ft, st.ap, coef, 1, True)
    assert out[0] == 1
    # the first half kick uses zero forces, so the forces are evaluated at x + v dt with v
    pos1 = (pos0 + vel0 * dt) % length
    assert np.allclose(st.pos, pos1, atol=1e-13)
    touching = (np.linalg.norm(((pos1[st.pj] - pos1[st.pi]) + length / 2) % length - length / 2, axis=1)
                < radii[st.pi] + radii[st.pj])
    assert touching.sum() > 20
    frc, trq, ft = _reference_forces(pos1, vel0, omg0, radii, st.mass, st.inertia, length, ft0, ap0,
                                     np.stack([st.pi, st.pj], 1), dt, mu, dem.shear_stiffness_factor(0.3), tau, drag)
    assert np.allclose(st.frc, frc, rtol=1e-12, atol=1e-15)
    assert np.allclose(st.trq, trq, rtol=1e-12, atol=1e-15)
    assert np.allclose(st.ft, ft, rtol=1e-12, atol=1e-15)
    # the final half kick
    assert np.allclose(st.vel, vel0 + 0.5 * dt * frc / st.mass[:, None], rtol=1e-12, atol=1e-15)
