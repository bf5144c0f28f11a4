"""Private numba kernels of the collapse quality (Houdayer & Hartmann, PRB 70, 014418 (2004)) and
of its minimisation (Nelder-Mead) for one set or several.

Plain arrays in and out, no validation: forcechains.scaling validates, prepares and wraps.
The data are `n_curves` curves laid end to end: curve c occupies [starts[c], starts[c + 1]) of
the flat arrays f, m2, err, with f strictly increasing inside a curve. Curve c is rescaled as
x = ax[c] (f - fc[c]) exp(a logn[c]),  y = by[c] exp(-phi logn[c]) m2,  dy likewise,
where a = 1 / (2 nu) and logn[c] = log N of that curve.
"""
import math

import numpy as np

from ._numba import njit


@njit
def _quality_kernel(f, m2, err, starts, logn, fc, ax, by, phi, a, x_max, mask, use_mask):
    """Sum of squared normalised residuals to the local master curve, and the number of points.

    The window is mask (use_mask) or |x| <= x_max (otherwise). A point of the window counts when
    at least one other curve brackets its x with a pair x_j <= x < x_{j+1} inside the window
    (neighbours from outside the window would let curves pulled apart still "collapse").
    Its master-curve value is the weighted (1 / dy^2) straight-line fit through all such pairs,
    evaluated at x, with the fit's variance added to the point's own.
    """
    n_curves = starts.shape[0] - 1
    n = f.shape[0]
    x = np.empty(n)
    y = np.empty(n)
    w = np.empty(n)
    inside = np.empty(n, dtype=np.bool_)
    for c in range(n_curves):
        sx = ax[c] * math.exp(a * logn[c])
        sy = by[c] * math.exp(-phi * logn[c])
        for p in range(starts[c], starts[c + 1]):
            x[p] = sx * (f[p] - fc[c])
            y[p] = sy * m2[p]
            d = sy * err[p]
            w[p] = 1.0 / (d * d)
            inside[p] = mask[p] if use_mask else abs(x[p]) <= x_max
    total = 0.0
    count = 0
    for c in range(n_curves):
        for p in range(starts[c], starts[c + 1]):
            xp = x[p]
            if not inside[p]:
                continue
            # Moments in u = x - xp: the intercept at u = 0 is the master-curve value, and
            # centring avoids the cancellation of K Kxx - Kx^2 at large |x|.
            k0 = 0.0
            ku = 0.0
            ky = 0.0
            kuu = 0.0
            kuy = 0.0
            m = 0
            for d in range(n_curves):
                if d == c:
                    continue
                lo = starts[d]
                hi = starts[d + 1] - 1
                if hi <= lo or xp < x[lo] or xp > x[hi]:
                    continue
                while hi - lo > 1:
                    mid = (lo + hi) // 2
                    if x[mid] <= xp:
                        lo = mid
                    else:
                        hi = mid
                if not (inside[lo] and inside[hi]):
                    continue
                for q in (lo, hi):
                    u = x[q] - xp
                    k0 += w[q]
                    ku += w[q] * u
                    ky += w[q] * y[q]
                    kuu += w[q] * u * u
                    kuy += w[q] * u * y[q]
                m += 1
            if m == 0:
                continue
            delta = k0 * kuu - ku * ku
            if not delta > 0.0:
                continue
            yfit = (kuu * ky - ku * kuy) / delta
            var_fit = kuu / delta
            r = y[p] - yfit
            total += r * r / (1.0 / w[p] + var_fit)
            count += 1
    return total, count


@njit
def _grid_kernel(f, m2, err, starts, logn, fcs, avals, phis, x_max, mask, use_mask, min_points, min_per_curve):
    """Mean quality S on the grid fcs x avals x phis, one common f_c.

    The points are mask (use_mask) or the window |x| <= x_max; inf where S averages fewer than
    min_points points or (window) a curve has fewer than min_per_curve points inside.
    """
    n_curves = starts.shape[0] - 1
    out = np.full((fcs.shape[0], avals.shape[0], phis.shape[0]), np.inf)
    ones = np.ones(n_curves)
    fcv = np.empty(n_curves)
    for i in range(fcs.shape[0]):
        fcv[:] = fcs[i]
        for j in range(avals.shape[0]):
            few = False
            for c in range(0 if use_mask else n_curves):
                half = x_max * math.exp(-avals[j] * logn[c])
                inside = 0
                for p in range(starts[c], starts[c + 1]):
                    if abs(f[p] - fcs[i]) <= half:
                        inside += 1
                if inside < min_per_curve:
                    few = True
            if few:
                continue
            for k in range(phis.shape[0]):
                total, count = _quality_kernel(f, m2, err, starts, logn, fcv, ones, ones, phis[k], avals[j], x_max, mask, use_mask)
                if count >= min_points:
                    out[i, j, k] = total / count
    return out


@njit
def _objective(p, joint, f, m2, err, starts, logn, x_max, mask, min_count, box, decay, omega, shift, owner, ref,
               fc, ax, by):
    """S on the frozen window mask, inf outside the box (phi, a, f_c in box = (phi_lo, phi_hi,
    a_lo, a_hi, fc_lo, fc_hi); f_c unbounded in the joint fit) or where fewer than min_count
    points count. fc, ax, by: work arrays of one entry per curve.

    One set (joint False): p = (phi, a, f_c[, c[, d]]), with the correction factor
    1 + c N^{-omega/2} (decay = N^{-omega/2}; inf where it is not positive) and, with shift, the
    pseudo-critical point f_c - d N^{-1/(2 nu) - omega/2}.
    Several sets (joint True; owner: the set of each curve): p = (phi, a, f_c of each set,
    log A and log B of each set but the reference set ref, whose A = B = 1).
    """
    phi = p[0]
    a = p[1]
    if not (box[2] <= a <= box[3] and box[0] <= phi <= box[1]):
        return np.inf
    n_curves = logn.shape[0]
    if joint:
        n_sets = p.shape[0] // 3
        for c in range(n_curves):
            s = owner[c]
            fc[c] = p[2 + s]
            if s == ref:
                ax[c] = 1.0
                by[c] = 1.0
            else:
                k = s if s < ref else s - 1
                ax[c] = math.exp(p[2 + n_sets + k])
                by[c] = math.exp(p[2 + n_sets + (n_sets - 1) + k])
    else:
        if not box[4] <= p[2] <= box[5]:
            return np.inf
        for c in range(n_curves):
            ax[c] = 1.0
            by[c] = 1.0
            fc[c] = p[2]
        if p.shape[0] > 3:
            for c in range(n_curves):
                corr = 1.0 + p[3] * decay[c]
                if corr <= 0.0:
                    return np.inf
                by[c] = 1.0 / corr
            if shift:
                for c in range(n_curves):
                    fc[c] -= p[4] * math.exp(-(a + 0.5 * omega) * logn[c])
    total, count = _quality_kernel(f, m2, err, starts, logn, fc, ax, by, phi, a, x_max, mask, True)
    return total / count if count >= min_count and count > 0 else np.inf


@njit
def _sort_simplex(sim, fsim):
    """Order the vertices by S, stably (ties keep their order; NaN last)."""
    n = fsim.shape[0]
    for i in range(1, n):
        v = fsim[i]
        row = sim[i].copy()
        j = i
        while j > 0 and (v < fsim[j - 1] or (fsim[j - 1] != fsim[j - 1] and v == v)):
            fsim[j] = fsim[j - 1]
            sim[j] = sim[j - 1]
            j -= 1
        fsim[j] = v
        sim[j] = row


@njit
def _nelder_mead_kernel(x0, steps, xatol, fatol, maxiter, maxfev, joint, f, m2, err, starts, logn, x_max, mask,
                        min_count, box, decay, omega, shift, owner, ref):
    """Minimise _objective by Nelder-Mead from the simplex x0, x0 + steps[i] e_i.

    The moves, stopping rules and evaluation budget are those of scipy.optimize.minimize
    (method 'Nelder-Mead', adaptive False, no bounds), with a stable order of tied vertices.
    Returns (x, S).
    """
    n = x0.shape[0]
    n_curves = logn.shape[0]
    fc = np.empty(n_curves)
    ax = np.empty(n_curves)
    by = np.empty(n_curves)
    sim = np.empty((n + 1, n))
    for i in range(n + 1):
        sim[i] = x0
    for i in range(n):
        sim[i + 1, i] = x0[i] + steps[i]
    fsim = np.full(n + 1, np.inf)
    calls = 0
    for k in range(n + 1):
        if calls >= maxfev:
            break
        calls += 1
        fsim[k] = _objective(sim[k], joint, f, m2, err, starts, logn, x_max, mask, min_count, box, decay, omega, shift,
                             owner, ref, fc, ax, by)
    _sort_simplex(sim, fsim)
    xbar = np.empty(n)
    iterations = 1
    while calls < maxfev and iterations < maxiter:
        done = True
        for k in range(1, n + 1):
            for i in range(n):
                if not abs(sim[k, i] - sim[0, i]) <= xatol:
                    done = False
            if not abs(fsim[0] - fsim[k]) <= fatol:
                done = False
        if done:
            break
        xbar[:] = sim[0]
        for k in range(1, n):
            xbar += sim[k]
        xbar /= n
        # Each trial point costs one evaluation; an exhausted budget abandons the step
        # (as scipy's budget exception does) and ends the loop.
        if calls >= maxfev:
            break
        calls += 1
        xr = 2.0 * xbar - sim[n]
        fxr = _objective(xr, joint, f, m2, err, starts, logn, x_max, mask, min_count, box, decay, omega, shift,
                         owner, ref, fc, ax, by)
        if fxr < fsim[0]:
            if calls >= maxfev:
                break
            calls += 1
            xe = 3.0 * xbar - 2.0 * sim[n]
            fxe = _objective(xe, joint, f, m2, err, starts, logn, x_max, mask, min_count, box, decay, omega, shift,
                             owner, ref, fc, ax, by)
            if fxe < fxr:
                sim[n] = xe
                fsim[n] = fxe
            else:
                sim[n] = xr
                fsim[n] = fxr
        elif fxr < fsim[n - 1]:
            sim[n] = xr
            fsim[n] = fxr
        else:
            shrink = False
            if calls >= maxfev:
                break
            calls += 1
            if fxr < fsim[n]:  # outside contraction
                xc = 1.5 * xbar - 0.5 * sim[n]
                fxc = _objective(xc, joint, f, m2, err, starts, logn, x_max, mask, min_count, box, decay, omega, shift,
                                 owner, ref, fc, ax, by)
                if fxc <= fxr:
                    sim[n] = xc
                    fsim[n] = fxc
                else:
                    shrink = True
            else:  # inside contraction
                xcc = 0.5 * xbar + 0.5 * sim[n]
                fxcc = _objective(xcc, joint, f, m2, err, starts, logn, x_max, mask, min_count, box, decay, omega,
                                  shift, owner, ref, fc, ax, by)
                if fxcc < fsim[n]:
                    sim[n] = xcc
                    fsim[n] = fxcc
                else:
                    shrink = True
            if shrink:
                exhausted = False
                for j in range(1, n + 1):
                    sim[j] = sim[0] + 0.5 * (sim[j] - sim[0])
                    if calls >= maxfev:
                        exhausted = True
                        break
                    calls += 1
                    fsim[j] = _objective(sim[j], joint, f, m2, err, starts, logn, x_max, mask, min_count, box,
                                         decay, omega, shift, owner, ref, fc, ax, by)
                if exhausted:
                    break
        iterations += 1
        _sort_simplex(sim, fsim)
    _sort_simplex(sim, fsim)
    return sim[0].copy(), np.min(fsim)
