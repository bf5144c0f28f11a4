"""Normal contact laws between disks: Hertz and harmonic (docs/science.md, Packings).

Units: lengths in the mean radius R; forces in E'R^2 (Hertz) or kR (harmonic); energies in
E'R^3 or kR^2. Overlap n = r_i + r_j - |x_j - x_i|, effective radius R* = r_i r_j / (r_i + r_j).

    hertz:    F = (2/3) sqrt(R*) n^(3/2),  U = (4/15) sqrt(R*) n^(5/2),  dF/dn = sqrt(R*) n^(1/2)
    harmonic: F = n,                       U = n^2 / 2,                   dF/dn = 1

The kernels receive the law as an integer code (LAW_CODES) and a per-pair coefficient from
`_pair_coefficient` (sqrt(R*) for Hertz, 1 for harmonic), so the force loop has no branches on
strings and computes no square root of R* per step.
"""
from __future__ import annotations

import math

import numpy as np

from .. import _check
from .._numba import njit

LAW_CODES = {"harmonic": 0, "hertz": 1}


@njit
def _pair_coefficient(r_i, r_j, law):
    if law == 1:
        return math.sqrt(r_i * r_j / (r_i + r_j))
    return 1.0


@njit
def _force_stiffness(overlap, coefficient, law):
    """(F, dF/dn) at overlap > 0."""
    if law == 1:
        root = math.sqrt(overlap)
        return (2.0 / 3.0) * coefficient * overlap * root, coefficient * root
    return overlap, 1.0


def normal_force(overlap, r_i, r_j, law="hertz"):
    """Normal force magnitude for overlaps n (zero where n <= 0).

    Parameters
    ----------
    overlap : array_like, float64, n in units of R
    r_i, r_j : array_like, float64, radii (broadcast with overlap)
    law : 'hertz' or 'harmonic'

    Returns
    -------
    ndarray, float64: F in E'R^2 (Hertz) or kR (harmonic).
    """
    _check.choice("law", law, tuple(LAW_CODES))
    n = np.clip(np.asarray(overlap, dtype=np.float64), 0.0, None)
    if law == "harmonic":
        return n * np.ones(np.broadcast(n, r_i, r_j).shape)
    r_i = np.asarray(r_i, dtype=np.float64)
    r_j = np.asarray(r_j, dtype=np.float64)
    return (2.0 / 3.0) * np.sqrt(r_i * r_j / (r_i + r_j)) * n * np.sqrt(n)


def pair_energy(overlap, r_i, r_j, law="hertz"):
    """Elastic energy of a contact, U(n) with dU/dn = F(n) (zero where n <= 0)."""
    _check.choice("law", law, tuple(LAW_CODES))
    n = np.clip(np.asarray(overlap, dtype=np.float64), 0.0, None)
    if law == "harmonic":
        return 0.5 * n * n * np.ones(np.broadcast(n, r_i, r_j).shape)
    r_i = np.asarray(r_i, dtype=np.float64)
    r_j = np.asarray(r_j, dtype=np.float64)
    return (4.0 / 15.0) * np.sqrt(r_i * r_j / (r_i + r_j)) * n * n * np.sqrt(n)


def pressure_2d(pressure, law):
    """Target virial pressure p_2D of the cell for a reported pressure p (docs/science.md, Packings).

    Hertz: p = p_2D / (2R) with R = 1; harmonic: p = p_2D / k with k = 1.
    """
    _check.choice("law", law, tuple(LAW_CODES))
    return 2.0 * pressure if law == "hertz" else pressure
