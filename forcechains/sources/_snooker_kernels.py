"""Private numba kernels of the snooker flat-ensemble sampler (plain arrays, no validation).

A wheel is a row of 12 bond indices: 6 spokes (the bonds of an interior disk) then 6 rims (the
bonds between its consecutive neighbours). A move by t subtracts t from the spokes and adds t to
the rims; it leaves every disk balanced (see snooker.py).
"""
import numpy as np

from .._numba import njit


@njit
def _wheel_moves_kernel(forces, tau, wheels, rng, n_moves):
    """Advance the chain by `n_moves` wheel moves in place; return the number of moves made.

    Each move picks a wheel uniformly, finds the chord t in [-min(rims), +min(spokes)] on which
    all 12 forces stay >= 0, and draws t uniformly on it (hit-and-run along a discrete set of
    directions, which leaves the uniform measure on the polytope invariant). tau[w] accumulates
    the amplitude of wheel w, so the forces can be rebuilt exactly from it.
    """
    n_wheels = wheels.shape[0]
    for _ in range(n_moves):
        w = rng.integers(0, n_wheels)
        lo = np.inf
        hi = np.inf
        for a in range(6):
            s = forces[wheels[w, a]]
            if s < hi:
                hi = s
            r = forces[wheels[w, 6 + a]]
            if r < lo:
                lo = r
        t = (lo + hi) * rng.random() - lo
        # uniform on [-lo, hi); the rounding of the line above can step just past hi (a force
        # ~ -1e-16). Clamped, s - t >= 0 and r + t >= 0 hold exactly in floating point.
        if t > hi:
            t = hi
        elif t < -lo:
            t = -lo
        for a in range(6):
            forces[wheels[w, a]] -= t
            forces[wheels[w, 6 + a]] += t
        tau[w] += t
    return n_moves


@njit
def _rebuild_kernel(base, tau, wheels):
    """Forces base + sum_w tau[w] * (rims - spokes), summed afresh (the exact re-projection)."""
    out = base.copy()
    for w in range(wheels.shape[0]):
        t = tau[w]
        for a in range(6):
            out[wheels[w, a]] -= t
            out[wheels[w, 6 + a]] += t
    return out
