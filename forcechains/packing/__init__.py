"""Packings of disks at a target pressure in a periodic square cell.

Units (docs/science.md, Packings): lengths in the mean radius R; forces in E'R^2 (Hertz) or kR
(harmonic); pressure p = p_2D / (2R) in E' (Hertz) or p = p_2D / k (harmonic).

`make_packing` is the one entry point: frictionless laws ('hertz', 'harmonic') are minimised
by fire.minimize_enthalpy; 'hertz-mindlin' is dispatched to packing.dem (damped DEM).
"""
from __future__ import annotations

import inspect
import math

import numpy as np

from .. import _check
from ..errors import ConvergenceError, InvalidInputError
from ..records import FORCE_LAWS, Packing

__all__ = ["make_packing", "check_parameters", "check_start", "initial_state", "resolution_floor", "STARTS"]

DEFAULT_RESIDUAL_TOL = 1e-10
DEFAULT_PRESSURE_TOL = 1e-8
DEFAULT_MAX_STEPS = 1_000_000


#: The starts of make_packing: 'random' centres (the default), or a perturbed square 'lattice'
STARTS = ("random", "lattice")


def initial_state(n_particles, polydispersity, seed, area_fraction=0.6, start="random"):
    """The start: radii uniform in [1 - d, 1 + d] at area fraction `area_fraction`, and centres.

    'random': centres uniform in the cell (Poisson: density fluctuations at every wavelength).
    'lattice': a square lattice of k x k sites (N = k^2), each centre moved uniformly within
    +-1/4 of the spacing; no long-wavelength density fluctuations, and the radii (i.i.d.) are
    not ordered on it. Draws radii then positions from numpy's default_rng(seed); grains are
    then numbered in cell order (rows of cells two radii wide), which keeps neighbours close in
    memory and does not change the distribution. Returns (positions (n, 2), radii (n,), box_length).
    """
    rng = np.random.default_rng(seed)
    radii = rng.uniform(1.0 - polydispersity, 1.0 + polydispersity, n_particles)
    box = math.sqrt(math.pi * float(np.sum(radii * radii)) / area_fraction)
    if start == "lattice":
        k = math.isqrt(n_particles)
        a = box / k
        site = (np.arange(k) + 0.5) * a
        x, y = np.meshgrid(site, site)
        # within [a/4, L - a/4]: inside the cell without wrapping
        positions = np.column_stack([x.ravel(), y.ravel()]) + rng.uniform(-0.25 * a, 0.25 * a, (n_particles, 2))
    else:
        positions = rng.random((n_particles, 2)) * box
    cell = np.floor(positions / 2.0).astype(np.int64)
    order = np.lexsort((cell[:, 0], cell[:, 1]))
    return positions[order].copy(), radii[order].copy(), box


def check_start(start, n_particles, law):
    """Validate a start name for N grains and the law; returns it."""
    _check.choice("start", start, STARTS)
    if start == "lattice":
        if law == "hertz-mindlin":
            raise InvalidInputError("start: expected 'random' for hertz-mindlin (the DEM has its own start), got 'lattice'")
        if math.isqrt(n_particles) ** 2 != n_particles:
            raise InvalidInputError(f"start: expected N = k^2 grains for 'lattice', got N = {n_particles}")
    return start


def check_parameters(n_particles, pressure, polydispersity=0.2, law="hertz", seed=0, residual_tol=None,
                     pressure_tol=None, max_steps=None):
    """Validate make_packing's parameters (the CLI calls it before creating any file).

    Returns them cleaned, in the same order; raises InvalidInputError naming the bad value.
    """
    n_particles = _check.integer("n_particles", n_particles, minimum=2)
    pressure = _check.real("pressure", pressure, 0.0, 1.0, low_open=True)
    polydispersity = _check.real("polydispersity", polydispersity, 0.0, 1.0, high_open=True)
    _check.choice("law", law, FORCE_LAWS)
    seed = _check.integer("seed", seed, minimum=0)
    if residual_tol is not None:
        residual_tol = _check.real("residual_tol", residual_tol, 0.0, 1.0, low_open=True)
    if pressure_tol is not None:
        pressure_tol = _check.real("pressure_tol", pressure_tol, 0.0, 1.0, low_open=True)
    if max_steps is not None:
        max_steps = _check.integer("max_steps", max_steps, minimum=1)
    return n_particles, pressure, polydispersity, law, seed, residual_tol, pressure_tol, max_steps


def resolution_floor(law, box_length, mean_overlap):
    """Estimated residual float64 positions can resolve: ~3 (dF/dn / F) spacing(L).

    A grain can only be placed to within one unit in the last place of its coordinates
    (spacing(L) ~ 1.1e-16 L), which changes each contact force by dF/dn times that: relative to
    <F> it is 1.5 / n (Hertz) or 1 / n (harmonic) times spacing(L), n the mean overlap; a
    grain's ~5 contacts and 2 coordinates add up to about 3 times that (measured: harmonic
    N = 1000, p = 1e-4 stalls at 1.3e-10 against 1.1e-10 estimated). Residual tolerances below
    this are unreachable with positions stored as float64.
    """
    if not mean_overlap > 0:
        return float("nan")
    return 3.0 * (1.0 if law == "harmonic" else 1.5) * float(np.spacing(box_length)) / mean_overlap


def make_packing(
    n_particles,
    pressure,
    polydispersity=0.2,
    law="hertz",
    seed=0,
    *,
    residual_tol=None,
    pressure_tol=None,
    max_steps=None,
    friction=0.5,
    progress=None,
    initial_area_fraction=0.6,
    time_limit=None,
    start="random",
) -> Packing:
    """A static packing of `n_particles` disks at target pressure `pressure`.

    Parameters
    ----------
    n_particles : int, >= 2
    pressure : float, target p in (0, 1] (E' for Hertz, k for harmonic)
    polydispersity : float, d in [0, 1): radii uniform in [1 - d, 1 + d]
    law : 'hertz', 'harmonic' or 'hertz-mindlin' (frictional, by packing.dem)
    seed : int, >= 0; seeds numpy's default_rng (radii, then positions)
    residual_tol : float, stop when max_i |net force on i| / <F> <= residual_tol (default
        1e-10; frictional: the DEM default)
    pressure_tol : float, and |p / pressure - 1| <= pressure_tol (default 1e-8; frictional: the
        DEM default)
    max_steps : int, step budget (default 1e6 minimiser steps)
    friction : float, Coulomb coefficient, only for 'hertz-mindlin'
    progress : callable(steps, residual, pressure_error) or None, called every chunk of steps
    initial_area_fraction : float in (0, 1), density of the start (frictionless)
    time_limit : float seconds or None
    start : 'random' or 'lattice' (frictionless; initial_state): 'lattice' removes the start's
        long-wavelength density fluctuations, which the quench otherwise freezes into the forces

    Returns
    -------
    Packing; params hold every parameter and the seed, info the convergence figures
    (iterations, residual over non-rattlers, pressure, pressure_error, wall_s, n_rattlers, z, ...).

    Raises
    ------
    InvalidInputError for bad parameters; ConvergenceError (with `state`, the Packing reached,
    or None if the state was not finite) when the budget runs out.
    """
    n_particles, pressure, polydispersity, law, seed, residual_tol, pressure_tol, max_steps = check_parameters(
        n_particles, pressure, polydispersity, law, seed, residual_tol, pressure_tol, max_steps)
    if time_limit is not None:
        time_limit = _check.real("time_limit", time_limit, 0.0, low_open=True)
    if progress is not None and not callable(progress):
        raise InvalidInputError(f"progress: expected a callable or None, got {type(progress).__name__}")
    start = check_start(start, n_particles, law)
    if law == "hertz-mindlin":
        return _frictional(n_particles, pressure, polydispersity, seed, friction, residual_tol, pressure_tol,
                           max_steps, progress, time_limit)
    initial_area_fraction = _check.real("initial_area_fraction", initial_area_fraction, 0.0, 1.0,
                                        low_open=True, high_open=True)
    residual_tol = DEFAULT_RESIDUAL_TOL if residual_tol is None else residual_tol
    pressure_tol = DEFAULT_PRESSURE_TOL if pressure_tol is None else pressure_tol
    max_steps = DEFAULT_MAX_STEPS if max_steps is None else max_steps

    from ..contacts import packing_stats
    from .fire import minimize_enthalpy

    positions, radii, box = initial_state(n_particles, polydispersity, seed, initial_area_fraction, start)
    params = {
        "n_particles": n_particles,
        "pressure": pressure,
        "polydispersity": polydispersity,
        "law": law,
        "seed": seed,
        "residual_tol": residual_tol,
        "pressure_tol": pressure_tol,
        "max_steps": max_steps,
        "initial_area_fraction": initial_area_fraction,
        "generator": "numpy default_rng(seed): radii, then positions; grains renumbered in cell order",
    }
    if start != "random":
        params["start"] = start  # absent: the random start
    positions, box, info = minimize_enthalpy(
        positions, radii, box, law, pressure, residual_tol=residual_tol, pressure_tol=pressure_tol,
        max_steps=max_steps, progress=progress, time_limit=time_limit)
    packing = Packing(positions, radii, box, law, params, info)
    stats = packing_stats(packing)
    info = dict(info)
    info.update({k: stats[k] for k in ("residual", "pressure_error", "n_rattlers", "n_contacts", "z",
                                       "z_no_rattlers", "area_fraction", "mean_overlap", "max_overlap",
                                       "n_rattler_bonds")})
    info["pressure"] = stats["virial_pressure"]
    info["resolution_floor"] = resolution_floor(law, box, stats["mean_overlap"])
    converged = info["residual"] <= residual_tol and abs(info["pressure_error"]) <= pressure_tol
    info["converged"] = bool(converged)
    packing = Packing(positions, radii, box, law, params, info)
    if not converged:
        raise ConvergenceError(
            f"make_packing: expected residual <= {residual_tol:g} and |p/p_target - 1| <= {pressure_tol:g}, "
            f"got residual {info['residual']:.3e}, pressure error {info['pressure_error']:.3e} after "
            f"{info['iterations']} steps (float64 positions resolve the residual to about "
            f"{info['resolution_floor']:.0e} here)",
            state=packing,
        )
    return packing


def _frictional(n_particles, pressure, polydispersity, seed, friction, residual_tol, pressure_tol, max_steps,
                progress, time_limit):
    try:
        from . import dem
    except ImportError:
        raise InvalidInputError(
            "law: expected 'hertz' or 'harmonic', got 'hertz-mindlin' (forcechains.packing.dem is unavailable)"
        ) from None
    accepted = inspect.signature(dem.make_frictional_packing).parameters
    options = {"force_tol": residual_tol, "residual_tol": residual_tol, "pressure_tol": pressure_tol,
               "max_steps": max_steps, "progress": progress, "max_wall_s": time_limit}
    kwargs = {k: v for k, v in options.items() if v is not None and k in accepted}
    return dem.make_frictional_packing(n_particles, pressure, polydispersity, seed, friction=friction, **kwargs)
