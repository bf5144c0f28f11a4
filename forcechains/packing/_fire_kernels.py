"""numba kernels of the enthalpy minimiser (private; plain arrays in, plain arrays out).

State layout shared with fire.py:
  s (n, 2) scaled positions x / L (unwrapped between neighbour-list rebuilds), v (n, 2) velocities
  in length / time (unit masses), the cell is the extra coordinate u = c log L with velocity vu.
  fstate = [L, vu, dt, alpha, dt_max], istate = [n_positive, n_negative, steps, rebuilds].
"""
import math

import numpy as np

from .._numba import njit
from ..geometry import _neighbor_images_kernel
from .potentials import _force_stiffness, _pair_coefficient

# FIRE 2.0 parameters (Guenole et al., Comput. Mater. Sci. 173, 109584 (2020), table 1), except
# the delay: Bitzek's N_min = 5 instead of 20 took 37 % fewer steps to a residual of 1e-5
# (median of 8 seeds, N = 3000, p = 1e-3; no worse at p = 1e-4 and 1e-1)
N_DELAY = 5
F_INC = 1.1
F_DEC = 0.5
ALPHA0 = 0.25
F_ALPHA = 0.99


@njit
def _build_list_kernel(s, radii, box, skin, law):
    """Wrap s into [0, 1) and list all pair images within r_i + r_j + skin.

    Returns (pi, pj int32, shift (m, 2) int8, rsum, coefficient). Images beyond +-127 cannot
    occur: a pair within reach is at most a few cells apart even in the smallest cells.
    """
    n = s.shape[0]
    for p in range(n):
        for d in range(2):
            s[p, d] -= math.floor(s[p, d])
            if s[p, d] >= 1.0:  # floor of a tiny negative number rounds up to exactly 1
                s[p, d] = 0.0
    x = s * box
    ii, jj, img = _neighbor_images_kernel(x, radii, box, skin)
    m = ii.shape[0]
    # compact types: the force loop streams this list every step (26 instead of 48 bytes a pair)
    pi = np.empty(m, dtype=np.int32)
    pj = np.empty(m, dtype=np.int32)
    shift = np.empty((m, 2), dtype=np.int8)
    rsum = np.empty(m)
    coef = np.empty(m)
    for k in range(m):
        pi[k] = ii[k]
        pj[k] = jj[k]
        shift[k, 0] = img[k, 0]
        shift[k, 1] = img[k, 1]
        rsum[k] = radii[ii[k]] + radii[jj[k]]
        coef[k] = _pair_coefficient(radii[ii[k]], radii[jj[k]], law)
    return pi, pj, shift, rsum, coef


@njit
def _forces_kernel(s, box, pi, pj, shift, rsum, coef, law, force):
    """Fill `force` (n, 2) with the net contact force on each grain.

    Returns (virial sum_c F l, sum_c F, number of contacts, sum_c dF/dn).
    """
    force[:] = 0.0
    virial = 0.0
    fsum = 0.0
    ksum = 0.0
    nc = 0
    for k in range(pi.shape[0]):
        i = pi[k]
        j = pj[k]
        dx = (s[j, 0] - s[i, 0] + shift[k, 0]) * box
        dy = (s[j, 1] - s[i, 1] + shift[k, 1]) * box
        r2 = dx * dx + dy * dy
        sig = rsum[k]
        if r2 < sig * sig:
            r = math.sqrt(r2)
            f, kk = _force_stiffness(sig - r, coef[k], law)
            virial += f * r
            fsum += f
            ksum += kk
            nc += 1
            g = f / r
            fx = g * dx
            fy = g * dy
            force[i, 0] -= fx
            force[i, 1] -= fy
            force[j, 0] += fx
            force[j, 1] += fy
    return virial, fsum, nc, ksum


@njit
def _fire_kernel(s, v, radii, law, target_p2d, cell_factor, skin, dt_factor, fstate, istate, n_steps,
                 residual_tol, pressure_tol):
    """Advance FIRE 2.0 on the enthalpy H = U + P A over (positions, log L) by up to n_steps.

    Stops early when max_i |F_i| / <F> <= residual_tol and |p_2D / P - 1| <= pressure_tol.
    Updates s, v, fstate, istate in place. Returns [converged, residual, pressure error,
    n_contacts, mean force, virial pressure p_2D].
    """
    n = s.shape[0]
    box = fstate[0]
    vu = fstate[1]
    dt = fstate[2]
    alpha = fstate[3]
    dt_max = fstate[4]
    n_pos = istate[0]
    n_neg = istate[1]
    steps = istate[2]
    rebuilds = istate[3]
    sig_max = 2.0 * radii.max()
    force = np.zeros((n, 2))

    pi, pj, shift, rsum, coef = _build_list_kernel(s, radii, box, skin, law)
    rebuilds += 1
    s_ref = s.copy()
    box_ref = box
    virial, fsum, nc, ksum = _forces_kernel(s, box, pi, pj, shift, rsum, coef, law, force)

    converged = 0.0
    residual = np.inf
    perr = np.inf
    for step in range(n_steps + 1):
        area = box * box
        fu = (virial - 2.0 * area * target_p2d) / cell_factor
        fmax2 = 0.0
        power = fu * vu
        vv = vu * vu
        ff = fu * fu
        for p in range(n):
            f0 = force[p, 0]
            f1 = force[p, 1]
            q = f0 * f0 + f1 * f1
            if q > fmax2:
                fmax2 = q
            power += f0 * v[p, 0] + f1 * v[p, 1]
            vv += v[p, 0] * v[p, 0] + v[p, 1] * v[p, 1]
            ff += q
        perr = virial / (2.0 * area * target_p2d) - 1.0
        residual = math.sqrt(fmax2) * nc / fsum if nc > 0 else np.inf
        if residual <= residual_tol and abs(perr) <= pressure_tol:
            converged = 1.0
            break
        if step == n_steps:
            break
        if nc > 0:
            # the stability limit of the explicit step follows the current contact stiffness
            dt_max = dt_factor / math.sqrt(ksum / nc)
        if power > 0.0:
            n_pos += 1
            n_neg = 0
            if n_pos > N_DELAY:
                dt = min(dt * F_INC, dt_max)
                alpha *= F_ALPHA
        else:
            n_pos = 0
            n_neg += 1
            dt = max(dt * F_DEC, 1e-3 * dt_max)
            alpha = ALPHA0
            # step back half a step and stop (FIRE 2.0 correction)
            for p in range(n):
                s[p, 0] -= 0.5 * dt * v[p, 0] / box
                s[p, 1] -= 0.5 * dt * v[p, 1] / box
                v[p, 0] = 0.0
                v[p, 1] = 0.0
            box *= math.exp(-0.5 * dt * vu / cell_factor)
            vu = 0.0
            vv = 0.0
        dt = min(dt, dt_max)
        # semi-implicit Euler, then FIRE mixing of v towards F, with norms after the kick
        vu += dt * fu
        vv = vu * vu
        for p in range(n):
            v[p, 0] += dt * force[p, 0]
            v[p, 1] += dt * force[p, 1]
            vv += v[p, 0] * v[p, 0] + v[p, 1] * v[p, 1]
        mix = alpha * math.sqrt(vv / ff) if ff > 0.0 else 0.0
        keep = 1.0 - alpha
        vu = keep * vu + mix * fu
        box_new = box * math.exp(dt * vu / cell_factor)
        dmax2 = 0.0
        for p in range(n):
            v[p, 0] = keep * v[p, 0] + mix * force[p, 0]
            v[p, 1] = keep * v[p, 1] + mix * force[p, 1]
            s[p, 0] += dt * v[p, 0] / box
            s[p, 1] += dt * v[p, 1] / box
            d0 = s[p, 0] - s_ref[p, 0]
            d1 = s[p, 1] - s_ref[p, 1]
            q = d0 * d0 + d1 * d1
            if q > dmax2:
                dmax2 = q
        box = box_new
        steps += 1
        # a pair missing from the list needs l0 >= sig + skin at the last rebuild; it cannot
        # overlap while lam (sig + skin) - 2 L max|ds| >= sig, with lam = L / L_ref
        lam = box / box_ref
        if 2.0 * box * math.sqrt(dmax2) + max(0.0, 1.0 - lam) * sig_max >= lam * skin:
            pi, pj, shift, rsum, coef = _build_list_kernel(s, radii, box, skin, law)
            rebuilds += 1
            s_ref[:] = s
            box_ref = box
        virial, fsum, nc, ksum = _forces_kernel(s, box, pi, pj, shift, rsum, coef, law, force)

    fstate[0] = box
    fstate[1] = vu
    fstate[2] = dt
    fstate[3] = alpha
    fstate[4] = dt_max
    istate[0] = n_pos
    istate[1] = n_neg
    istate[2] = steps
    istate[3] = rebuilds
    mean_force = fsum / nc if nc > 0 else 0.0
    return np.array([converged, residual, perr, float(nc), mean_force, virial / (2.0 * box * box)])


@njit
def _build_absolute_list_kernel(x, radii, box, skin, law):
    """Wrap absolute positions x into [0, box) and list all pair images within reach.

    Returns (pi, pj, image (m, 2) float64, rsum, coefficient).
    """
    n = x.shape[0]
    for p in range(n):
        for d in range(2):
            x[p, d] -= math.floor(x[p, d] / box) * box
            if x[p, d] >= box or x[p, d] < 0.0:
                x[p, d] = 0.0
    pi, pj, img = _neighbor_images_kernel(x, radii, box, skin)
    m = pi.shape[0]
    image = np.empty((m, 2))
    rsum = np.empty(m)
    coef = np.empty(m)
    for k in range(m):
        image[k, 0] = img[k, 0]
        image[k, 1] = img[k, 1]
        rsum[k] = radii[pi[k]] + radii[pj[k]]
        coef[k] = _pair_coefficient(radii[pi[k]], radii[pj[k]], law)
    return pi, pj, image, rsum, coef


@njit
def _pair_state_kernel(x, box, pi, pj, image, rsum, coef, law):
    """Per listed pair of absolute positions: (F, dF/dn, l, unit normal (m, 2) from i to j).

    The branch vector is evaluated as (x_j - x_i) + image * box, the order contacts.py uses,
    so that the minimiser and the checks see bit-identical forces. F = k = 0 off contact.
    """
    m = pi.shape[0]
    force = np.zeros(m)
    stiff = np.zeros(m)
    length = np.empty(m)
    normal = np.empty((m, 2))
    for k in range(m):
        i = pi[k]
        j = pj[k]
        dx = (x[j, 0] - x[i, 0]) + image[k, 0] * box
        dy = (x[j, 1] - x[i, 1]) + image[k, 1] * box
        r = math.sqrt(dx * dx + dy * dy)
        length[k] = r
        normal[k, 0] = dx / r
        normal[k, 1] = dy / r
        if r < rsum[k]:
            force[k], stiff[k] = _force_stiffness(rsum[k] - r, coef[k], law)
    return force, stiff, length, normal


@njit
def _clear_rattlers_kernel(x, box, pi, pj, image, rsum, rattler, sweeps):
    """Move rattlers (only) straight out of their remaining overlaps, Gauss-Seidel fashion.

    Lowers U without touching the load-bearing grains. Returns the number of overlaps left.
    """
    left = 0
    for _ in range(sweeps):
        left = 0
        for k in range(pi.shape[0]):
            i = pi[k]
            j = pj[k]
            if i == j or not (rattler[i] or rattler[j]):
                continue
            dx = (x[j, 0] - x[i, 0]) + image[k, 0] * box
            dy = (x[j, 1] - x[i, 1]) + image[k, 1] * box
            r = math.sqrt(dx * dx + dy * dy)
            gap = rsum[k] - r
            if gap < 0.0:
                continue
            left += 1
            # a relative margin so that the contact is open after rounding
            move = gap + 1e-12 * rsum[k]
            wi = 0.5 if (rattler[i] and rattler[j]) else (1.0 if rattler[i] else 0.0)
            wj = 1.0 - wi
            x[i, 0] -= wi * move * dx / r
            x[i, 1] -= wi * move * dy / r
            x[j, 0] += wj * move * dx / r
            x[j, 1] += wj * move * dy / r
        if left == 0:
            break
    return left
