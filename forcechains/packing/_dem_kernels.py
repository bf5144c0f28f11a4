"""numba kernels of the Hertz-Mindlin DEM (private; arrays and a record of coefficients in, no validation).

Units as in forcechains.packing.dem: lengths in R, forces in E'R^2, mass density 1 per area,
so time is in R sqrt(rho / E'). The caller (dem.py) validates, allocates and owns the loop.
"""
import math
from collections import namedtuple

import numpy as np

from .._numba import njit

#: The scalar coefficients of _dem_steps_kernel (floats, units of forcechains.packing.dem): dt the
#: time step; mu the Coulomb coefficient; kt_factor = 8 G* / E' (k_t = kt_factor a); tau_n, tau_t
#: the dashpot times; drag the background drag rate; p_target the target pressure; rate_max the
#: largest |dL / (L dt)| and err_width the relative pressure error at which the rate saturates;
#: skin the Verlet skin; r_max, r_min the largest and smallest radius (list validity).
DemCoefficients = namedtuple("DemCoefficients", ["dt", "mu", "kt_factor", "tau_n", "tau_t", "drag", "p_target",
                                                 "rate_max", "err_width", "skin", "r_max", "r_min"])


@njit
def _dem_steps_kernel(
    pos, vel, omg, frc, trq, disp, box, radii, mass, inertia,
    pi, pj, ft, ap, coef, n_steps, fixed_rate,
):
    """Advance a damped Hertz-Mindlin DEM by up to `n_steps` velocity-Verlet steps.

    pos, vel, frc, disp : (n, 2) positions, peculiar velocities, forces of the last step,
        peculiar displacement since the neighbour list was built (all updated in place)
    omg, trq : (n,) angular velocities and torques (in place)
    box : (3,) [L, strain rate dL/(L dt), L at list build] (in place)
    pi, pj : (m,) neighbour-list pairs i < j; ft, ap : (m,) scalar tangential spring force on
        i along t = z x n_ij and the contact radius a at its last update (in place)
    coef : DemCoefficients
    fixed_rate : if True the strain rate box[1] is held, otherwise set by the pressure loop

    Returns (steps done, list invalid, kinetic energy, pressure, Hertz energy, max |static
    force|, max |static torque|, sum of F_n, contacts, sliding contacts) after the last step
    done. The static force and torque are the elastic normal plus spring parts (no dashpot, no
    drag); they are evaluated only if all n_steps were done (else -1).
    """
    dt = coef.dt
    mu = coef.mu
    ktf = coef.kt_factor
    tau_n = coef.tau_n
    tau_t = coef.tau_t
    drag = coef.drag
    p_target = coef.p_target
    rate_max = coef.rate_max
    err_width = coef.err_width
    skin = coef.skin
    r_max = coef.r_max
    r_min = coef.r_min
    n = pos.shape[0]
    m = pi.shape[0]
    half = 0.5 * dt
    fs = np.zeros((n, 2))
    ts = np.zeros(n)
    p = 0.0
    upot = 0.0
    fsum = 0.0
    ncon = 0
    nslide = 0
    invalid = False
    done = 0
    for step in range(n_steps):
        last = step == n_steps - 1
        L = box[0]
        rate = box[1]
        for i in range(n):
            vel[i, 0] += half * frc[i, 0] / mass[i]
            vel[i, 1] += half * frc[i, 1] / mass[i]
            omg[i] += half * trq[i] / inertia[i]
        scale = 1.0 + rate * dt
        L_new = L * scale
        dmax2 = 0.0
        for i in range(n):
            for c in range(2):
                x = (pos[i, c] + vel[i, c] * dt) * scale
                x -= L_new * math.floor(x / L_new)
                if x >= L_new:
                    x = 0.0
                pos[i, c] = x
                disp[i, c] = (disp[i, c] + vel[i, c] * dt) * scale
            d2 = disp[i, 0] * disp[i, 0] + disp[i, 1] * disp[i, 1]
            if d2 > dmax2:
                dmax2 = d2
        box[0] = L_new
        L = L_new
        for i in range(n):
            frc[i, 0] = -drag * mass[i] * vel[i, 0]
            frc[i, 1] = -drag * mass[i] * vel[i, 1]
            trq[i] = -drag * inertia[i] * omg[i]
        if last:
            fs[:] = 0.0
            ts[:] = 0.0
        virial = 0.0
        upot = 0.0
        fsum = 0.0
        ncon = 0
        nslide = 0
        for k in range(m):
            i = pi[k]
            j = pj[k]
            dx = pos[j, 0] - pos[i, 0]
            dy = pos[j, 1] - pos[i, 1]
            dx -= L * math.floor(dx / L + 0.5)
            dy -= L * math.floor(dy / L + 0.5)
            rs = radii[i] + radii[j]
            r2 = dx * dx + dy * dy
            if r2 >= rs * rs:
                ft[k] = 0.0
                ap[k] = 0.0
                continue
            r = math.sqrt(r2)
            ov = rs - r
            nx = dx / r
            ny = dy / r
            a = math.sqrt(radii[i] * radii[j] / rs * ov)
            fn_el = (2.0 / 3.0) * a * ov
            ri = radii[i] - 0.5 * ov
            rj = radii[j] - 0.5 * ov
            dvx = vel[j, 0] - vel[i, 0] + rate * dx
            dvy = vel[j, 1] - vel[i, 1] + rate * dy
            vn = dvx * nx + dvy * ny
            vt = -dvx * ny + dvy * nx - (omg[i] * ri + omg[j] * rj)
            fn = fn_el - tau_n * a * vn
            if fn < 0.0:
                fn = 0.0
            # Mindlin: incremental stiffness kt = 8 G* a; on normal unloading the stored force
            # shrinks with a, so that |F_t| <= mu F_n stays consistent as contacts open.
            kt = ktf * a
            if ap[k] > a:
                ft[k] *= a / ap[k]
            ap[k] = a
            cap = mu * fn_el
            f = ft[k] + kt * vt * dt
            if abs(f) >= cap:
                f = math.copysign(cap, f)
                ft[k] = f
                ftot = f
                if cap > 0.0:
                    nslide += 1
            else:
                ft[k] = f
                ftot = f + tau_t * kt * vt
                if ftot > cap:
                    ftot = cap
                elif ftot < -cap:
                    ftot = -cap
            fxi = -fn * nx - ftot * ny
            fyi = -fn * ny + ftot * nx
            frc[i, 0] += fxi
            frc[i, 1] += fyi
            frc[j, 0] -= fxi
            frc[j, 1] -= fyi
            trq[i] += ri * ftot
            trq[j] += rj * ftot
            virial += fn_el * r
            upot += (4.0 / 15.0) * a * ov * ov
            fsum += fn_el
            ncon += 1
            if last:
                sxi = -fn_el * nx - ft[k] * ny
                syi = -fn_el * ny + ft[k] * nx
                fs[i, 0] += sxi
                fs[i, 1] += syi
                fs[j, 0] -= sxi
                fs[j, 1] -= syi
                ts[i] += ri * ft[k]
                ts[j] += rj * ft[k]
        for i in range(n):
            vel[i, 0] += half * frc[i, 0] / mass[i]
            vel[i, 1] += half * frc[i, 1] / mass[i]
            omg[i] += half * trq[i] / inertia[i]
        # p = p_2D / (2R), p_2D = sum F l / (2A)
        p = virial / (4.0 * L * L)
        if not fixed_rate:
            err = (p / p_target - 1.0) / err_width
            if err > 1.0:
                err = 1.0
            elif err < -1.0:
                err = -1.0
            box[1] = rate_max * err
        done = step + 1
        # The list holds every pair closer than r_i + r_j + skin at build; with affine scaling
        # by s = L / L_build and peculiar displacements <= dmax, an unlisted pair can touch only
        # if s (r_sum + skin) - 2 dmax < r_sum for some r_sum in [2 r_min, 2 r_max].
        s = L / box[2]
        dmax = math.sqrt(dmax2)
        slack = min(s * (2.0 * r_max + skin) - 2.0 * r_max, s * (2.0 * r_min + skin) - 2.0 * r_min)
        if slack - 2.0 * dmax <= 0.0:
            invalid = True
            break
    ke = 0.0
    for i in range(n):
        ke += 0.5 * mass[i] * (vel[i, 0] * vel[i, 0] + vel[i, 1] * vel[i, 1]) + 0.5 * inertia[i] * omg[i] * omg[i]
    fmax = 0.0
    tmax = 0.0
    if done == n_steps:
        for i in range(n):
            f2 = fs[i, 0] * fs[i, 0] + fs[i, 1] * fs[i, 1]
            if f2 > fmax:
                fmax = f2
            if abs(ts[i]) > tmax:
                tmax = abs(ts[i])
        fmax = math.sqrt(fmax)
    else:
        fmax = -1.0
        tmax = -1.0
    return done, invalid, ke, p, upot, fmax, tmax, fsum, ncon, nslide
