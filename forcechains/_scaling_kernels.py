"""Private numba kernels of the collapse quality (Houdayer & Hartmann, PRB 70, 014418 (2004)).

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
