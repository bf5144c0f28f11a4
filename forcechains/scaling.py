"""Finite-size-scaling collapse of m2(f, N): quality, fit, bootstrap, universal curve.

Ansatz (docs/science.md, Finite-size scaling; paper eq. 1): m2(f, N) = N^phi M((f - f_c) N^{1/(2 nu)}).
Units: f and f_c in units of each sample's own mean normal force (as in M2Table); N is the
number of bonds; the scaling variable x = (f - f_c) N^{1/(2 nu)} and the rescaled
y = N^{-phi} m2 are dimensionless. The fit window is |x| <= x_max in these units.

The collapse quality S is the one of Houdayer & Hartmann, PRB 70, 014418 (2004): for every point
of one size inside the window, the master curve is the weighted straight line through the two
points of every other size that bracket its x; S is the mean of the squared deviations in units
of the combined (point + master-curve) errors, S ~ 1 for a perfect collapse. Standard errors
m2_err are floored at ERR_FLOOR * m2 (a point whose samples all agree has no usable noise
estimate, and an exactly zero error would give it infinite weight); where m2 = m2_err = 0 the
smallest positive floored error of that size is used.

The cost S(phi, nu, f_c) has several minima and correlated valleys: `fit_collapse` scans a coarse
grid over a physical box (phi in PHI_BOX, nu in NU_BOX, f_c around the peaks of m2 and the
spanning thresholds) and polishes the best distinct grid minima with Nelder-Mead in
(phi, 1/(2 nu), f_c). The window depends on (f_c, nu): it is frozen during a polish and then
recomputed from the result until the set of points stops changing, so S is minimised over a
fixed set of points each time (a moving window makes S discontinuous).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import _check
from ._scaling_kernels import _grid_kernel, _nelder_mead_kernel, _objective, _quality_kernel
from .errors import InvalidInputError
from .records import M2Table

#: default window |x| <= X_MAX (docs/collapse.md: chosen from the percolation control).
DEFAULT_X_MAX = 2.0
#: default height window m2 >= DEFAULT_HEIGHT * peak (docs/collapse.md).
DEFAULT_HEIGHT = 0.5
#: relative floor of the standard errors m2_err (see module docstring).
ERR_FLOOR = 1e-3
#: the global search box of the exponents.
PHI_BOX = (0.0, 1.5)
NU_BOX = (0.5, 5.0)
# The polish stays in the boxes the global grid searches: outside them, small or noisy tables
# have degenerate valleys (nu -> 10+, f_c in the tail where m2 ~ 0 collapses trivially).
_A_BOX = (0.5 / NU_BOX[1], 0.5 / NU_BOX[0])
#: x_max multipliers of the window scan that gives the systematic error over windows.
WINDOW_FACTORS = (0.5, 0.75, 1.5, 2.0)
#: a window of the scan enters the systematic error only if its S <= SYS_MAX_QUALITY * max(S, 1)
#: of the central fit: where S >> 1 the data do not scale there (e.g. |x| <= 4 on percolation,
#: S ~ 45), and such a window measures the breakdown of the ansatz, not an uncertainty.
SYS_MAX_QUALITY = 3.0
#: heights of the window scan in height mode.
HEIGHT_SCAN = (0.3, 0.4, 0.5, 0.6, 0.7)
#: the global grid search collapses the points with m2 >= START_HEIGHT * peak of their size: a
#: window that does not move with (nu, f_c), so small windows (nu -> 0) cannot win by luck.
START_HEIGHT = 0.5
# A fit needs at least this many points in its window (fewer collapse trivially).
_MIN_POINTS = 10
# Every size must have this many points in the window: otherwise tiny windows (nu -> 0) where
# a few noisy points happen to agree win the fit.
_MIN_PER_SIZE = 3
# _polish recomputes a window at most this many times (a window that keeps moving stops there).
_MAX_WINDOW_ITERATIONS = 8
# A recomputed window keeping fewer than this fraction of the first window's points is refused:
# it can otherwise run away to ever narrower windows (nu -> 0), see _polish.
_MIN_WINDOW_KEPT = 0.8
# S counts only if this fraction of the window's points have a bracketing pair of another size:
# pulling the curves apart (nu -> 0) otherwise leaves a few overlapping points that fit trivially.
_MIN_BRACKETED = 0.8
# Points of the global grid in f_c (over _fc_range), a = 1/(2 nu) (over NU_BOX) and phi (over
# PHI_BOX); a grid step is also the initial simplex step of the polish.
_GRID_FC = 21
_GRID_A = 19
_GRID_PHI = 31
# The polish starts from this many best grid minima: S has several minima and valleys.
_GRID_STARTS = 3
# Grid minima within this many steps of a chosen one (in every coordinate) are not distinct starts.
_GRID_SEPARATION = 2
# A warm start (bootstrap, systematics) takes the best of a 7^3 grid at these multiples of the
# global grid steps around it: polished directly it stays too close to its start.
_WARM_OFFSETS = np.linspace(-3.0, 3.0, 7)
# Half-width of the f_c search interval (_fc_range): this many spreads of the size peaks and
# spanning medians, plus this many threshold steps.
_FC_SPREADS = 2.0
_FC_STEPS = 5.0
# Nelder-Mead stops at these changes of the parameters (far below their errors) and of S, or after
# these numbers of iterations and of S evaluations per parameter.
_NM_XATOL = 1e-6
_NM_FATOL = 1e-9
_NM_ITERATIONS = 400
_NM_EVALUATIONS = 600
# Initial simplex step of the correction amplitude c and of the shift d.
_CORRECTION_STEP = 0.5
# Initial simplex steps of the universal fit: common phi and a = 1/(2 nu); per-set f_c, this many
# median threshold spacings but at least _JOINT_FC_MIN_STEP; per-set log A and log B.
_JOINT_STEPS = (0.05, 0.03)
_JOINT_FC_SPACINGS = 2
_JOINT_FC_MIN_STEP = 1e-4
_JOINT_LOG_AMP_STEP = 0.1
# The universal fit's second polish (Nelder-Mead stalls in 3n - 2 dimensions) scales the steps so.
_JOINT_RESTART_STEPS = 0.5
# A universal-fit replica restarts from the best of a 5 x 5 (phi, a) grid at these multiples of
# the polish steps around the central fit (see _joint_local_start) ...
_JOINT_OFFSETS = np.linspace(-2.0, 2.0, 5)
# ... skipping grid points with a = 1/(2 nu) outside this open range (nu outside (0.25, 25)).
_JOINT_A_RANGE = (0.02, 2.0)
# Percentiles bounding the central 68.27 % (one standard deviation of a normal) of the bootstrap.
_ONE_SIGMA_PERCENTILES = (15.865, 84.135)


@dataclass(frozen=True, slots=True)
class CollapseFit:
    """A fitted collapse m2 = N^phi M((f - f_c) N^{1/(2 nu)}) of one M2Table.

    phi, nu, f_c : best fit (f_c in units of the mean normal force)
    phi_err, nu_err, f_c_err : statistical errors, half the 15.9-84.1 % range of the bootstrap
        refits (NaN without bootstrap)
    quality : Houdayer-Hartmann S at the fit; n_points : points it averages
    window, window_kind : the window, |x| <= window ('x') or m2 >= window * peak ('height'); sizes : (s,) N of the sizes used; drop_smallest : sizes dropped
    *_sys_window : largest |change| of the estimate over the other windows of the scan whose S is
        at most SYS_MAX_QUALITY * max(quality, 1) (all of them are kept in `scan`)
    *_sys_sizes : |change| when the next smallest size is also dropped (NaN if < 3 sizes)
    scan : (r, 7) float64 rows (window, drop_smallest, phi, nu, f_c, quality, n_points) of the
        central fit and every systematic refit
    bootstrap : (K, 3) float64 refits (phi, nu, f_c); bootstrap_failed : refits that found no
        valid window (left out of the errors, reported)
    omega, correction, correction_err : the correction-to-scaling exponent (given) and the fitted
        amplitude c of 1 + c N^{-omega/2} with its error (NaN without the correction)
    shift, shift_err : the fitted d of x = (f - f_c) N^{1/(2 nu)} + d N^{-omega/2} (NaN without)
    error_kind : 'groups' (resampled independent units), 'samples' (resampled samples),
        'parametric' (m2 ~ normal(m2, m2_err): tables without samples, e.g. from CSV; ignores
        the correlation of m2 between thresholds) or 'none'
    """

    phi: float
    nu: float
    f_c: float
    phi_err: float
    nu_err: float
    f_c_err: float
    quality: float
    n_points: int
    window: float
    window_kind: str
    sizes: np.ndarray
    drop_smallest: int
    phi_sys_window: float
    nu_sys_window: float
    f_c_sys_window: float
    phi_sys_sizes: float
    nu_sys_sizes: float
    f_c_sys_sizes: float
    scan: np.ndarray
    bootstrap: np.ndarray
    error_kind: str
    bootstrap_failed: int = 0
    omega: float = float("nan")
    correction: float = float("nan")
    correction_err: float = float("nan")
    shift: float = float("nan")
    shift_err: float = float("nan")
    set_name: str = "default"

    def _sys(self, name):
        parts = [getattr(self, f"{name}_sys_window"), getattr(self, f"{name}_sys_sizes")]
        parts = [p for p in parts if np.isfinite(p)]
        return float(np.hypot(*parts)) if len(parts) == 2 else (float(parts[0]) if parts else float("nan"))

    @property
    def phi_sys(self) -> float:
        """Systematic error of phi: window and size spreads added in quadrature."""
        return self._sys("phi")

    @property
    def nu_sys(self) -> float:
        """Systematic error of nu: window and size spreads added in quadrature."""
        return self._sys("nu")

    @property
    def f_c_sys(self) -> float:
        """Systematic error of f_c: window and size spreads added in quadrature."""
        return self._sys("f_c")

    def to_dict(self) -> dict:
        """Plain JSON-ready dict (keys phi, phi_err, phi_sys, ..., fc, fc_err, fc_sys, window)."""
        out = {"set": self.set_name}
        for name, key in (("phi", "phi"), ("nu", "nu"), ("f_c", "fc")):
            out[key] = getattr(self, name)
            out[f"{key}_err"] = getattr(self, f"{name}_err")
            out[f"{key}_sys"] = self._sys(name)
            out[f"{key}_sys_window"] = getattr(self, f"{name}_sys_window")
            out[f"{key}_sys_sizes"] = getattr(self, f"{name}_sys_sizes")
        out.update(
            quality=self.quality,
            n_points=self.n_points,
            window=self.window,
            window_kind=self.window_kind,
            sizes=self.sizes.tolist(),
            drop_smallest=self.drop_smallest,
            error_kind=self.error_kind,
            n_bootstrap=int(self.bootstrap.shape[0]),
            bootstrap_failed=self.bootstrap_failed,
            omega=self.omega, correction=self.correction, correction_err=self.correction_err,
            shift=self.shift, shift_err=self.shift_err,
            scan=[dict(zip(("window", "drop_smallest", "phi", "nu", "fc", "quality", "n_points"), r)) for r in self.scan.tolist()],
        )
        return {k: (None if isinstance(v, float) and not np.isfinite(v) else v) for k, v in out.items()}


class _Curves:
    """Flat kernel arrays of the curves of one or more tables (private, built once per fit)."""

    def __init__(self, tables, drop_smallest, err_floor):
        f, m2, err, starts, logn, owner, sizes = [], [], [], [0], [], [], []
        for t, table in enumerate(tables):
            for q in range(drop_smallest, table.sizes.shape[0]):
                e = np.maximum(table.m2_err[q], err_floor * np.abs(table.m2[q]))
                if np.any(e > 0):
                    e = np.where(e > 0, e, e[e > 0].min())
                else:
                    raise InvalidInputError(f"m2: expected a non-zero m2 at some threshold of size N={table.sizes[q]:g}, got m2 = 0 everywhere")
                f.append(table.f)
                m2.append(table.m2[q])
                err.append(e)
                starts.append(starts[-1] + table.f.shape[0])
                logn.append(np.log(table.sizes[q]))
                owner.append(t)
                sizes.append(table.sizes[q])
        self.f = np.ascontiguousarray(np.concatenate(f))
        self.m2 = np.ascontiguousarray(np.concatenate(m2))
        self.err = np.ascontiguousarray(np.concatenate(err))
        self.starts = np.asarray(starts, dtype=np.int64)
        self.logn = np.asarray(logn, dtype=np.float64)
        self.owner = np.asarray(owner, dtype=np.int64)
        self.sizes = np.asarray(sizes, dtype=np.float64)
        self.curve_of_point = np.repeat(np.arange(len(logn)), np.diff(self.starts))

    def height_mask(self, height, m2=None):
        """Points where m2 >= height * (the maximum of m2 of their curve): parameter free."""
        m2 = self.m2 if m2 is None else m2
        peak = np.maximum.reduceat(m2, self.starts[:-1])
        return m2 >= height * peak[self.curve_of_point]

    def x(self, a, fc, ax):
        """Scaling variable of every point for per-curve fc and ax."""
        c = self.curve_of_point
        return ax[c] * (self.f - fc[c]) * np.exp(a * self.logn[c])

    def sum_quality(self, m2, phi, a, fc, ax, by, x_max, mask):
        use = mask is not None
        return _quality_kernel(self.f, m2, self.err, self.starts, self.logn, fc, ax, by, phi, a, x_max,
                               mask if use else np.zeros(1, dtype=np.bool_), use)


def _check_table(table, name="table"):
    if not isinstance(table, M2Table):
        raise InvalidInputError(f"{name}: expected an M2Table, got {type(table).__name__}")
    return table


def _check_sizes(table, drop_smallest, name="table"):
    s = table.sizes.shape[0]
    drop_smallest = _check.integer("drop_smallest", drop_smallest, minimum=0)
    if s - drop_smallest < 2:
        raise InvalidInputError(
            f"{name}: expected at least 2 sizes for a collapse, got {s} size(s) "
            f"{table.sizes.tolist()} with drop_smallest={drop_smallest}")
    if table.f.shape[0] < 2:
        raise InvalidInputError(f"{name}: expected at least 2 thresholds f, got {table.f.shape[0]}")
    return drop_smallest


def quality(table: M2Table, phi: float, nu: float, f_c: float, x_max: float = DEFAULT_X_MAX,
            err_floor: float = ERR_FLOOR) -> float:
    """Houdayer-Hartmann collapse quality S of `table` at (phi, nu, f_c) in the window |x| <= x_max.

    Parameters
    ----------
    table : M2Table with at least 2 sizes
    phi, nu : exponents of m2 = N^phi M((f - f_c) N^{1/(2 nu)}), nu > 0
    f_c : critical threshold in units of the mean normal force
    x_max : window half-width in the scaling variable x, > 0
    err_floor : relative floor of m2_err (module docstring)

    Returns
    -------
    float
        S, the mean squared deviation from the local master curve in units of the combined
        errors (~1 for a perfect collapse). Points with no other size bracketing them are left out.
    """
    table = _check_table(table)
    _check_sizes(table, 0)
    phi = _check.real("phi", phi)
    nu = _check.real("nu", nu, low=0.0, low_open=True)
    f_c = _check.real("f_c", f_c)
    x_max = _check.real("x_max", x_max, low=0.0, low_open=True)
    err_floor = _check.real("err_floor", err_floor, low=0.0)
    data = _Curves([table], 0, err_floor)
    ones = np.ones(data.logn.shape[0])
    total, count = data.sum_quality(data.m2, phi, 0.5 / nu, np.full_like(ones, f_c), ones, ones, x_max, None)
    if count == 0:
        raise InvalidInputError(
            f"x_max: expected a window |x| <= x_max holding points bracketed by another size, got none for "
            f"x_max={x_max:g} at phi={phi:g}, nu={nu:g}, f_c={f_c:g}")
    return total / count


def collapsed(table: M2Table, phi: float, nu: float, f_c: float):
    """Rescaled points of every size, for plotting and export.

    Returns
    -------
    x, y, dy : (s * k,) float64
        x = (f - f_c) N^{1/(2 nu)}, y = N^{-phi} m2, dy = N^{-phi} m2_err (not floored)
    size_index : (s * k,) int64 index into table.sizes
    """
    table = _check_table(table)
    phi = _check.real("phi", phi)
    nu = _check.real("nu", nu, low=0.0, low_open=True)
    f_c = _check.real("f_c", f_c)
    n = table.sizes[:, None]
    x = (table.f[None, :] - f_c) * n ** (0.5 / nu)
    scale = n ** (-phi)
    size_index = np.repeat(np.arange(table.sizes.shape[0]), table.f.shape[0])
    return x.ravel(), (scale * table.m2).ravel(), (scale * table.m2_err).ravel(), size_index


# ---------------------------------------------------------------- single-set fit internals


class _Objective:
    """S on a frozen window as a function of the fit's parameters (see _scaling_kernels._objective:
    one set, or several sets with owner and the reference set ref); inf where the parameters leave
    the box or fewer than min_count points count. minimise() is Nelder-Mead in a numba kernel
    (_scaling_kernels._nelder_mead_kernel): one call per polish, not one per S."""

    def __init__(self, data, m2, x_max, mask, min_count, omega=None, fc_box=(-np.inf, np.inf), shift=False,
                 ref=None):
        n = data.logn.shape[0]
        self.args = (ref is not None, data.f, m2, data.err, data.starts, data.logn, float(x_max), mask, int(min_count),
                     np.array([PHI_BOX[0], PHI_BOX[1], _A_BOX[0], _A_BOX[1], fc_box[0], fc_box[1]], dtype=np.float64),
                     np.ones(n) if omega is None else np.exp(-0.5 * omega * data.logn),
                     0.0 if omega is None else float(omega), bool(shift), data.owner, -1 if ref is None else int(ref))
        self.n_curves = n

    def __call__(self, p):
        work = [np.empty(self.n_curves) for _ in range(3)]
        return float(_objective(np.asarray(p, dtype=np.float64), *self.args, *work))

    def minimise(self, x0, steps):
        n = len(x0)
        x, s = _nelder_mead_kernel(np.asarray(x0, dtype=np.float64), np.asarray(steps, dtype=np.float64),
                                   _NM_XATOL, _NM_FATOL, _NM_ITERATIONS * n, _NM_EVALUATIONS * n, *self.args)
        return x, float(s)


def _curve_fc(data, p, omega, shift):
    """f_c of every curve: f_c, or with the shift f_c - d N^{-1/(2 nu) - omega/2} (pseudo-critical point)."""
    fc = np.full(data.logn.shape[0], p[2])
    if shift:
        fc -= p[4] * np.exp(-(p[1] + 0.5 * omega) * data.logn)
    return fc


def _window_single(data, p, x_max, omega=None, shift=False):
    ones = np.ones(data.logn.shape[0])
    return np.abs(data.x(p[1], _curve_fc(data, p, omega, shift), ones)) <= x_max


def _polish(objective, window, x0, steps, starts):
    """Nelder-Mead on a frozen window, recomputed from the result until it stops changing.

    A recomputed window with fewer than 80 % of the first window's points is refused: a window
    that follows (nu, f_c) can otherwise run away to ever narrower windows (nu -> 0) where a
    few flat points collapse trivially, as seen on percolation tables (docs/collapse.md).
    Returns (params, S, mask) of the last accepted window, or (x0, inf, mask) if there is none.
    """
    p = np.asarray(x0, dtype=np.float64)
    mask = window(p)
    first = mask.sum()
    seen = []
    best = (p, np.inf, mask)
    for _ in range(_MAX_WINDOW_ITERATIONS):
        if (mask.sum() < max(_MIN_POINTS, _MIN_WINDOW_KEPT * first)
                or np.min(np.add.reduceat(mask, starts[:-1])) < _MIN_PER_SIZE):
            break
        fn = objective(mask, int(np.ceil(_MIN_BRACKETED * mask.sum())))
        if not np.isfinite(fn(p)):
            break
        p, s = fn.minimise(p, steps)
        best = (p, s, mask)
        new = window(p)
        if np.array_equal(new, mask) or any(np.array_equal(new, m) for m in seen):
            break
        seen.append(mask)
        mask = new
    return best


def _fc_range(table, drop_smallest):
    """Search interval of f_c from the peaks of m2 at each size and the spanning thresholds."""
    f = table.f
    peaks = f[np.argmax(table.m2[drop_smallest:], axis=1)]
    centre = peaks[-1]
    spread = np.max(np.abs(peaks - centre))
    if table.f_span is not None:
        # A sample that never spans has f_span NaN: only finite thresholds locate f_c.
        finite = [s[np.isfinite(s)] for s in table.f_span[drop_smallest:]]
        span = np.concatenate(finite)
        if span.size:
            med = np.median(finite[-1]) if finite[-1].size else np.median(span)
            spread = max(spread, abs(med - centre))
            centre = 0.5 * (centre + med)
    step = np.median(np.diff(f))
    half = _FC_SPREADS * spread + _FC_STEPS * step
    return max(f[0], centre - half), min(f[-1], centre + half), step


def _grid_start(data, m2, table, drop_smallest, x_max, around=None):
    """Best distinct points of a grid search, and the polish step sizes.

    The global box (around=None) or, for warm starts (bootstrap, systematics), a 7^3 grid of
    +-3 global grid steps around `around`: a warm start polished directly stays too close to
    its start on the rough S surface and makes the bootstrap spread too small.
    """
    lo, hi, step = _fc_range(table, drop_smallest)
    fc_step = max((hi - lo) / (_GRID_FC - 1), step)
    steps = np.array([(PHI_BOX[1] - PHI_BOX[0]) / (_GRID_PHI - 1), (0.5 / NU_BOX[0] - 0.5 / NU_BOX[1]) / (_GRID_A - 1),
                      fc_step])
    if around is None:
        fcs = np.linspace(lo, hi, _GRID_FC)
        avals = np.linspace(0.5 / NU_BOX[1], 0.5 / NU_BOX[0], _GRID_A)
        phis = np.linspace(PHI_BOX[0], PHI_BOX[1], _GRID_PHI)
        keep = _GRID_STARTS
    else:
        offsets = _WARM_OFFSETS
        around = np.asarray(around[:3], dtype=np.float64)
        phis = around[0] + offsets * steps[0]
        avals = np.maximum(around[1] + offsets * steps[1], 0.5 / NU_BOX[1])
        avals = np.unique(avals)
        fcs = around[2] + offsets * steps[2]
        keep = 1
    start_mask = data.height_mask(START_HEIGHT, m2)
    # As in _polish: at least 80 % of the window must keep neighbours, or pulling the curves
    # apart (nu -> 0) leaves a few overlapping points that collapse trivially.
    min_points = max(_MIN_POINTS, int(np.ceil(_MIN_BRACKETED * start_mask.sum())))
    grid = _grid_kernel(data.f, m2, data.err, data.starts, data.logn, fcs, avals, phis, x_max,
                        start_mask, True, min_points, _MIN_PER_SIZE)
    order = np.argsort(grid, axis=None)
    chosen = []
    for flat in order:
        if not np.isfinite(grid.flat[flat]) or len(chosen) == keep:
            break
        idx = np.array(np.unravel_index(flat, grid.shape))
        if all(np.max(np.abs(idx - c)) > _GRID_SEPARATION for c in chosen):
            chosen.append(idx)
    starts = [np.array([phis[k], avals[j], fcs[i]]) for i, j, k in chosen]
    if around is not None:
        starts.append(np.asarray(around, dtype=np.float64))
    elif not starts:
        raise InvalidInputError(
            f"m2: expected every size to have at least {_MIN_PER_SIZE} points at m2 >= {START_HEIGHT} * its peak, "
            f"got fewer (a threshold grid too coarse around the peak?)")
    return starts, steps


def _fit_single(data, table, drop_smallest, x_max, start, m2=None, height=None, omega=None, shift=False):
    """Fit from the global grid (start None) or a local grid around start.

    Returns (params (phi, a, f_c[, c[, d]]), S, mask); c is the amplitude of the correction
    1 + c N^{-omega/2} when omega is given, d the shift of the pseudo-critical point with shift.
    """
    m2 = data.m2 if m2 is None else m2
    fixed = None if height is None else data.height_mask(height, m2)

    def objective(mask, min_count):
        return _Objective(data, m2, x_max, mask, min_count, omega, fc_box, shift)

    def window(p):
        return _window_single(data, p, x_max, omega, shift) if fixed is None else fixed

    starts, steps = _grid_start(data, m2, table, drop_smallest, x_max, start)
    lo, hi, _ = _fc_range(table, drop_smallest)
    fc_box = (lo, hi) if start is None else (lo - (hi - lo), hi + (hi - lo))  # replicas may move further
    if omega is not None:
        n_extra = 2 if shift else 1
        extra = np.zeros(n_extra)
        if start is not None and len(start) > 3:
            extra[:len(start) - 3] = np.asarray(start[3:3 + n_extra])
        starts = [np.concatenate([q[:3], extra]) for q in starts]
        steps = np.concatenate([steps, np.full(n_extra, _CORRECTION_STEP)])
    if fixed is None:
        # The |x| window starts from the collapse of the fixed height window, so that the
        # first window it sees is already centred on the right (nu, f_c).
        start_mask = data.height_mask(START_HEIGHT, m2)
        pre = [_polish(objective, lambda p: start_mask, s, steps, data.starts) for s in starts]
        starts = [r[0] for r in sorted(pre, key=lambda r: r[1]) if np.isfinite(r[1])]
    if fixed is None:
        # S of different windows is not comparable (smaller windows win): take the first
        # start, in order of its height-window S, whose |x| window works.
        best = (None, np.inf, None)
        for s in starts:
            best = _polish(objective, window, s, steps, data.starts)
            if np.isfinite(best[1]):
                break
    else:
        best = min((_polish(objective, window, s, steps, data.starts) for s in starts), key=lambda r: r[1])
    if not np.isfinite(best[1]):
        what = f"x_max={x_max:g}" if height is None else f"height={height:g}"
        raise InvalidInputError(
            f"window: expected at least {_MIN_POINTS} collapsible points and {_MIN_PER_SIZE} per size, got too few "
            f"for {what}")
    return best


def unit_weights(table, count, rng, drop_smallest=0):
    """Yield `count` bootstrap replicas as per-size sample weights (sizes drop_smallest..).

    The independent units (`groups`: a packing and all its pieces, a Monte Carlo block) are
    resampled with replacement, jointly over the sizes when the sizes share one set of units
    (subsystem pieces of the same packings), independently otherwise.
    """
    used = range(drop_smallest, table.sizes.shape[0])
    groups = [table.groups[q] if table.groups is not None else np.arange(table.samples[q].shape[0]) for q in used]
    uniq = [np.unique(g) for g in groups]
    joint = all(u.shape == uniq[0].shape and np.array_equal(u, uniq[0]) for u in uniq)
    inverse = [np.searchsorted(u, g) for u, g in zip(uniq, groups)]
    for _ in range(count):
        if joint:
            counts = np.bincount(rng.integers(0, uniq[0].size, uniq[0].size), minlength=uniq[0].size)
        out = []
        for u, inv in zip(uniq, inverse):
            if not joint:
                counts = np.bincount(rng.integers(0, u.size, u.size), minlength=u.size)
            out.append(counts[inv].astype(np.float64))
        yield out


def _replicas(table, drop_smallest, count, rng):
    """Yield `count` bootstrap replicas of m2 (flat, sizes drop_smallest..), and the error kind."""
    used = range(drop_smallest, table.sizes.shape[0])
    if table.samples is None:
        def parametric():
            for _ in range(count):
                yield np.concatenate([table.m2[q] + table.m2_err[q] * rng.standard_normal(table.f.shape[0]) for q in used])
        return parametric(), "parametric"
    samples = [table.samples[q] for q in used]

    def resample():
        for weights in unit_weights(table, count, rng, drop_smallest):
            yield np.concatenate([w @ smp / w.sum() for w, smp in zip(weights, samples)])

    return resample(), ("groups" if table.groups is not None else "samples")


def _as_phys(p):
    """(phi, a, f_c[, c]) -> (phi, nu, f_c)."""
    return np.array([p[0], 0.5 / p[1], p[2]])


def _half_width(values):
    lo, hi = np.percentile(values, list(_ONE_SIGMA_PERCENTILES), axis=0)
    return 0.5 * (hi - lo)


def fit_collapse(table: M2Table, *, x_max: float = DEFAULT_X_MAX, height: float | None = None, drop_smallest: int = 0,
                 start=None, bootstrap: int = 0, rng=None, systematics: bool = True,
                 err_floor: float = ERR_FLOOR, omega: float | None = None, shift: bool = False) -> CollapseFit:
    """Fit phi, nu, f_c of m2 = N^phi M((f - f_c) N^{1/(2 nu)}) by minimising the quality S.

    Parameters
    ----------
    table : M2Table with at least 2 + drop_smallest sizes
    x_max : window |x| <= x_max in the scaling variable (iterated with the fit)
    height : if given, the window is instead m2 >= height * (peak of m2 of each size), in (0, 1):
        a set of points that does not depend on the parameters
    drop_smallest : number of smallest sizes left out
    start : (phi, nu, f_c[, c[, d]]) to polish from instead of the global grid search, or None
    bootstrap : number K of bootstrap refits for the statistical errors (0: errors are NaN).
        Over the table's independent units (`groups`), else its samples, else parametric
        (m2 ~ normal(m2, m2_err)); each refit is warm-started from the central fit.
    rng : np.random.Generator or int seed for the bootstrap (default seed 0: deterministic)
    systematics : also refit over windows (x_max * WINDOW_FACTORS or HEIGHT_SCAN) and with one
        more size dropped
    err_floor : relative floor of m2_err
    omega : if given (> 0), fit m2 = N^phi M(x) (1 + c N^{-omega/2}) with a free amplitude c, a
        leading correction to scaling of known exponent omega (L^{-omega} in lattice terms)
    shift : with omega, also shift the scaling variable, x = (f - f_c) N^{1/(2 nu)} + d N^{-omega/2}:
        the pseudo-critical point f_c(N) = f_c - d N^{-1/(2 nu) - omega/2} approaches f_c with the
        same correction exponent (free d)

    Returns
    -------
    CollapseFit
    """
    table = _check_table(table)
    drop_smallest = _check_sizes(table, drop_smallest)
    if omega is not None:
        omega = _check.real("omega", omega, low=0.0, low_open=True)
    x_max = _check.real("x_max", x_max, low=0.0, low_open=True)
    if height is not None:
        height = _check.real("height", height, low=0.0, high=1.0, low_open=True, high_open=True)
    bootstrap = _check.integer("bootstrap", bootstrap, minimum=0)
    err_floor = _check.real("err_floor", err_floor, low=0.0)
    if shift and omega is None:
        raise InvalidInputError("shift: expected a correction exponent omega with the shift of the scaling variable, got none")
    if start is not None:
        start = _check.array("start", start, np.float64, (None,))
        if not 3 <= start.shape[0] <= 5:
            raise InvalidInputError(f"start: expected (phi, nu, f_c[, c[, d]]), got {start.shape[0]} values")
        _check.real("start[1] (nu)", float(start[1]), low=0.0, low_open=True)
        start = np.concatenate([[start[0], 0.5 / start[1]], start[2:]])
    if not isinstance(rng, np.random.Generator):
        rng = np.random.default_rng(0 if rng is None else _check.integer("rng", rng, minimum=0))
    data = _Curves([table], drop_smallest, err_floor)
    window = x_max if height is None else height

    def fit_at(value, curves=data, drop=drop_smallest, x0=None, m2=None):
        if height is None:
            return _fit_single(curves, table, drop, value, x0, m2=m2, omega=omega, shift=shift)
        return _fit_single(curves, table, drop, x_max, x0, m2=m2, height=value, omega=omega, shift=shift)

    p, s, mask = fit_at(window, x0=start)
    central = _as_phys(p)
    scan = [(window, drop_smallest, *central, s, int(mask.sum()))]

    sys_w = np.full(3, np.nan)
    sys_s = np.full(3, np.nan)
    if systematics:
        dev = []
        others = [window * f for f in WINDOW_FACTORS] if height is None else [h for h in HEIGHT_SCAN if h != height]
        for value in others:
            try:
                q, sq, mq = fit_at(value, x0=p)
            except InvalidInputError:
                continue
            if sq <= SYS_MAX_QUALITY * max(s, 1.0):
                dev.append(_as_phys(q) - central)
            scan.append((value, drop_smallest, *_as_phys(q), sq, int(mq.sum())))
        if dev:
            sys_w = np.max(np.abs(dev), axis=0)
        if table.sizes.shape[0] - drop_smallest >= 3:
            try:
                q, sq, mq = fit_at(window, _Curves([table], drop_smallest + 1, err_floor), drop_smallest + 1, x0=p)
                sys_s = np.abs(_as_phys(q) - central)
                scan.append((window, drop_smallest + 1, *_as_phys(q), sq, int(mq.sum())))
            except InvalidInputError:
                pass

    boot = np.empty((0, 3))
    err = np.full(3, np.nan)
    amp_err = np.full(2, np.nan)
    kind = "none"
    if bootstrap:
        replicas, kind = _replicas(table, drop_smallest, bootstrap, rng)
        out, amps = [], []
        for m2 in replicas:
            try:
                q, _, _ = fit_at(window, x0=p, m2=m2)
            except InvalidInputError:
                continue
            out.append(_as_phys(q))
            amps.append(q[3:5] if omega is not None else np.nan)
        boot = np.array(out).reshape(-1, 3)
        if boot.shape[0] >= 2:
            err = _half_width(boot)
            if omega is not None:
                amp_err = _half_width(np.array(amps))
    return CollapseFit(
        phi=float(central[0]), nu=float(central[1]), f_c=float(central[2]),
        phi_err=float(err[0]), nu_err=float(err[1]), f_c_err=float(err[2]),
        quality=float(s), n_points=int(mask.sum()), window=float(window),
        window_kind="x" if height is None else "height",
        sizes=_check.array("sizes", data.sizes, np.float64), drop_smallest=drop_smallest,
        phi_sys_window=float(sys_w[0]), nu_sys_window=float(sys_w[1]), f_c_sys_window=float(sys_w[2]),
        phi_sys_sizes=float(sys_s[0]), nu_sys_sizes=float(sys_s[1]), f_c_sys_sizes=float(sys_s[2]),
        scan=_check.array("scan", np.array(scan, dtype=np.float64), np.float64, (None, 7)),
        bootstrap=_check.array("bootstrap", boot, np.float64, (None, 3)),
        error_kind=kind, bootstrap_failed=bootstrap - boot.shape[0] if bootstrap else 0,
        omega=float("nan") if omega is None else omega,
        correction=float(p[3]) if omega is not None else float("nan"), correction_err=float(amp_err[0]),
        shift=float(p[4]) if shift else float("nan"), shift_err=float(amp_err[1]) if shift else float("nan"),
        set_name=table.set_name,
    )


# ---------------------------------------------------------------- universal function


@dataclass(frozen=True, slots=True)
class UniversalFit:
    """Common phi, nu and per-set f_c, A, B such that B N^{-phi} m2 against A (f - f_c) N^{1/(2 nu)}
    falls on one curve for every parameter set (paper Fig. 3); A = B = 1 for the reference set.

    phi, nu, phi_err, nu_err : common exponents and their bootstrap errors (NaN without bootstrap)
    set_names : (n,) names of the sets, in the order of the input tables
    f_c, f_c_err, amp_x, amp_x_err, amp_y, amp_y_err : (n,) float64 per-set f_c, A, B and errors
    reference : index of the set with A = B = 1
    quality, n_points, window, window_kind : as in CollapseFit, over all curves of all sets
    individual : per-set CollapseFit (no systematics) used as the start
    bootstrap : (K, 2 + 3 n) refits (phi, nu, f_c..., A..., B...); error_kind as in CollapseFit
    """

    phi: float
    nu: float
    phi_err: float
    nu_err: float
    set_names: tuple
    f_c: np.ndarray
    f_c_err: np.ndarray
    amp_x: np.ndarray
    amp_x_err: np.ndarray
    amp_y: np.ndarray
    amp_y_err: np.ndarray
    reference: int
    quality: float
    n_points: int
    window: float
    window_kind: str
    individual: tuple
    bootstrap: np.ndarray
    error_kind: str

    def to_dict(self) -> dict:
        """Plain JSON-ready dict: phi, phi_err, nu, nu_err, quality, window, sets: [...]."""
        def clean(v):
            return None if isinstance(v, float) and not np.isfinite(v) else v

        sets = []
        for i, name in enumerate(self.set_names):
            sets.append({k: clean(float(v)) if not isinstance(v, str) else v for k, v in dict(
                set=name, fc=self.f_c[i], fc_err=self.f_c_err[i], A=self.amp_x[i], A_err=self.amp_x_err[i],
                B=self.amp_y[i], B_err=self.amp_y_err[i], phi_alone=self.individual[i].phi,
                nu_alone=self.individual[i].nu, fc_alone=self.individual[i].f_c).items()})
        out = dict(phi=self.phi, phi_err=self.phi_err, nu=self.nu, nu_err=self.nu_err, quality=self.quality,
                   n_points=self.n_points, window=self.window, window_kind=self.window_kind,
                   reference=self.set_names[self.reference], error_kind=self.error_kind,
                   n_bootstrap=int(self.bootstrap.shape[0]), sets=sets)
        return {k: clean(v) for k, v in out.items()}


def _unpack(p, n, ref):
    phi, a = p[0], p[1]
    fc = p[2:2 + n]
    la = np.insert(p[2 + n:2 + n + (n - 1)], ref, 0.0)
    lb = np.insert(p[2 + n + (n - 1):], ref, 0.0)
    return phi, a, fc, np.exp(la), np.exp(lb)


def _fit_joint(data, m2, n, ref, x_max, height, p0, steps):
    owner = data.owner
    fixed = None if height is None else data.height_mask(height, m2)

    def window(p):
        if fixed is not None:
            return fixed
        _, a, fc, ax, _ = _unpack(p, n, ref)
        return np.abs(data.x(a, fc[owner], ax[owner])) <= x_max

    def objective(mask, min_count):
        return _Objective(data, m2, x_max, mask, min_count, ref=ref)

    p, s, mask = _polish(objective, window, p0, steps, data.starts)
    # Nelder-Mead in 3n - 2 dimensions stalls easily: restart it once from its own result.
    q, s2, mask2 = _polish(objective, window, p, steps * _JOINT_RESTART_STEPS, data.starts)
    return (q, s2, mask2) if s2 <= s else (p, s, mask)


def _joint_local_start(data, m2, n, ref, x_max, height, p, steps):
    """Best point of a 5 x 5 grid of (phi, a) at +-2 polish steps around p, the rest kept.

    A bootstrap replica polished straight from the central fit stays too close to it on the
    rough S surface (see _grid_start): this restart lets each replica find its own minimum.
    The window is p's, fixed over the grid (as the global grid fixes its start window).
    """
    _, a0, fc, ax, by = _unpack(p, n, ref)
    owner = data.owner
    mask = data.height_mask(height, m2) if height is not None else np.abs(data.x(a0, fc[owner], ax[owner])) <= x_max
    min_count = max(_MIN_POINTS, int(np.ceil(_MIN_BRACKETED * mask.sum())))
    best, best_s = p, np.inf
    offsets = _JOINT_OFFSETS
    for dphi in offsets:
        for da in offsets:
            q = p.copy()
            q[0] += dphi * steps[0]
            q[1] += da * steps[1]
            if not (_JOINT_A_RANGE[0] < q[1] < _JOINT_A_RANGE[1]):
                continue
            total, count = data.sum_quality(m2, q[0], q[1], fc[owner], ax[owner], by[owner], x_max, mask)
            if count >= min_count and total / count < best_s:
                best, best_s = q, total / count
    return best


def _peak_scales(table, phi, a, f_c):
    """Height and half-width (in x) of the rescaled largest-size curve: amplitude starts."""
    x, y, _, idx = collapsed(table, phi, 0.5 / a, f_c)
    keep = idx == table.sizes.shape[0] - 1
    x, y = x[keep], y[keep]
    top = np.argmax(y)
    above = x[y >= 0.5 * y[top]]
    return y[top], max(above.max() - above.min(), 1e-12)


def fit_universal(tables, *, x_max: float = DEFAULT_X_MAX, height: float | None = None, drop_smallest: int = 0,
                  reference: int = 0, bootstrap: int = 0, rng=None, err_floor: float = ERR_FLOOR) -> UniversalFit:
    """Fit one scaling function to several parameter sets: common phi, nu; per set f_c, A, B.

    B N^{-phi} m2 = M(A (f - f_c) N^{1/(2 nu)}) for every set (paper Fig. 3), A = B = 1 for
    tables[reference]. Starts from each set's own collapse; the window (|x| <= x_max in the
    common variable, or the height window) and the bootstrap resampling are as in fit_collapse.
    Each replica restarts from the best of a small (phi, nu) grid around the central fit (the
    per-set f_c, A, B start at their central values) before its polish; on synthetic pairs of
    known scatter this brings the bootstrap errors close to, but still somewhat below, the true
    spread (nu: 0.12 against 0.15 over 8 independent realisations; 0.09 without the restart),
    so read them as slightly optimistic.

    Parameters
    ----------
    tables : list of M2Table, at least 2, each with at least 2 + drop_smallest sizes
    x_max, height, drop_smallest, bootstrap, rng, err_floor : as in fit_collapse
    reference : index of the set whose A = B = 1

    Returns
    -------
    UniversalFit
    """
    if not isinstance(tables, (list, tuple)) or len(tables) < 2:
        raise InvalidInputError(f"tables: expected a list of at least 2 M2Table, got {type(tables).__name__} of length "
                                f"{len(tables) if hasattr(tables, '__len__') else 'n/a'}")
    tables = [_check_table(t, f"tables[{i}]") for i, t in enumerate(tables)]
    for i, t in enumerate(tables):
        _check_sizes(t, drop_smallest, f"tables[{i}]")
    variants = sorted({t.variant for t in tables})
    if len(variants) > 1:
        raise InvalidInputError(f"tables: expected one m2 definition in a universal fit, got {variants}")
    n = len(tables)
    reference = _check.integer("reference", reference, minimum=0, maximum=n - 1)
    x_max = _check.real("x_max", x_max, low=0.0, low_open=True)
    if height is not None:
        height = _check.real("height", height, low=0.0, high=1.0, low_open=True, high_open=True)
    bootstrap = _check.integer("bootstrap", bootstrap, minimum=0)
    if not isinstance(rng, np.random.Generator):
        rng = np.random.default_rng(0 if rng is None else _check.integer("rng", rng, minimum=0))
    alone = tuple(fit_collapse(t, x_max=x_max, height=height, drop_smallest=drop_smallest, systematics=False,
                               err_floor=err_floor) for t in tables)
    phi0 = float(np.mean([c.phi for c in alone]))
    a0 = float(np.mean([0.5 / c.nu for c in alone]))
    fc0 = np.array([c.f_c for c in alone])
    scales = [_peak_scales(t, phi0, a0, c.f_c) for t, c in zip(tables, alone)]
    h_ref, w_ref = scales[reference]
    others = [i for i in range(n) if i != reference]
    la0 = [np.log(scales[i][1] / w_ref) for i in others]
    lb0 = [np.log(h_ref / scales[i][0]) for i in others]
    p0 = np.concatenate([[phi0, a0], fc0, la0, lb0])
    fc_steps = [max(float(np.median(np.diff(t.f))) * _JOINT_FC_SPACINGS, _JOINT_FC_MIN_STEP) for t in tables]
    steps = np.concatenate([_JOINT_STEPS, fc_steps, np.full(2 * (n - 1), _JOINT_LOG_AMP_STEP)])
    data = _Curves(tables, drop_smallest, err_floor)
    p, s, mask = _fit_joint(data, data.m2, n, reference, x_max, height, p0, steps)
    if not np.isfinite(s):
        raise InvalidInputError("window: expected enough collapsible points for the universal fit, got too few "
                                f"for {'x_max' if height is None else 'height'}={x_max if height is None else height:g}")

    def phys(q):
        phi, a, fc, ax, by = _unpack(q, n, reference)
        return np.concatenate([[phi, 0.5 / a], fc, ax, by])

    central = phys(p)
    boot = np.empty((0, central.size))
    err = np.full(central.size, np.nan)
    kinds = set()
    if bootstrap:
        gens = []
        for t in tables:
            g, kind = _replicas(t, drop_smallest, bootstrap, rng)
            gens.append(g)
            kinds.add(kind)
        out = []
        for parts in zip(*gens):
            m2 = np.concatenate(parts)
            start = _joint_local_start(data, m2, n, reference, x_max, height, p, steps)
            q, sq, _ = _fit_joint(data, m2, n, reference, x_max, height, start, steps)
            if np.isfinite(sq):
                out.append(phys(q))
        boot = np.array(out).reshape(-1, central.size)
        if boot.shape[0] >= 2:
            err = _half_width(boot)
    ro = lambda v: _check.array("fit", v, np.float64, finite=False)  # noqa: E731
    return UniversalFit(
        phi=float(central[0]), nu=float(central[1]), phi_err=float(err[0]), nu_err=float(err[1]),
        set_names=tuple(t.set_name for t in tables),
        f_c=ro(central[2:2 + n]), f_c_err=ro(err[2:2 + n]),
        amp_x=ro(central[2 + n:2 + 2 * n]), amp_x_err=ro(err[2 + n:2 + 2 * n]),
        amp_y=ro(central[2 + 2 * n:]), amp_y_err=ro(err[2 + 2 * n:]),
        reference=reference, quality=float(s), n_points=int(mask.sum()),
        window=float(x_max if height is None else height), window_kind="x" if height is None else "height",
        individual=alone, bootstrap=ro(boot), error_kind="+".join(sorted(kinds)) if kinds else "none",
    )
