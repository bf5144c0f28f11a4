"""From a Packing to its contact network, and everything a user checks before trusting it.

Units (docs/science.md, Packings): lengths in the mean radius R; forces in E'R^2 (Hertz,
Hertz-Mindlin) or kR (harmonic); pressure p = p_2D / (2R) in E' (Hertz) or p_2D / k (harmonic),
p_2D = (1/2A) sum_c F_c l_c over the contacts of the periodic cell (tangential forces are normal
to the branch vector of disks and add nothing to it).

Rattlers. A grain with fewer than `min_contacts` load-bearing contacts cannot be in stable
balance: 3 (d + 1) without friction, 2 with friction (two opposite forces inside their friction
cones). The rule is applied iteratively (removing a rattler can make a neighbour one). Bonds
touching a rattler are not part of the network: a converged frictionless packing from
`make_packing` has none (its rattlers are moved out of their last tiny overlaps, which only
lowers the enthalpy); for any other packing their number and largest force are reported by
`packing_stats` (n_rattler_bonds, rattler_force_max) instead of being hidden. Force balance is
always checked with every contact, rattler bonds included, because those forces are real.
"""
from __future__ import annotations

import math

import numpy as np

from ._numba import njit
from .errors import InvalidInputError
from .geometry import _neighbor_images_kernel
from .records import ContactNetwork, Packing


@njit
def _rattlers_kernel(n, ci, cj, min_contacts):
    """Iteratively flag grains with fewer than min_contacts contacts. A self-image bond of a
    grain counts twice (it touches its own image on both sides)."""
    count = np.zeros(n, dtype=np.int64)
    for k in range(ci.shape[0]):
        count[ci[k]] += 1
        count[cj[k]] += 1
    start = np.zeros(n + 1, dtype=np.int64)
    for p in range(n):
        start[p + 1] = start[p] + count[p]
    fill = start[:-1].copy()
    other = np.empty(start[n], dtype=np.int64)
    for k in range(ci.shape[0]):
        other[fill[ci[k]]] = cj[k]
        fill[ci[k]] += 1
        other[fill[cj[k]]] = ci[k]
        fill[cj[k]] += 1
    rattler = np.zeros(n, dtype=np.bool_)
    stack = np.empty(n, dtype=np.int64)
    top = 0
    for p in range(n):
        if count[p] < min_contacts:
            rattler[p] = True
            stack[top] = p
            top += 1
    while top > 0:
        top -= 1
        p = stack[top]
        for q in range(start[p], start[p + 1]):
            o = other[q]
            if rattler[o]:
                continue
            count[o] -= 1
            if count[o] < min_contacts:
                rattler[o] = True
                stack[top] = o
                top += 1
    return rattler


def rattlers(n_particles, i, j, min_contacts=3):
    """Flag rattlers of a bond list (see the module docstring). Returns (n,) bool."""
    i = np.ascontiguousarray(i, dtype=np.int64)
    j = np.ascontiguousarray(j, dtype=np.int64)
    return _rattlers_kernel(int(n_particles), i, j, int(min_contacts))


def _all_contacts(packing: Packing):
    """Every touching pair image with its normal force, branch vector and overlap."""
    pos = np.ascontiguousarray(packing.positions)
    radii = np.ascontiguousarray(packing.radii)
    box = float(packing.box_length)
    i, j, image = _neighbor_images_kernel(pos, radii, box, 0.0)
    # this evaluation order is the minimiser's (packing/_fire_kernels.py): bit-identical forces
    branch = (pos[j] - pos[i]) + image * box
    length = np.sqrt(branch[:, 0] * branch[:, 0] + branch[:, 1] * branch[:, 1])
    overlap = radii[i] + radii[j] - length
    keep = overlap > 0.0
    i, j, image, branch, length, overlap = i[keep], j[keep], image[keep], branch[keep], length[keep], overlap[keep]
    if packing.law == "harmonic":
        force = overlap.copy()
    else:
        reff = radii[i] * radii[j] / (radii[i] + radii[j])
        force = (2.0 / 3.0) * np.sqrt(reff) * overlap * np.sqrt(overlap)
    tangential = None
    if packing.spring_pairs is not None:
        tangential = _match_springs(packing, i, j)
    return i, j, image, branch, length, overlap, force, tangential


def _match_springs(packing, i, j):
    """(m, 2) tangential force on i from j for each contact (zero where no spring is stored)."""
    n = packing.n_particles
    sp = packing.spring_pairs
    sf = packing.spring_forces
    a = np.minimum(sp[:, 0], sp[:, 1])
    b = np.maximum(sp[:, 0], sp[:, 1])
    sign = np.where(sp[:, 0] <= sp[:, 1], 1.0, -1.0)[:, None]
    if np.unique(a * n + b).size != a.size:
        raise InvalidInputError("spring_pairs: expected each pair once, got a repeated pair")
    key = a * n + b
    order = np.argsort(key)
    ckey = np.minimum(i, j) * n + np.maximum(i, j)
    pos = np.searchsorted(key[order], ckey)
    pos = np.minimum(pos, key.size - 1) if key.size else pos
    out = np.zeros((i.size, 2))
    if key.size:
        hit = key[order][pos] == ckey
        idx = order[pos[hit]]
        csign = np.where(i[hit] <= j[hit], 1.0, -1.0)[:, None]
        out[hit] = sf[idx] * sign[idx] * csign
    return out


def _balance(packing, i, j, branch, length, overlap, force, tangential, rattler):
    """(max |net force| over non-rattlers, max |net torque| over non-rattlers) with all contacts."""
    n = packing.n_particles
    normal = branch / length[:, None]
    fvec = force[:, None] * normal  # force on j from i
    net = np.empty((n, 2))
    for d in range(2):
        net[:, d] = np.bincount(j, fvec[:, d], minlength=n) - np.bincount(i, fvec[:, d], minlength=n)
    torque = np.zeros(n)
    if tangential is not None:
        for d in range(2):
            net[:, d] += np.bincount(i, tangential[:, d], minlength=n) - np.bincount(j, tangential[:, d], minlength=n)
        cross = normal[:, 0] * tangential[:, 1] - normal[:, 1] * tangential[:, 0]
        radii = packing.radii
        torque = (np.bincount(i, (radii[i] - 0.5 * overlap) * cross, minlength=n)
                  + np.bincount(j, (radii[j] - 0.5 * overlap) * cross, minlength=n))
    live = ~rattler
    if not live.any():
        return 0.0, 0.0
    f = np.hypot(net[live, 0], net[live, 1]).max()
    return float(f), float(np.abs(torque[live]).max())


def _analyse(packing: Packing):
    if not isinstance(packing, Packing):
        raise InvalidInputError(f"packing: expected a Packing, got {type(packing).__name__}")
    i, j, image, branch, length, overlap, force, tangential = _all_contacts(packing)
    n = packing.n_particles
    # Frictional disks can be stable on 2 contacts, frictionless ones need 3 (the DEM's rule too).
    mu = packing.params.get("friction")  # absent: a hand-made frictional packing, taken as mu > 0
    frictional = packing.law == "hertz-mindlin" and (mu is None or float(mu) > 0.0)
    min_contacts = 2 if frictional else 3
    rattler = _rattlers_kernel(n, i, j, min_contacts)
    bond = ~(rattler[i] | rattler[j])
    return dict(i=i, j=j, image=image, branch=branch, length=length, overlap=overlap, force=force,
                tangential=tangential, rattler=rattler, bond=bond, min_contacts=min_contacts)


def find_contacts(packing: Packing) -> ContactNetwork:
    """The contact network of a periodic packing.

    Parameters
    ----------
    packing : Packing

    Returns
    -------
    ContactNetwork with periodic=True, source='packing', bonds i < j (i == j only for a grain
    touching its own image) between non-rattlers, force = normal force magnitude, branch =
    x_j + image * L - x_i, image = periodic image of j seen from i, rattler flags, positions,
    radii, box = (L, L), and for frictional packings tangential = |F_t| (0 where no spring) and
    sliding = contacts at the Coulomb cap mu F_n (mu from packing.params['friction']).
    """
    a = _analyse(packing)
    b = a["bond"]
    tangential = sliding = None
    if a["tangential"] is not None:
        tangential = np.hypot(a["tangential"][b, 0], a["tangential"][b, 1])
        mu = float(packing.params.get("friction") or 0.0)
        # At the Coulomb cap to round-off: the DEM caps |F_t| at exactly mu F_n.
        sliding = (tangential >= mu * a["force"][b] * (1.0 - 1e-9)) & (mu * a["force"][b] > 0)
    box = float(packing.box_length)
    return ContactNetwork(
        n_nodes=packing.n_particles,
        i=a["i"][b],
        j=a["j"][b],
        force=a["force"][b],
        tangential=tangential,
        sliding=sliding,
        branch=a["branch"][b],
        image=a["image"][b],
        positions=packing.positions,
        radii=packing.radii,
        box=np.array([box, box]),
        periodic=True,
        rattler=a["rattler"],
        source="packing",
    )


def packing_stats(packing: Packing) -> dict:
    """Everything to check before trusting a packing (plain floats and ints).

    Keys: n_particles, n_contacts (network bonds), z = 2 n_contacts / N, z_no_rattlers (over
    non-rattlers), n_rattlers, area_fraction, mean_overlap and max_overlap (in R, over network
    bonds), mean_force, virial_pressure (docs/science.md, Packings; all contacts),
    target_pressure and pressure_error = p / p_target - 1 (when params carry 'pressure'),
    residual = max |net force| over non-rattlers / <F> (all contacts), n_rattler_bonds and
    rattler_force_max (/ <F>); frictional packings add torque_residual (/ (<F> R)) and
    mean_tangential.
    """
    a = _analyse(packing)
    n = packing.n_particles
    b = a["bond"]
    nb = int(b.sum())
    nr = int(a["rattler"].sum())
    force = a["force"]
    mean_force = float(force[b].mean()) if nb else 0.0
    box = float(packing.box_length)
    area = box * box
    p2d = float(np.sum(force * a["length"]) / (2.0 * area))
    pressure = p2d if packing.law == "harmonic" else p2d / 2.0
    fres, tres = _balance(packing, a["i"], a["j"], a["branch"], a["length"], a["overlap"], force,
                          a["tangential"], a["rattler"])
    scale = mean_force if mean_force > 0 else math.nan
    stats = {
        "n_particles": n,
        "n_contacts": nb,
        "z": 2.0 * nb / n,
        "z_no_rattlers": 2.0 * nb / (n - nr) if n > nr else 0.0,
        "n_rattlers": nr,
        "area_fraction": float(np.pi * np.sum(packing.radii ** 2) / area),
        "mean_overlap": float(a["overlap"][b].mean()) if nb else 0.0,
        "max_overlap": float(a["overlap"][b].max()) if nb else 0.0,
        "mean_force": mean_force,
        "virial_pressure": pressure,
        "residual": fres / scale,
        "n_rattler_bonds": int((~b).sum()),
        "rattler_force_max": float(force[~b].max() / scale) if (~b).any() else 0.0,
    }
    target = packing.params.get("pressure") if isinstance(packing.params, dict) else None
    if target:
        stats["target_pressure"] = float(target)
        stats["pressure_error"] = pressure / float(target) - 1.0
    if a["tangential"] is not None:
        t = np.hypot(a["tangential"][:, 0], a["tangential"][:, 1])
        stats["torque_residual"] = tres / scale
        stats["mean_tangential"] = float(t[b].mean()) if nb else 0.0
    return stats
