"""Frictionless packings at a target pressure: FIRE 2.0 on the enthalpy, then Newton.

Units: lengths in the mean radius R; forces in E'R^2 (Hertz) or kR (harmonic); pressure
p = p_2D / (2R) in E' (Hertz) or p = p_2D / k (harmonic), p_2D = (1/2A) sum_c F_c l_c.

Method. H(x, L) = U(x) + P_2D L^2 is minimised over the grain positions and the side L of the
periodic square cell.

1. FIRE 2.0 (Guenole et al., Comput. Mater. Sci. 173, 109584 (2020); FIRE: Bitzek et al., PRL
   97, 170201 (2006)), semi-implicit Euler, unit masses. Positions are kept scaled (s = x / L)
   so that a change of the cell coordinate u = c log L moves every grain affinely; its
   generalised force is -dH/du = (sum_c F_c l_c - 2 A P_2D) / c = 2A (p_2D - P_2D) / c. The
   cell factor c = cell_factor sqrt(2N) gives the cell mode a stiffness comparable to one
   grain's (sum_c k l^2 ~ 8 N k against z k ~ 4 k). The largest time step follows the current
   mean contact stiffness (dt_max = dt_factor / sqrt(<dF/dn>)), which makes the minimiser
   scale-free from p = 1e-6 to p = 0.3. A Verlet list with a skin is rebuilt (cell list,
   geometry.py) only when the largest displacement or the cell shrinkage could let an unlisted
   pair touch. The kernel advances a chunk of steps and returns; Python owns the loop.
2. Newton on the load-bearing network (non-rattlers, one grain pinned), the cell coordinate
   through a Schur complement, once FIRE's residual is below `newton_below` (or FIRE has
   crawled for `newton_stall_steps` below `newton_stall_below`). The sparse Hessian is
   factorised as a block L D L^T without pivoting (_ldl.py, nested dissection), which exists
   with positive pivots exactly when the Hessian is positive definite: a pivot <= 0 proves the
   state is not a stable minimum, and FIRE continues instead, so Newton never converges onto
   a saddle. Steps are damped by a line search on the gradient norm; the
   factorisation is reused while each step cuts that norm a hundredfold. Newton works on the
   absolute positions that are stored, so the residual a user recomputes from the file is the
   one reached here. Finally the rattlers (fewer than 3 contacts, iteratively) are moved
   straight out of their last tiny overlaps, which only lowers H. A rattler that cannot be
   moved out on its own (caged: squeezed between two load-bearing grains by nearly opposite
   contacts, a third neighbour just out of reach) still pushes on the network, so Newton's
   state is discarded and FIRE, which moves every grain, goes on until the contacts settle
   (counted in info["rattler_restarts"]).
"""
from __future__ import annotations

import math
import time

import numpy as np

from ..errors import ConvergenceError
from . import _fire_kernels as _k
from . import _ldl
from .potentials import LAW_CODES, pressure_2d


def minimize_enthalpy(
    positions,
    radii,
    box_length,
    law,
    pressure,
    *,
    residual_tol=1e-10,
    pressure_tol=1e-8,
    max_steps=1_000_000,
    skin=None,
    dt_factor=0.45,
    cell_factor=1.0,
    chunk=500,
    newton_below=1e-5,
    newton_stall_below=1e-3,
    newton_stall_steps=10_000,
    progress=None,
    time_limit=None,
):
    """Minimise U + P A from a start; inputs are assumed valid (make_packing validates).

    Returns (positions (n, 2) wrapped into [0, L), box_length, info dict); the caller judges
    convergence (make_packing recomputes the figures from the positions). Stops when FIRE or
    Newton meets the tolerances, or `max_steps` FIRE steps or `time_limit` seconds are used.
    Raises ConvergenceError (state None) only if the state stops being finite.

    Parameters
    ----------
    positions : (n, 2) float64 start; radii : (n,) float64; box_length : float
    law : 'hertz' or 'harmonic'; pressure : float, target p (normalisation of docs/science.md, Packings)
    residual_tol, pressure_tol : float, the stopping tolerances
    max_steps : int, FIRE step budget; time_limit : float seconds or None
    skin : float, Verlet skin (default 0.3 <r>); dt_factor : float, dt_max sqrt(<dF/dn>);
    cell_factor : float, c / sqrt(2N); chunk : int, FIRE steps per kernel call
    newton_below, newton_stall_below, newton_stall_steps : when Newton is tried (see module)
    progress : callable(steps, residual, pressure_error) or None
    """
    t0 = time.perf_counter()
    radii = np.ascontiguousarray(radii, dtype=np.float64)
    n = radii.shape[0]
    s = np.ascontiguousarray(positions, dtype=np.float64) / box_length
    v = np.zeros_like(s)
    code = LAW_CODES[law]
    target = pressure_2d(pressure, law)
    if skin is None:
        skin = 0.3 * float(np.mean(radii))
    c = cell_factor * math.sqrt(2.0 * n)
    # before the first contacts the step follows the stiffness expected at the target pressure:
    # <F> ~ 1.87 p_2D (z = 4, phi = 0.84), Hertz n = (<F> / ((2/3) sqrt(1/2)))^(2/3), k = sqrt(n / 2)
    k_guess = 1.0 if law == "harmonic" else math.sqrt(0.5 * (2.0 * pressure / 0.471) ** (2.0 / 3.0))
    dt_max = dt_factor / math.sqrt(k_guess)
    fstate = np.array([float(box_length), 0.0, 0.1 * dt_max, _k.ALPHA0, dt_max])
    istate = np.zeros(4, dtype=np.int64)
    out = None
    x = None
    newton_iterations = 0
    newton_tries = 0
    rattler_restarts = 0
    next_newton = newton_below
    polished = at_floor = False
    stall_from = -1
    fire_s = newton_s = fire_cpu = newton_cpu = 0.0
    while True:
        todo = min(chunk, max_steps - int(istate[2]))
        t1, c1 = time.perf_counter(), time.process_time()
        out = _k._fire_kernel(s, v, radii, code, target, c, skin, dt_factor, fstate, istate, max(todo, 0),
                              residual_tol, pressure_tol)
        fire_s += time.perf_counter() - t1
        fire_cpu += time.process_time() - c1
        finite = np.isfinite(fstate[0]) and np.isfinite(out[5]) and bool(np.all(np.isfinite(s)))
        if not finite:
            break
        if out[1] <= newton_stall_below and stall_from < 0:
            stall_from = int(istate[2])
        # Newton when FIRE is close, or when it has crawled for long below newton_stall_below
        stalled = stall_from >= 0 and istate[2] - stall_from >= newton_stall_steps
        if newton_below > 0 and (out[0] == 1.0 or out[1] <= next_newton or stalled):
            stall_from = int(istate[2])
            # Newton finishes on the absolute positions that will be stored, so that the figures
            # a user recomputes from the file are the ones converged here
            newton_tries += 1
            t1, c1 = time.perf_counter(), time.process_time()
            x = _absolute(s, float(fstate[0]))
            box, its, polished, at_floor, caged = _newton_polish(x, radii, float(fstate[0]), code, target, c,
                                                                 skin, residual_tol, pressure_tol)
            newton_iterations += its
            rattler_restarts += caged
            newton_s += time.perf_counter() - t1
            newton_cpu += time.process_time() - c1
            if polished or at_floor:
                # at the float64 floor FIRE cannot do better either: keep Newton's state
                fstate[0] = box
                break
            # Newton could not finish (an unstable state, or a caged rattler it cannot free): its
            # steps are discarded and FIRE goes on from where it was
            x = None
            if out[0] == 1.0:
                break
            # let FIRE bring the state ten times closer before the next attempt
            next_newton = 0.1 * min(next_newton, float(out[1]))
        if progress is not None:
            progress(int(istate[2]), float(out[1]), float(out[2]))
        if out[0] == 1.0:
            break
        if istate[2] >= max_steps or (time_limit is not None and time.perf_counter() - t0 > time_limit):
            break
    box = float(fstate[0])
    wall = time.perf_counter() - t0
    info = {
        "method": "FIRE 2.0 on the enthalpy (cell as a coordinate), Newton polish",
        "iterations": int(istate[2]),
        "neighbor_rebuilds": int(istate[3]),
        "fire_residual": float(out[1]),
        "newton_iterations": newton_iterations,
        "newton_attempts": newton_tries,
        "newton_converged": bool(polished),
        "newton_at_floor": bool(at_floor),
        "rattler_restarts": rattler_restarts,
        "wall_s": wall,
        "fire_s": fire_s,
        "newton_s": newton_s,
        "fire_cpu_s": fire_cpu,
        "newton_cpu_s": newton_cpu,
        "skin": float(skin),
        "dt_factor": float(dt_factor),
        "cell_factor": float(cell_factor),
    }
    if not finite:
        raise ConvergenceError(f"minimiser: expected a finite state, got NaN or inf after {info['iterations']} steps",
                               state=None)
    if x is None:
        x = _absolute(s, box)
    if progress is not None:
        progress(int(istate[2]), float(out[1]), float(out[2]))
    return x, box, info


def _absolute(s, box):
    """Absolute positions wrapped into [0, box)."""
    x = (s - np.floor(s)) * box
    x[(x >= box) | (x < 0.0)] = 0.0
    return x


def _backbone(x, radii, box, code, target, c, skin):
    """Neighbour list, rattlers and the enthalpy gradient of the load-bearing network.

    Bonds touching a rattler are left out (their grains are handled by clearing, not Newton).
    Returns a dict of the list, pair state, rattler flags, bond mask, gradient (g_x, g_u) and
    figures (residual over non-rattlers / <F>, pressure error).
    """
    from ..contacts import _rattlers_kernel

    n = radii.shape[0]
    pi, pj, shift, rsum, coef = _k._build_absolute_list_kernel(x, radii, box, skin, code)
    st = _pair_state(x, box, pi, pj, shift, rsum, coef, code)
    touch = st["force"] > 0.0
    rattler = _rattlers_kernel(n, pi[touch], pj[touch], 3)
    bond = touch & ~rattler[pi] & ~rattler[pj]
    out = dict(pi=pi, pj=pj, shift=shift, rsum=rsum, coef=coef, rattler=rattler, bond=bond, **st)
    _gradient(out, n, box, target, c)
    return out


def _pair_state(x, box, pi, pj, shift, rsum, coef, code):
    force, stiff, length, normal = _k._pair_state_kernel(x, box, pi, pj, shift, rsum, coef, code)
    return dict(force=force, stiff=stiff, length=length, normal=normal)


def _scatter(n, i, j, w):
    """(n, 2): sum of w over bonds ending at a grain minus over bonds starting there."""
    out = np.empty((n, 2))
    for d in range(2):
        out[:, d] = np.bincount(j, w[:, d], minlength=n) - np.bincount(i, w[:, d], minlength=n)
    return out


def _gradient(st, n, box, target, c):
    b = st["bond"]
    i, j = st["pi"][b], st["pj"][b]
    fvec = st["force"][b, None] * st["normal"][b]
    net = _scatter(n, i, j, fvec)
    area = box * box
    virial = float(np.sum(st["force"][b] * st["length"][b]))
    nb = int(b.sum())
    mean_force = float(st["force"][b].mean()) if nb else 0.0
    live = ~st["rattler"]
    fmax = float(np.hypot(net[live, 0], net[live, 1]).max()) if live.any() else 0.0
    st["g_x"] = -net
    st["g_u"] = -(virial - 2.0 * area * target) / c
    st["residual"] = fmax / mean_force if mean_force > 0 else math.inf
    st["pressure_error"] = virial / (2.0 * area * target) - 1.0
    st["merit"] = float(np.sum(net[live] ** 2) + st["g_u"] ** 2)


def _residual_all_contacts(st, n):
    """packing_stats' residual: max |net force, every touching pair counted| over non-rattlers
    / <F> over the bonds of the load-bearing network."""
    touch = st["force"] > 0.0
    if not st["bond"].any():
        return math.inf
    fvec = st["force"][touch, None] * st["normal"][touch]
    net = _scatter(n, st["pi"][touch], st["pj"][touch], fvec)
    live = ~st["rattler"]
    fmax = float(np.hypot(net[live, 0], net[live, 1]).max()) if live.any() else 0.0
    return fmax / float(st["force"][st["bond"]].mean())


def _factor(st, n, box, target, c, x):
    """Factorise the Hessian of the enthalpy on the load-bearing grains, or None if unstable.

    The Hessian over the non-rattler positions (one grain pinned, which removes the two
    translations) is factorised as L D L^T in 2x2 blocks without pivoting, in a nested-dissection
    order from the positions x (_ldl.py; it stores only L, in blocks: 62 MB against 165 MB for
    SuperLU's L and U at 40,000 grains). Such a factor has every pivot > 0 exactly when the
    matrix is positive definite (Sylvester), so a pivot <= 0 proves the state is not a stable
    minimum and no step is taken. The cell coordinate enters through its Schur complement,
    which must be > 0.
    """
    live = np.flatnonzero(~st["rattler"])
    if live.size < 2:
        return None
    sel = live[1:]
    free = -np.ones(n, dtype=np.int64)
    free[sel] = np.arange(sel.size)
    ldl = _ldl.factor_bonds(x[sel], free, st["pi"], st["pj"], st["bond"], st["force"], st["stiff"],
                            st["length"], st["normal"])
    if ldl is None:
        return None
    b = st["bond"]
    i, j = st["pi"][b], st["pj"][b]
    f, k, ell = st["force"][b], st["stiff"][b], st["length"][b]
    coupling = _scatter(n, i, j, ((k * ell - f) / c)[:, None] * st["normal"][b])
    area = box * box
    h = (np.sum(k * ell * ell - f * ell) + 4.0 * target * area) / (c * c)
    bvec = coupling[sel]
    kb = ldl.solve(bvec)
    schur = h - np.sum(bvec * kb)
    if not schur > 0.0:
        return None
    return {"ldl": ldl, "sel": sel, "bvec": bvec, "kb": kb, "schur": schur, "rattler": st["rattler"].copy()}


def _solve(solver, st, n):
    """Newton direction (dx (n, 2), du) for the gradient in st with a factorised Hessian."""
    sel = solver["sel"]
    kg = solver["ldl"].solve(st["g_x"][sel])
    du = (-st["g_u"] + np.sum(solver["bvec"] * kg)) / solver["schur"]
    dx = np.zeros((n, 2))
    dx[sel] = -(kg + solver["kb"] * du)
    return dx, du


def _clear_rattlers(x, box, st):
    """Move rattlers out of their overlaps; a rattler in a tight cage can take many sweeps."""
    for _ in range(20):
        if _k._clear_rattlers_kernel(x, box, st["pi"], st["pj"], st["shift"], st["rsum"], st["rattler"], 500) == 0:
            return True
    return False


def _newton_polish(x, radii, box, code, target, c, skin, residual_tol, pressure_tol, max_iter=60):
    """Newton iterations on the load-bearing network, then rattlers moved out of contact.

    Works on absolute positions x (modified in place); returns (box, iterations, success,
    at_floor, caged), at_floor meaning that it stopped in rounding noise short of the
    tolerances, caged that it stopped there but a rattler it could not move out of contact
    pushes the network by more than residual_tol (then at_floor is False: not a floor).
    A factorisation is reused (chord steps) while each step still cuts the squared gradient
    norm a hundredfold, and redone otherwise or when the rattlers change. Each step is damped
    (halved up to 6 times) until the squared gradient norm decreases, and kept below skin / 4
    so the neighbour list stays valid during the line search. Success means the stated
    tolerances hold (with a 10 % margin) with no overlap left on a rattler.
    """
    n = radii.shape[0]
    st = _backbone(x, radii, box, code, target, c, skin)
    it = 0
    success = False
    solver = None
    at_floor = caged = False
    while it < max_iter:
        # the margin covers the summation order of contacts.packing_stats (1e-16 relative)
        if st["residual"] <= 0.9 * residual_tol and abs(st["pressure_error"]) <= 0.9 * pressure_tol:
            _clear_rattlers(x, box, st)
            st = _backbone(x, radii, box, code, target, c, skin)
            clean = not np.any(st["force"][~st["bond"]] > 0.0)
            if clean and st["residual"] <= 0.9 * residual_tol and abs(st["pressure_error"]) <= 0.9 * pressure_tol:
                success = True
                break
        fresh = solver is None or not np.array_equal(solver["rattler"], st["rattler"])
        if fresh:
            solver = _factor(st, n, box, target, c, x)
            if solver is None:
                break
        dx, du = _solve(solver, st, n)
        biggest = float(np.abs(dx).max()) + box * abs(math.expm1(du / c)) if n else 0.0
        lam = min(1.0, 0.25 * skin / biggest) if biggest > 0 else 1.0
        accepted = False
        for _ in range(7 if fresh else 1):
            scale = math.exp(lam * du / c)
            x_try = (x + lam * dx) * scale
            box_try = box * scale
            trial = dict(st)
            trial.update(_pair_state(x_try, box_try, st["pi"], st["pj"], st["shift"], st["rsum"], st["coef"], code))
            trial["bond"] = st["bond"] & (trial["force"] > 0.0)
            _gradient(trial, n, box_try, target, c)
            if trial["merit"] < st["merit"]:
                accepted = True
                break
            lam *= 0.5
        it += 1
        if not accepted:
            if fresh:
                # no descent along a fresh Newton direction of a stable state: rounding noise,
                # the state is as balanced as float64 positions allow
                b = st["bond"]
                mean_overlap = float(np.mean(st["rsum"][b] - st["length"][b])) if b.any() else 0.0
                floor = 3.0 * (1.0 if code == 0 else 1.5) * float(np.spacing(box)) / max(mean_overlap, 1e-300)
                at_floor = st["residual"] <= 30.0 * floor
                if at_floor and not _clear_rattlers(x, box, st):
                    # the residual above leaves out the rattlers' contacts; a caged rattler keeps
                    # one and pushes its load-bearing neighbour (the 1e-6 slack keeps every state
                    # that make_packing would accept)
                    st = _backbone(x.copy(), radii, box, code, target, c, skin)
                    caged = _residual_all_contacts(st, n) > (1.0 + 1e-6) * residual_tol
                    at_floor = not caged
                break
            solver = None
            continue
        if trial["merit"] > 1e-2 * st["merit"]:
            solver = None
        x[:] = x_try
        box = box_try
        st = _backbone(x, radii, box, code, target, c, skin)
    return box, it, success, at_floor, caged
