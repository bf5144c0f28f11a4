"""Frictional Hertz-Mindlin packings of disks by damped discrete-element dynamics (DEM).

Frictional packings depend on their history, so unlike frictionless ones they are made by real
dynamics: disks start at random positions in a dilute periodic cell (area fraction
`phi_start`), their overlaps are relaxed at fixed cell, then the cell is shrunk affinely under
a feedback loop on the virial pressure until every grain is at rest and balanced.

Model (docs/science.md, Packings). Units: lengths in the mean radius R, forces in E'R^2 (E' = 1),
mass density 1 per unit area (disk mass m = pi r^2, moment of inertia m r^2 / 2), hence time in
R sqrt(rho / E'); pressure p = p_2D / (2R) in E' with p_2D = (1 / 2A) sum_c F_n,c l_c.

- normal: Hertz F_n = (2/3) sqrt(R*) n^(3/2) = (2/3) a n, a = sqrt(R* n), stiffness k_n = a;
  dashpot -tau_n k_n v_n (Kuwabara-Kono: proportional to a, as Hertz viscoelasticity requires);
  the total normal force is never attractive.
- tangential: Mindlin spring with history, incremented by k_t dxi with k_t = 8 G* a,
  G* = G / (2 (2 - nu_P)), G = E / (2 (1 + nu_P)), so 8 G* / E' = 2 (1 - nu_P) / (2 - nu_P)
  (0.8235 for the default nu_P = 0.3); in 2D the tangent t = z x n is unique, so the spring is
  one signed number along t and turns with the contact exactly; when a contact unloads (a
  decreases) the stored force is scaled by a_new / a_old; Coulomb cap |F_t| <= mu F_n (elastic
  F_n); dashpot -tau_t k_t v_t while sticking (the total also capped). Lever arm of grain i:
  r_i - n / 2, the centre of the overlap.
- background drag -drag (m v, I omega) on velocities relative to the affine flow, so that
  rattlers and long-wavelength modes come to rest; it vanishes in the static state.
- velocity Verlet with half-step velocities in the dissipative forces (as LAMMPS granular);
  dt = dt_factor sqrt(m*_min / k_max), k_max the Hertz stiffness sqrt(R*_max n) at n = the
  larger of 1.2 x the current largest overlap and 2.5 x the overlap expected at the target,
  recomputed between kernel calls (every `steps_per_call` steps).
- cell: L' = L (1 + rate dt), positions scaled affinely; rate = rate_max clip((p/p_t - 1) /
  err_width, -1, 1): full compression rate while dilute, proportional control near target.

Static when (defaults, docs/science.md, Packings): kinetic energy per grain < 1e-12 (E'R^3), max |sum of
contact forces on a grain| / <F_n> < 1e-6, max |torque| / (<F_n> R) < 1e-6 and
|p / p_target - 1| < 1e-4.

Rattler rule (frictional): a grain with fewer than 2 contacts, applied iteratively. With
friction a grain can be stable on 2 contacts (two opposite forces inside their friction cones),
never on 1; frictionless grains need 3 (d + 1), which is the rule used when mu = 0.
"""
from __future__ import annotations

import math
import time

import numpy as np

from .. import _check
from ..errors import ConvergenceError, ForceChainsError, InvalidInputError
from ..geometry import _neighbor_pairs_kernel
from ..records import Packing
from ._dem_kernels import DemCoefficients, _dem_steps_kernel

__all__ = ["make_frictional_packing", "shear_stiffness_factor", "frictional_rattlers"]


def shear_stiffness_factor(poisson):
    """8 G* / E' for identical grains: k_t = (8 G* / E') a in units of E'R."""
    poisson = _check.real("poisson", poisson, -1.0, 0.5, low_open=True)
    return 2.0 * (1.0 - poisson) / (2.0 - poisson)


def _estimated_overlap(pressure):
    """Mean overlap at `pressure` from p_2D = z phi <F> / (2 pi R) with z phi ~ 3.5 * 0.84.

    Only sets time scales (time step, damping, rates); never enters the result.
    """
    mean_force = 4.0 * math.pi * pressure / (3.5 * 0.84)
    return (1.5 * mean_force / math.sqrt(0.5)) ** (2.0 / 3.0)


def frictional_rattlers(n_particles, i, j, min_contacts=2):
    """Grains with fewer than `min_contacts` contacts, removed iteratively.

    Parameters
    ----------
    n_particles : int
    i, j : (m,) int64 contact endpoints
    min_contacts : int
        2 for frictional grains, 3 for frictionless ones (2D).

    Returns
    -------
    (n_particles,) bool, True for a rattler.
    """
    i = np.asarray(i, dtype=np.int64)
    j = np.asarray(j, dtype=np.int64)
    rattler = np.zeros(n_particles, dtype=bool)
    alive = np.ones(i.shape[0], dtype=bool)
    while True:
        count = np.bincount(i[alive], minlength=n_particles) + np.bincount(j[alive], minlength=n_particles)
        new = (count < min_contacts) & ~rattler
        if not new.any():
            return rattler
        rattler |= new
        alive &= ~(rattler[i] | rattler[j])


class _State:
    """Mutable DEM state (lives only inside make_frictional_packing)."""

    def __init__(self, positions, radii, box_length, skin):
        n = positions.shape[0]
        self.pos = positions.copy()
        self.radii = radii
        self.mass = math.pi * radii**2
        self.inertia = 0.5 * self.mass * radii**2
        self.vel = np.zeros((n, 2))
        self.omg = np.zeros(n)
        self.frc = np.zeros((n, 2))
        self.trq = np.zeros(n)
        self.disp = np.zeros((n, 2))
        self.box = np.array([box_length, 0.0, box_length])
        self.skin = skin
        self.pi = np.zeros(0, dtype=np.int64)
        self.pj = np.zeros(0, dtype=np.int64)
        self.ft = np.zeros(0)
        self.ap = np.zeros(0)
        self.rebuilds = 0
        self.rebuild_s = 0.0
        self.rebuild()

    def rebuild(self):
        """New Verlet list; springs of pairs present in both lists carry over."""
        t0 = time.perf_counter()
        length = self.box[0]
        if length < 2.0 * (2.0 * self.radii.max() + self.skin):
            raise ForceChainsError(
                f"box_length: expected >= {2.0 * (2.0 * self.radii.max() + self.skin):.3g} "
                f"(minimum image), got {length:.3g}; use more particles"
            )
        ii, jj = _neighbor_pairs_kernel(self.pos, self.radii, length, self.skin)
        n = self.pos.shape[0]
        key = ii * n + jj
        order = np.argsort(key, kind="stable")
        ii, jj, key = ii[order], jj[order], key[order]
        ft = np.zeros(ii.shape[0])
        ap = np.zeros(ii.shape[0])
        if self.pi.shape[0]:
            old = self.pi * n + self.pj
            where = np.searchsorted(old, key)
            where = np.minimum(where, old.shape[0] - 1)
            hit = old[where] == key
            ft[hit] = self.ft[where[hit]]
            ap[hit] = self.ap[where[hit]]
        self.pi, self.pj, self.ft, self.ap = ii, jj, ft, ap
        self.disp[:] = 0.0
        self.box[2] = length
        self.rebuilds += 1
        self.rebuild_s += time.perf_counter() - t0

    def contacts(self):
        """Touching pairs: (i, j, unit normal i->j, overlap, F_n elastic, spring force on i)."""
        length = self.box[0]
        d = self.pos[self.pj] - self.pos[self.pi]
        d -= length * np.floor(d / length + 0.5)
        r = np.sqrt((d**2).sum(axis=1))
        ov = self.radii[self.pi] + self.radii[self.pj] - r
        touch = ov > 0
        i, j = self.pi[touch], self.pj[touch]
        nrm = d[touch] / r[touch, None]
        ov = ov[touch]
        rstar = self.radii[i] * self.radii[j] / (self.radii[i] + self.radii[j])
        fn = (2.0 / 3.0) * np.sqrt(rstar * ov) * ov
        ft = self.ft[touch]
        return i, j, nrm, ov, fn, ft


def _check_positive_tol(name, value):
    return _check.real(name, value, 0.0, low_open=True)


def make_frictional_packing(
    n_particles,
    pressure,
    polydispersity=0.2,
    seed=0,
    friction=0.5,
    *,
    ke_tol=1e-12,
    force_tol=1e-6,
    torque_tol=1e-6,
    pressure_tol=1e-4,
    max_steps=5_000_000,
    max_wall_s=None,
    phi_start=0.5,
    poisson=0.3,
    damping=0.5,
    drag=0.02,
    compress_rate=2e-4,
    err_width=0.1,
    dt_factor=0.15,
    skin=0.3,
    steps_per_call=200,
    monitor=None,
    progress=None,
):
    """A static frictional Hertz-Mindlin packing at target pressure, by damped DEM.

    Parameters
    ----------
    n_particles : int, >= 16
    pressure : float, target p in E' (docs/science.md, Packings), in (0, 0.5]
    polydispersity : float, d in [0, 0.5): radii uniform in [1 - d, 1 + d]
    seed : int, seeds numpy's default_rng (radii, then positions)
    friction : float, Coulomb coefficient mu >= 0 (0 gives frictionless Hertz)
    ke_tol, force_tol, torque_tol, pressure_tol : float
        Static criterion: kinetic energy per grain (E'R^3), max residual force / <F_n>,
        max residual torque / (<F_n> R), |p / p_target - 1|.
    max_steps, max_wall_s : budget; when exhausted ConvergenceError carries the state reached.
    phi_start : float, area fraction of the random dilute start, in (0, 0.8)
    poisson : float, Poisson ratio nu_P of the grains (sets G*, hence k_t)
    damping : float, dashpot ratio: tau_n = tau_t = 2 damping / omega_0, with omega_0 the
        contact frequency at the estimated target overlap (damping = 0.5: half critical there)
    drag : float, background drag rate in units of omega_0
    compress_rate : float, maximal |dL / (L dt)| in units of omega_0
    err_width : float, relative pressure error at which the loop saturates
    dt_factor : float, dt = dt_factor sqrt(m*_min / k_max)
    skin : float, Verlet-list skin (R)
    steps_per_call : int, steps per kernel call (criteria are checked between calls)
    monitor : callable or None, called after every check with a dict (steps, wall_s,
        ke_per_grain, force_residual, torque_residual, pressure_error); for benchmarks
    progress : callable(steps, residual, pressure_error) or None, called after every check
        (the make_packing progress protocol)

    Returns
    -------
    Packing with law 'hertz-mindlin', spring_pairs (every touching pair i < j) and
    spring_forces (tangential force on i from j); `info` holds the convergence figures and
    the contact statistics (z, z without rattlers, sliding fraction, |F_t| / <F_n>, ...).

    Raises
    ------
    InvalidInputError for bad parameters; ConvergenceError(message, state) when the budget
    runs out.
    """
    t_start = time.perf_counter()
    cpu_start = time.process_time()
    n = _check.integer("n_particles", n_particles, minimum=16)
    pressure = _check.real("pressure", pressure, 0.0, 0.5, low_open=True)
    d = _check.real("polydispersity", polydispersity, 0.0, 0.5, high_open=True)
    seed = _check.integer("seed", seed, minimum=0)
    mu = _check.real("friction", friction, 0.0)
    ke_tol = _check_positive_tol("ke_tol", ke_tol)
    force_tol = _check_positive_tol("force_tol", force_tol)
    torque_tol = _check_positive_tol("torque_tol", torque_tol)
    pressure_tol = _check_positive_tol("pressure_tol", pressure_tol)
    max_steps = _check.integer("max_steps", max_steps, minimum=1)
    if max_wall_s is not None:
        max_wall_s = _check_positive_tol("max_wall_s", max_wall_s)
    phi_start = _check.real("phi_start", phi_start, 0.0, 0.8, low_open=True)
    ktf = shear_stiffness_factor(poisson)
    damping = _check.real("damping", damping, 0.0)
    drag = _check.real("drag", drag, 0.0)
    compress_rate = _check.real("compress_rate", compress_rate, 0.0, low_open=True)
    err_width = _check.real("err_width", err_width, 0.0, 1.0, low_open=True)
    dt_factor = _check.real("dt_factor", dt_factor, 0.0, 0.5, low_open=True)
    skin = _check.real("skin", skin, 0.0, low_open=True)
    steps_per_call = _check.integer("steps_per_call", steps_per_call, minimum=1)
    for name, fn in (("monitor", monitor), ("progress", progress)):
        if fn is not None and not callable(fn):
            raise InvalidInputError(f"{name}: expected a callable or None, got {type(fn).__name__}")
    params = dict(
        n_particles=n, pressure=pressure, polydispersity=d, seed=seed, friction=mu, ke_tol=ke_tol,
        force_tol=force_tol, torque_tol=torque_tol, pressure_tol=pressure_tol, phi_start=phi_start,
        poisson=float(poisson), damping=damping, drag=drag, compress_rate=compress_rate,
        err_width=err_width, dt_factor=dt_factor, skin=skin, method="dem",
    )

    rng = np.random.default_rng(seed)
    radii = rng.uniform(1.0 - d, 1.0 + d, n)
    length = math.sqrt(math.pi * float(np.sum(radii**2)) / phi_start)
    positions = rng.uniform(0.0, length, (n, 2))
    st = _State(positions, radii, length, skin)

    n_est = _estimated_overlap(pressure)
    m_star_min = 0.5 * math.pi * radii.min() ** 2
    omega0 = math.sqrt(math.sqrt(0.5 * n_est) / (0.5 * math.pi))
    tau = 2.0 * damping / omega0
    rstar_max = 0.5 * radii.max()

    def time_step(max_overlap):
        k_max = math.sqrt(rstar_max * max(2.5 * n_est, 1.2 * max_overlap))
        return dt_factor * math.sqrt(m_star_min / k_max)

    coef = DemCoefficients(
        dt=0.0, mu=mu, kt_factor=ktf, tau_n=tau, tau_t=tau, drag=drag * omega0, p_target=pressure,
        rate_max=compress_rate * omega0, err_width=err_width, skin=skin, r_max=float(radii.max()),
        r_min=float(radii.min()),
    )
    kernel_s = 0.0
    steps = 0
    last = {}

    def advance(n_steps, fixed_rate, coef_):
        nonlocal kernel_s, steps
        t0 = time.perf_counter()
        out = _dem_steps_kernel(
            st.pos, st.vel, st.omg, st.frc, st.trq, st.disp, st.box, st.radii, st.mass, st.inertia,
            st.pi, st.pj, st.ft, st.ap, coef_, n_steps, fixed_rate,
        )
        kernel_s += time.perf_counter() - t0
        steps += out[0]
        if out[1]:
            st.rebuild()
        return out

    def max_overlap():
        if not st.pi.shape[0]:
            return 0.0
        ov = st.contacts()[3]
        return float(ov.max()) if ov.size else 0.0

    # Phase 1: relax the random overlaps at fixed cell, frictionless, strongly damped.
    relax = coef._replace(mu=0.0, drag=max(drag, 0.2) * omega0)
    st.box[1] = 0.0
    relax_steps = 0
    while True:
        relax = relax._replace(dt=time_step(max_overlap()))
        out = advance(steps_per_call, True, relax)
        relax_steps += out[0]
        if out[0] == steps_per_call and out[3] < 1e-2 * pressure:
            break
        if steps >= max_steps or (max_wall_s is not None and time.perf_counter() - t_start > max_wall_s):
            break
    st.vel[:] = 0.0
    st.omg[:] = 0.0
    st.ft[:] = 0.0
    st.ap[:] = 0.0

    # Phase 2: compress under the pressure loop until static.
    ok = False
    first_close = None
    relax_wall = time.perf_counter() - t_start
    while steps < max_steps:
        coef = coef._replace(dt=time_step(max_overlap()))
        done, invalid, ke, p, upot, fmax, tmax, fsum, ncon, nslide = advance(steps_per_call, False, coef)
        if done < steps_per_call:
            continue
        mean_fn = fsum / ncon if ncon else 0.0
        last = dict(ke=ke / n, p=p, fres=fmax / mean_fn if mean_fn else math.inf,
                    tres=tmax / mean_fn if mean_fn else math.inf, upot=upot, ncon=ncon, nslide=nslide)
        p_err = abs(p / pressure - 1.0)
        if first_close is None and p_err < 1e-2:
            first_close = (steps, time.perf_counter() - t_start)
        if progress is not None:
            progress(steps, last["fres"], p_err)
        if monitor is not None:
            monitor(dict(steps=steps, wall_s=time.perf_counter() - t_start, ke_per_grain=last["ke"],
                         force_residual=last["fres"], torque_residual=last["tres"], pressure_error=p_err))
        if (
            last["ke"] < ke_tol
            and abs(p / pressure - 1.0) < pressure_tol
            and last["fres"] < force_tol
            and last["tres"] < torque_tol
        ):
            ok = True
            break
        if max_wall_s is not None and time.perf_counter() - t_start > max_wall_s:
            break

    info = _summary(st, mu, pressure, last)
    info.update(
        method="damped Hertz-Mindlin DEM, pressure feedback", iterations=int(steps), relax_steps=int(relax_steps), rebuilds=int(st.rebuilds),
        relax_wall_s=relax_wall,
        steps_to_pressure_1pct=int(first_close[0]) if first_close else -1,
        wall_to_pressure_1pct=float(first_close[1]) if first_close else -1.0,
        dt_final=coef.dt, wall_s=time.perf_counter() - t_start, kernel_s=kernel_s,
        cpu_s=time.process_time() - cpu_start,
        rebuild_s=st.rebuild_s, converged=ok,
    )
    packing = _packing(st, params, info)
    if not ok:
        raise ConvergenceError(
            f"make_frictional_packing: not static after {steps} steps ({info['wall_s']:.1f} s): "
            f"ke/grain {info['ke_per_grain']:.2e}, force residual {info['residual']:.2e}, "
            f"torque residual {info['torque_residual']:.2e}, pressure error {info['pressure_error']:.2e}",
            state=packing,
        )
    return packing


def _summary(st, mu, pressure, last):
    """Contact statistics of the current state (plain floats and ints, for HDF5 attributes)."""
    n = st.pos.shape[0]
    i, j, nrm, ov, fn, ft = st.contacts()
    rattler = frictional_rattlers(n, i, j, 2 if mu > 0 else 3)
    keep = ~(rattler[i] | rattler[j])
    mean_fn = float(fn.mean()) if fn.size else 0.0
    at = np.abs(ft)
    sliding = (at >= mu * fn * (1.0 - 1e-9)) & (mu * fn > 0)
    n_free = int(n - rattler.sum())
    length = float(st.box[0])
    p = float(np.sum(fn * (st.radii[i] + st.radii[j] - ov)) / (4.0 * length**2))
    return dict(
        pressure=p,
        pressure_error=abs(p / pressure - 1.0),
        ke_per_grain=float(last.get("ke", math.inf)),
        residual=float(last.get("fres", math.inf)),
        torque_residual=float(last.get("tres", math.inf)),
        n_contacts=int(i.shape[0]),
        z=2.0 * i.shape[0] / n,
        z_no_rattlers=2.0 * int(keep.sum()) / n_free if n_free else 0.0,
        n_rattlers=int(rattler.sum()),
        rattler_rule="fewer than 2 contacts, iterated" if mu > 0 else "fewer than 3 contacts, iterated",
        area_fraction=float(math.pi * np.sum(st.radii**2) / length**2),
        mean_overlap=float(ov.mean()) if ov.size else 0.0,
        max_overlap=float(ov.max()) if ov.size else 0.0,
        mean_force=mean_fn,
        sliding_fraction=float(sliding.mean()) if fn.size else 0.0,
        mobilised_99_fraction=float(np.mean(at >= 0.99 * mu * fn)) if mu > 0 and fn.size else 0.0,
        max_ft_over_mean_fn=float(at.max() / mean_fn) if mean_fn else 0.0,
        mean_ft_over_mean_fn=float(at.mean() / mean_fn) if mean_fn else 0.0,
        max_ft_over_mu_fn=float(np.max(at / (mu * fn))) if mu > 0 and fn.size else 0.0,
    )


def _packing(st, params, info):
    i, j, nrm, ov, fn, ft = st.contacts()
    tangent = np.stack([-nrm[:, 1], nrm[:, 0]], axis=1)
    return Packing(
        positions=st.pos.copy(), radii=st.radii.copy(), box_length=float(st.box[0]),
        law="hertz-mindlin", params=params, info=info,
        spring_pairs=np.stack([i, j], axis=1), spring_forces=ft[:, None] * tangent,
    )
