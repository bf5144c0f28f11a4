"""The finite-size-scaling analysis of an m2 table: independent estimators of phi, nu and f_c,
their drift with the sizes kept, and one combined estimate with an honest total error.

A three-parameter collapse (forcechains.scaling) converges slowly at the sizes of the paper: on
exact percolation with L = 16 ... 128 it returns nu ~ 1.5 for the exact 4/3. The estimators of
this module read the same samples differently (docs/fss.md):

- ``span_width``: the spread of the per-sample spanning threshold, ~ N^{-1/(2 nu)};
- ``span_slope``: the slope of the spanning probability at f_c, ~ N^{1/(2 nu)};
- ``span_shift``: the mean spanning threshold, f_c + b N^{-1/(2 nu)};
- ``span_crossing``: where the spanning probabilities of two sizes cross, -> f_c;
- ``span_mass``: the mean mass of the largest cluster at the spanning threshold, ~ N^{(1 + phi)/2}
  (hyperscaling, D_f = (d + gamma/nu) / 2);
- ``peak_height``: the height of the m2 peak, ~ N^phi;
- ``peak_position``: its position, f_c + b N^{-1/(2 nu)};
- ``collapse``: the collapse of m2(f, N) itself (scaling.fit_collapse).

Every estimator is fitted again with the smallest sizes dropped one by one (the drift). Its value
is the Akaike-weighted average of these fits (a law that describes all sizes uses all of them);
its systematic error adds to their spread the change when one more small size is dropped (at
least that change's own uncertainty) and the largest move among the accepted fits with a
correction to scaling (exponent omega profiled over OMEGAS, in the amplitude and, for the
collapse, in the scaling variable): the data accept those laws too. (The collapse: the fit on
the largest sizes that keep three, with its window, drift and correction systematics.) The drift
extrapolated linearly in 1 / L_min -> 0 (L = sqrt(N)) is reported beside it as a cross-check. Statistical errors come
from one bootstrap over the table's independent units, shared by all estimators. The estimators
are not independent (same samples), so the combination is an inverse-variance mean whose error is
never below the best single total error, and is widened by the Birge ratio when they disagree.

Units: f in units of each sample's own mean force, N in bonds, L = sqrt(N) in the drift.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from fractions import Fraction

import numpy as np
from scipy.stats import chi2 as chi2_dist

from . import _check, scaling
from .errors import InvalidInputError
from .records import M2Table, family_label

#: correction-to-scaling exponents profiled in the cross-check fits (N^{-omega/2} = L^{-omega}).
OMEGAS = (0.5, 1.0, 1.5, 2.0, 3.0)
#: a correction fit counts as a cross-check only if its correction is at most this large at the
#: smallest size (a larger one is not a correction but a different curve).
MAX_CORRECTION = 0.5
#: estimators (or drift rows) disagreeing at a chi^2 p-value below this flag the result.
P_DISAGREE = 0.01
#: an estimator whose drift extrapolates this many sigma away from its estimate flags the result.
DRIFT_SIGMA = 3.0
#: the collapse counts as one only if its quality S is at most this at the central fit.
S_BAD = 3.0
#: a size whose samples never span in more than this fraction has no spanning estimators.
MAX_NEVER_SPAN = 0.05
#: below this many independent units (packings, chains) per size a bootstrap error means little.
MIN_UNITS = 20
#: kernel half-width of the spanning-probability slope, in units of that size's f_span spread.
SLOPE_BANDWIDTH = 0.5
#: |exponent| range of the profiled power-law fits.
_KAPPA_RANGE = (0.02, 2.0)

QUANTITIES = ("phi", "nu", "fc")


@dataclass(frozen=True, slots=True)
class Estimate:
    """One estimator's value of one quantity.

    name, quantity : e.g. 'span_width', 'nu'
    value, stat, sys, total : the model average over the drift rows (collapse: the fit on the
        largest sizes that keep three), its statistical and systematic errors (_run_spec) and
        their quadrature sum (NaN where unavailable)
    sizes : N of the best-supported row's sizes; drift : rows {n_min, n_max, value, stat[, chi2,
        dof, weight], form}, with the extrapolation to 1/L_min -> 0
    corrections : cross-check fits with a correction to scaling {omega, value, ..., accepted}
    reason : why the estimator is unavailable ('' when it ran)
    method : 'model average' (power laws and limits) or 'collapse'
    """

    name: str
    quantity: str
    value: float = float("nan")
    stat: float = float("nan")
    sys: float = float("nan")
    total: float = float("nan")
    sizes: tuple = ()
    drift: tuple = ()
    corrections: tuple = ()
    reason: str = ""
    method: str = ""

    @property
    def ok(self) -> bool:
        return bool(not self.reason and np.isfinite(self.value) and np.isfinite(self.total))

    def to_dict(self) -> dict:
        return _clean(dict(name=self.name, quantity=self.quantity, value=self.value, error=self.total, stat=self.stat,
                           sys=self.sys, sizes=list(self.sizes), drift=list(self.drift),
                           corrections=list(self.corrections), available=self.ok, reason=self.reason or None,
                           method=self.method or None))


@dataclass(frozen=True, slots=True)
class Analysis:
    """The combined estimate of phi, nu, f_c of one table, with every estimator behind it.

    phi, nu, fc and *_stat, *_sys, *_total_err : the combination (see the module docstring)
    converged : False when any diagnostic fired; diagnostics : the reasons, in words
    estimates : every Estimate (available or not); collapse : the central scaling.CollapseFit, or
        None where the collapse found no window (its Estimates say why)
    drift : the collapse refitted on every contiguous size range (rows of dicts)
    family : the shape families used; compare : rows {quantity, reference, sigma}; notes : what
        was used or left out, in words (no effect on converged)
    """

    phi: float
    nu: float
    fc: float
    phi_stat: float
    nu_stat: float
    fc_stat: float
    phi_sys: float
    nu_sys: float
    fc_sys: float
    converged: bool
    diagnostics: tuple
    estimates: tuple
    collapse: object
    drift: tuple
    family: str
    n_bootstrap: int
    compare: tuple = ()
    notes: tuple = ()

    def total(self, q) -> float:
        return float(np.hypot(getattr(self, f"{q}_stat"), np.nan_to_num(getattr(self, f"{q}_sys"))))

    def to_dict(self) -> dict:
        out = {"collapse": None if self.collapse is None else self.collapse.to_dict()}
        # The collapse's own keys stay available at the top level under their old names ...
        out.update({k: v for k, v in (out["collapse"] or {}).items() if k not in ("phi", "nu", "fc")})
        # ... but phi, nu, fc and their errors are now the combined estimate.
        for q in QUANTITIES:
            out[q] = getattr(self, q)
            out[f"{q}_err"] = getattr(self, f"{q}_stat")
            out[f"{q}_sys"] = getattr(self, f"{q}_sys")
            out[f"{q}_total_err"] = self.total(q)
        out.update(converged=self.converged, diagnostics=list(self.diagnostics), family=self.family,
                   estimators=[e.to_dict() for e in self.estimates], drift=list(self.drift),
                   n_bootstrap=self.n_bootstrap, compare=list(self.compare), notes=list(self.notes))
        return _clean(out)


def _clean(v):
    if isinstance(v, dict):
        return {k: _clean(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_clean(x) for x in v]
    if isinstance(v, (float, np.floating)):
        return float(v) if np.isfinite(v) else None
    if isinstance(v, np.integer):
        return int(v)
    if isinstance(v, np.bool_):
        return bool(v)
    return v


# ---------------------------------------------------------------- tables, families, replicas


_PER_SIZE = ("sizes", "m2", "m2_err", "samples", "groups", "f_span", "s_span", "aspect", "periodic")


def subset(table: M2Table, index) -> M2Table:
    """The table restricted to the sizes `index` (increasing), every per-size field with it."""
    index = np.asarray(index, dtype=np.int64)
    changes = {}
    for fld in dataclasses.fields(table):
        if fld.name not in _PER_SIZE:
            continue
        value = getattr(table, fld.name)
        if value is None:
            continue
        changes[fld.name] = value[index] if isinstance(value, np.ndarray) else tuple(value[i] for i in index)
    return dataclasses.replace(table, **changes)


def select_units(table: M2Table, keep) -> M2Table:
    """The table restricted to the samples `keep` (per size a boolean mask), means and errors
    recomputed over what is kept. Needs per-sample data."""
    from .network import table_from_grids

    if table.samples is None:
        raise InvalidInputError(f"table {table.set_name!r}: expected per-sample data, got a table of means")
    per = lambda name: None if getattr(table, name) is None else [  # noqa: E731
        getattr(table, name)[q][m] for q, m in enumerate(keep)]
    return table_from_grids(per("samples"), [np.full(int(m.sum()), table.sizes[q]) for q, m in enumerate(keep)],
                            table.f, groups=per("groups"), f_span=per("f_span"), s_span=per("s_span"),
                            set_name=table.set_name, variant=table.variant, aspect=table.aspect,
                            periodic=table.periodic)


def split_units(table: M2Table, parts: int) -> list:
    """The table cut into `parts` tables of disjoint independent units (round robin over each
    size's units in order): independent ensembles of one run, e.g. to measure the coverage of
    the errors. Needs per-sample data and at least `parts` units per size."""
    parts = _check.integer("parts", parts, minimum=2)
    if table.samples is None:
        raise InvalidInputError(f"table {table.set_name!r}: expected per-sample data to split, got a table of means")
    out = []
    for k in range(parts):
        keep = []
        for q in range(table.sizes.shape[0]):
            g = table.groups[q] if table.groups is not None else np.arange(table.samples[q].shape[0])
            units = np.unique(g)
            if units.size < parts:
                raise InvalidInputError(f"parts: expected at most {units.size} (the units at N={table.sizes[q]:g}), got {parts}")
            keep.append(np.isin(g, units[k::parts]))
        out.append(select_units(table, keep))
    return out


#: Sizes of one shape family whose mean N agree within this factor are pooled by `merge`.
POOL_RATIO = 1.1


def merge(tables, set_name: str) -> M2Table:
    """One size series from tables of one kind of system measured at different sizes.

    Sizes of equal shape (aspect, periodic) whose mean N agree within POOL_RATIO become one
    size (e.g. open 10,000-grain pieces cut from 40,000- and from 160,000-grain packings); the
    pooled N is the sample-weighted mean. Independent units stay apart: each table's groups get
    an offset, so no two tables share a bootstrap unit. Needs per-sample data and one grid.
    """
    from .network import table_from_grids

    tables = list(tables)
    if not tables:
        raise InvalidInputError("tables: expected at least one M2Table, got none")
    f = tables[0].f
    entries = []  # (family key, N, table index, size index)
    for t, table in enumerate(tables):
        if table.samples is None:
            raise InvalidInputError(f"tables[{t}]: expected per-sample data to merge, got a table of means ({table.set_name!r})")
        if table.f.shape != f.shape or not np.array_equal(table.f, f):
            raise InvalidInputError(f"tables[{t}]: expected the threshold grid of tables[0], got another ({table.set_name!r})")
        if table.variant != tables[0].variant:
            raise InvalidInputError(f"tables[{t}]: expected the m2 variant {tables[0].variant!r}, got {table.variant!r}")
        for key, idx in table.families():
            entries += [(key, float(table.sizes[q]), t, int(q)) for q in idx]
    # one past each table's largest unit id (a table without groups: one unit per sample)
    spans_ = [max(int(g.max()) for g in table.groups) + 1 if table.groups is not None
              else max(a.shape[0] for a in table.samples) for table in tables]
    offsets = np.cumsum([0] + spans_)
    pools = []
    for entry in sorted(entries, key=lambda e: (str(e[0]), e[1])):
        if pools and pools[-1][0][0] == entry[0] and entry[1] <= POOL_RATIO * pools[-1][0][1]:
            pools[-1].append(entry)
        else:
            pools.append([entry])
    m2, n_bonds, groups, spans, masses, aspect, periodic = [], [], [], [], [], [], []
    for pool in pools:
        parts = [(tables[t], q) for _, _, t, q in pool]
        m2.append(np.concatenate([table.samples[q] for table, q in parts]))
        n_bonds.append(np.concatenate([np.full(table.samples[q].shape[0], table.sizes[q]) for table, q in parts]))
        groups.append(np.concatenate([
            (table.groups[q] if table.groups is not None else np.arange(table.samples[q].shape[0])) + offsets[t]
            for (table, q), (_, _, t, _) in zip(parts, pool)]))
        spans.append(np.concatenate([
            table.f_span[q] if table.f_span is not None else np.full(table.samples[q].shape[0], np.nan) for table, q in parts]))
        masses.append(None if any(table.s_span is None for table, _ in parts) else
                      np.concatenate([table.s_span[q] for table, q in parts]))
        key = pool[0][0]
        aspect.append(key[0])
        periodic.append(key[1])
    shapes = {}
    if all(a is not None for a in aspect):
        shapes["aspect"] = np.asarray(aspect, np.float64)
    if all(p is not None for p in periodic):
        shapes["periodic"] = np.asarray(periodic, bool)
    return table_from_grids(m2, n_bonds, f, groups=groups, f_span=spans,
                            s_span=None if any(m is None for m in masses) else masses, set_name=set_name,
                            variant=tables[0].variant, **shapes)


def _families(table: M2Table):
    """[(label, size indices)] of the table's shape families (records.M2Table.families)."""
    return [(family_label(key), idx) for key, idx in table.families()]


def collapse_family(table: M2Table):
    """(label, size indices) of the family the collapse uses: the most sizes, then the largest N."""
    usable = [(lab, idx) for lab, idx in _families(table) if idx.size >= 2]
    if not usable:
        raise InvalidInputError(f"table {table.set_name!r}: expected at least 2 sizes of one shape family, got "
                                + ", ".join(f"{lab}: {idx.size} size(s)" for lab, idx in _families(table)))
    return max(usable, key=lambda li: (li[1].size, table.sizes[li[1]].max()))


# ---------------------------------------------------------------- per-size observables


def _spans(table):
    """Per size the finite f_span values' mask, or a reason why the spanning estimators cannot run."""
    if table.samples is None:
        return None, "the table has no per-sample data (e.g. a CSV of means)"
    if table.f_span is None:
        return None, "the table has no per-sample spanning thresholds"
    masks = []
    for q, s in enumerate(table.f_span):
        fin = np.isfinite(s)
        if 1.0 - fin.mean() > MAX_NEVER_SPAN:
            return None, (f"at N={table.sizes[q]:g}, {100 * (1 - fin.mean()):.0f} % of the samples never span "
                          f"(more than {100 * MAX_NEVER_SPAN:.0f} %)")
        masks.append(fin)
    return masks, ""


def _wmean_std(x, w):
    m = np.sum(w * x) / np.sum(w)
    v = np.sum(w * (x - m) ** 2) / np.sum(w)
    n_eff = np.sum(w) ** 2 / np.sum(w * w)
    return m, np.sqrt(v * n_eff / max(n_eff - 1.0, 1.0))


def _peak(f, m2):
    """Height and position of the maximum of a curve on a grid: the parabola through the top three points."""
    k = int(np.argmax(m2))
    if k == 0 or k == f.shape[0] - 1:
        return float(m2[k]), float(f[k])
    x, y = f[k - 1:k + 2], m2[k - 1:k + 2]
    c2, c1, c0 = np.polyfit(x - x[1], y, 2)
    if c2 >= 0:
        return float(m2[k]), float(f[k])
    u = np.clip(-c1 / (2 * c2), x[0] - x[1], x[2] - x[1])
    return float(c0 + c1 * u + c2 * u * u), float(x[1] + u)


class _Observables:
    """Per-size observables of one (re)weighting of the samples."""

    def __init__(self, table, spans, weights=None, bandwidth=None, curves=None):
        s = table.sizes.shape[0]
        w = weights if weights is not None else [np.ones(table.samples[q].shape[0]) if table.samples is not None
                                                 else None for q in range(s)]
        if curves is None:
            curves = [w[q] @ table.samples[q] / w[q].sum() for q in range(s)] if table.samples is not None \
                else list(table.m2)
        peaks = np.array([_peak(table.f, c) for c in curves])
        self.peak_height, self.peak_position = peaks[:, 0], peaks[:, 1]
        if spans is None:
            return
        ms = [_wmean_std(table.f_span[q][spans[q]], w[q][spans[q]]) for q in range(s)]
        self.span_mean = np.array([m for m, _ in ms])
        self.span_width = np.array([sd for _, sd in ms])
        s_span = table.s_span
        self.span_mass = None if s_span is None else np.array(
            [np.sum(w[q][spans[q]] * s_span[q][spans[q]]) / np.sum(w[q][spans[q]]) for q in range(s)])
        self._f = [table.f_span[q][spans[q]] for q in range(s)]
        self._w = [w[q][spans[q]] for q in range(s)]
        self._n = [w[q].sum() for q in range(s)]
        self.bandwidth = self.span_width * SLOPE_BANDWIDTH if bandwidth is None else bandwidth

    def probability(self, q, f):
        """Spanning probability of size q at thresholds f: the weighted fraction with f_span >= f,
        linear between the order statistics (so that two sizes' curves cross at one point)."""
        order = np.argsort(self._f[q])
        fs, ws = self._f[q][order], self._w[q][order]
        spanning = float(ws.sum() / self._n[q])  # samples that never span never count
        below = (np.cumsum(ws) - 0.5 * ws) / self._n[q]
        return spanning - np.interp(f, fs, below, left=0.0, right=spanning)

    def span_slope(self, f_star):
        """-dP/df at f_star of every size: the weighted fraction of f_span within f_star +- h over 2h."""
        out = np.empty(len(self._f))
        for q, (fs, ws) in enumerate(zip(self._f, self._w)):
            h = self.bandwidth[q]
            out[q] = ws[np.abs(fs - f_star) <= h].sum() / self._n[q] / (2 * h)
        return out

    def crossing(self, q, r, around, width):
        """The threshold where the spanning probabilities of sizes q and r cross, nearest `around`."""
        f = np.linspace(around - 4 * width, around + 4 * width, 1601)
        d = self.probability(q, f) - self.probability(r, f)
        idx = np.nonzero((d[:-1] > 0) != (d[1:] > 0))[0]
        if idx.size == 0:
            return np.nan
        k = idx[np.argmin(np.abs(f[idx] - around))]
        return float(f[k] - d[k] * (f[k + 1] - f[k]) / (d[k + 1] - d[k])) if d[k + 1] != d[k] else float(f[k])


# ---------------------------------------------------------------- power-law fits


def _design(logn, fam, kappa, form, omega):
    """Columns of the model at exponents kappa (K,): (K, s, p) per-family amplitudes (and
    corrections) and, for the 'offset' form, a common offset first."""
    kappa = np.atleast_1d(np.asarray(kappa, dtype=np.float64))
    n_fam = int(fam.max()) + 1
    member = (fam[None, :] == np.arange(n_fam)[:, None]).astype(np.float64)  # (F, s)
    if form == "offset":  # y = f_c + b_F N^{-kappa} (1 + c_F N^{-omega/2})
        base = np.exp(-kappa[:, None] * logn[None, :])
    else:  # y = A_F N^{kappa} (1 + c_F N^{-omega/2})
        base = np.exp(kappa[:, None] * logn[None, :])
    cols = [base[:, None, :] * member[None, :, :]]
    if omega is not None:
        cols.append((base * np.exp(-0.5 * omega * logn))[:, None, :] * member[None, :, :])
    if form == "offset":
        cols.insert(0, np.ones((kappa.shape[0], 1, logn.shape[0])))
    return np.concatenate(cols, axis=1).transpose(0, 2, 1)


_KAPPAS = np.linspace(*_KAPPA_RANGE, 1981)


def _power_fits(n, ys, e, fam, form="power", omega=None, sign=1.0):
    """Fit every row of ys (R, s) by the model of `form`, the exponent profiled on a fine grid.

    The model is linear in its amplitudes at fixed kappa, so chi^2(kappa) of all rows comes from
    one projection per grid point (one batched QR); the minimum is refined by a parabola through
    its neighbours. Returns (kappa (R,), coef (R, p), chi2 (R,), dof); sign = -1 fits y ~ N^{-kappa}.
    """
    logn = np.log(n)
    fam = np.unique(fam, return_inverse=True)[1]
    ys = np.atleast_2d(ys)
    b = ys / e
    good = np.all(np.isfinite(b), axis=1)
    b = np.where(good[:, None], b, 0.0)
    norm = np.sum(b * b, axis=1)
    signed = sign * _KAPPAS if form == "power" else _KAPPAS
    q, _ = np.linalg.qr(_design(logn, fam, signed, form, omega) / e[None, :, None])  # (K, s, p)
    proj = np.einsum("ksp,rs->krp", q, b)
    chi = norm[None, :] - np.sum(proj * proj, axis=2)  # (K, R)
    rows = np.arange(b.shape[0])
    i = np.argmin(chi, axis=0)
    j = np.clip(i, 1, _KAPPAS.size - 2)
    c0, c1, c2 = chi[j - 1, rows], chi[j, rows], chi[j + 1, rows]
    den = c0 - 2 * c1 + c2
    step = _KAPPAS[1] - _KAPPAS[0]
    shift = np.where(den > 0, 0.5 * (c0 - c2) / np.where(den > 0, den, 1.0), 0.0)
    kappa = np.where(i == j, _KAPPAS[j] + np.clip(shift, -1, 1) * step, _KAPPAS[i])
    A = _design(logn, fam, sign * kappa if form == "power" else kappa, form, omega) / e[None, :, None]  # (R, s, p)
    coef = np.stack([np.linalg.lstsq(A[r], b[r], rcond=None)[0] for r in rows]) if rows.size else np.empty((0, A.shape[2]))
    res = np.einsum("rsp,rp->rs", A, coef) - b
    chis = np.sum(res * res, axis=1)
    dof = n.shape[0] - A.shape[2] - 1
    # an exponent on the edge of its search range is no estimate
    edge = (kappa <= _KAPPAS[1]) | (kappa >= _KAPPAS[-2])
    kappa = np.where(good & ~edge, kappa, np.nan)
    return kappa, coef, np.where(good, chis, np.nan), dof


def _correction_size(n, fam, coef, form, omega, kappa):
    """Largest |correction / leading term| at the smallest size of each family."""
    fam = np.unique(fam, return_inverse=True)[1]
    n_fam = int(fam.max()) + 1
    off = 1 if form == "offset" else 0
    lead, corr = coef[off:off + n_fam], coef[off + n_fam:off + 2 * n_fam]
    out = 0.0
    for k in range(n_fam):
        nmin = n[fam == k].min()
        if lead[k] != 0:
            out = max(out, abs(corr[k] / lead[k]) * nmin ** (-0.5 * omega))
    return out


# ---------------------------------------------------------------- the estimators


@dataclass(frozen=True)
class _Spec:
    """One estimator: its observable per size, and the model fitted to it.

    form 'power': y = A N^{sign * kappa} (1 + c N^{-omega/2}), giving phi = kappa or nu = 1/(2 kappa);
    form 'offset': y = f_c + b N^{-kappa} (1 + c N^{-omega/2}), giving f_c and nu = 1/(2 kappa).
    phi_scale, phi_offset : phi = phi_scale * kappa + phi_offset (1, 0 for the m2 peak; 2, -1 for
    the spanning cluster's mass, N^{(1 + phi)/2} by hyperscaling).
    """

    name: str
    quantities: tuple
    form: str
    sign: float
    observable: object
    uses_spans: bool = True
    phi_scale: float = 1.0
    phi_offset: float = 0.0

    @property
    def min_sizes(self):
        return 2 if self.form == "power" else 3


def _specs(f_star):
    return [
        _Spec("span_width", ("nu",), "power", -1.0, lambda o: o.span_width),
        _Spec("span_slope", ("nu",), "power", 1.0, lambda o: o.span_slope(f_star)),
        _Spec("span_shift", ("nu", "fc"), "offset", 1.0, lambda o: o.span_mean),
        _Spec("span_mass", ("phi",), "power", 1.0, lambda o: o.span_mass, phi_scale=2.0, phi_offset=-1.0),
        _Spec("peak_height", ("phi",), "power", 1.0, lambda o: o.peak_height, uses_spans=False),
        _Spec("peak_position", ("nu", "fc"), "offset", 1.0, lambda o: o.peak_position, uses_spans=False),
    ]


def _fit_values(spec, n, ys, e, fam, omega=None):
    """Fits of spec's model to every row of ys: ({quantity: (R,) values}, chi2 (R,), dof, correction sizes (R,))."""
    k, coef, c2, dof = _power_fits(n, ys, e, fam, spec.form, omega, spec.sign)
    values = {"nu": 0.5 / k, "phi": spec.phi_scale * k + spec.phi_offset, "fc": np.where(np.isfinite(k), coef[:, 0], np.nan)}
    size = np.array([_correction_size(n, fam, c, spec.form, omega, kk) for c, kk in zip(coef, k)]) \
        if omega is not None else np.zeros(k.shape[0])
    return {q: values[q] for q in spec.quantities}, c2, dof, size


def _extrapolate(nmins, values):
    """Linear extrapolation in 1 / L_min (L = sqrt N) through the last two rows."""
    if len(values) < 2:
        return np.nan
    x = 1.0 / np.sqrt(np.asarray(nmins[-2:], dtype=np.float64))
    y = np.asarray(values[-2:], dtype=np.float64)
    return float(y[1] - (y[0] - y[1]) * x[1] / (x[0] - x[1]))


def _half_width(values):
    v = np.asarray(values, dtype=np.float64)
    v = v[np.isfinite(v)]
    if v.size < 2:
        return np.nan
    lo, hi = np.percentile(v, [15.865, 84.135])
    return 0.5 * (hi - lo)


def _model_average(models):
    """Akaike-weighted average of fits to different size ranges (Jay & Neil, PRD 103,
    114502 (2021)): weight ~ exp(-(chi2 + 2 k + 2 n_cut) / 2), k fitted parameters, n_cut
    sizes left out. Returns (value, stat, sys, weights): stat^2 = sum w stat_i^2 (the models' own
    errors), sys^2 = sum w (value_i - value)^2 (their spread)."""
    ok = [m for m in models if np.isfinite(m["value"]) and np.isfinite(m["stat"]) and np.isfinite(m["aic"])]
    if not ok:
        return np.nan, np.nan, np.nan, [0.0] * len(models)
    a = np.array([m["aic"] for m in ok])
    w = np.exp(-0.5 * (a - a.min()))
    w /= w.sum()
    v = np.array([m["value"] for m in ok])
    mean = float(np.sum(w * v))
    stat = float(np.sqrt(np.sum(w * np.square([m["stat"] for m in ok]))))
    sys = float(np.sqrt(np.sum(w * (v - mean) ** 2)))
    weights = iter(w.tolist())
    return mean, stat, sys, [next(weights) if m in ok else 0.0 for m in models]


def _correction_move(value, corrections):
    """The largest move of the value among the accepted correction-to-scaling fits (NaN if none):
    the data accept both laws, so they cannot decide between them; a systematic error."""
    moves = [abs(c["value"] - value) for c in corrections if c["accepted"] and np.isfinite(c["value"])]
    return float(max(moves)) if moves else np.nan


def _run_spec(spec, table, fam, central, replicas):
    """The Estimates of one estimator (one per quantity): drift, corrections, value; replicas: _Observables.

    The value is the model average (_model_average) of the law fitted to every range of sizes
    N >= N_min with a degree of freedom; the systematic error adds to the models' spread the
    drift when one more small size is dropped from the best-supported range (at least that
    drift's own bootstrap uncertainty) and the largest move among the accepted fits with a
    correction to scaling (every omega of OMEGAS), which are reported beside it."""
    n = table.sizes
    s = n.shape[0]
    if s < spec.min_sizes:
        return [Estimate(spec.name, q, reason=f"needs at least {spec.min_sizes} sizes, got {s}") for q in spec.quantities]
    y = spec.observable(central)
    ys = np.array([spec.observable(o) for o in replicas])
    e = np.array([_half_width(ys[:, q]) for q in range(s)])
    if not np.all(np.isfinite(e) & (e > 0)):
        return [Estimate(spec.name, q, reason="its per-size errors could not be estimated (bootstrap)")
                for q in spec.quantities]

    def fit_all(idx, omega=None):
        v, c2, dof, size = _fit_values(spec, n[idx], np.vstack([y, ys])[:, idx], e[idx], fam[idx], omega)
        return {q: v[q][0] for q in v}, {q: v[q][1:] for q in v}, c2[0], dof, size[0]

    drift = [(q0,) + fit_all(np.arange(q0, s)) for q0 in range(0, s - spec.min_sizes + 1)]
    corr = [(om, q0) + fit_all(np.arange(q0, s), om) for om in OMEGAS for q0 in range(0, s - spec.min_sizes - 1)]
    corr = [c for c in corr if c[5] >= 1]
    out = []
    for q in spec.quantities:
        rows = [dict(n_min=float(n[q0]), n_max=float(n[-1]), value=v[q], stat=_half_width(r[q]), chi2=c2, dof=dof,
                     form="power law") for q0, v, r, c2, dof, _ in drift]
        corrections = [dict(omega=om, n_min=float(n[q0]), value=v[q], stat=_half_width(r[q]), chi2=c2, dof=dof,
                            correction_at_smallest=size, accepted=bool(np.isfinite(v[q]) and size <= MAX_CORRECTION))
                       for om, q0, v, r, c2, dof, size in corr]
        models = [dict(value=r["value"], stat=r["stat"],
                       aic=r["chi2"] + 2 * (s - q0 - r["dof"]) + 2 * q0 if r["dof"] >= 1 else np.nan)
                  for q0, r in enumerate(rows)]
        if not any(np.isfinite(m["aic"]) for m in models):  # too few sizes for a degree of freedom: all sizes
            models[0]["aic"] = 0.0
        value, stat, sys, weights = _model_average(models)
        for row, w in zip(rows, weights):
            row["weight"] = w
        # The drift when one more small size is dropped from the best-supported range, but never
        # less than the resolution of that drift: a change within its noise proves no convergence.
        best = int(np.argmax(weights))
        if best + 1 < len(rows):
            step = abs(rows[best]["value"] - rows[best + 1]["value"])
            sys = float(np.hypot(sys, max(step, _half_width(drift[best][2][q] - drift[best + 1][2][q]))))
        elif len(rows) == 1:
            sys = np.nan
        move = _correction_move(value, corrections)
        if np.isfinite(sys) and np.isfinite(move):
            sys = float(np.hypot(sys, move))
        nmins = [r["n_min"] for r in rows]
        extrap = _extrapolate(nmins, [r["value"] for r in rows])
        extrap_stat = _half_width([_extrapolate(nmins, [d[2][q][i] for d in drift]) for i in range(len(replicas))])
        rows.append(dict(n_min=None, n_max=float(n[-1]), value=extrap, stat=extrap_stat, form="extrapolated 1/L_min -> 0"))
        total = float(np.hypot(stat, sys)) if np.isfinite(stat) and np.isfinite(sys) else np.nan
        reason = "" if np.isfinite(value) and np.isfinite(total) else (
            "no error: too few sizes for a drift" if np.isfinite(value)
            else "no fit: the exponent lies on the edge of its search range")
        out.append(Estimate(spec.name, q, value, stat, sys, total, tuple(n[best:].tolist()),
                            tuple(rows), tuple(corrections), reason, "model average"))
    return out


def _crossing_estimate(table, central, replicas, fam):
    """f_c from the crossing of the spanning probabilities of neighbouring sizes of one family."""
    n = table.sizes
    pairs = [(q, r) for q in range(n.shape[0]) for r in range(q + 1, n.shape[0]) if fam[q] == fam[r]]
    pairs = [min((p for p in pairs if p[0] == q), key=lambda p: p[1]) for q in sorted({p[0] for p in pairs})]
    if not pairs:
        return Estimate("span_crossing", "fc", reason="needs two sizes of one shape family")
    rows, nmins, reps = [], [], []
    for q, r in pairs:
        around, width = central.span_mean[r], central.span_width[q]
        v = central.crossing(q, r, around, width)
        rv = [o.crossing(q, r, around, width) for o in replicas]
        rows.append(dict(n_min=float(n[q]), n_max=float(n[r]), value=v, stat=_half_width(rv)))
        nmins.append(n[q])
        reps.append(rv)
    vals = [row["value"] for row in rows]
    if not np.isfinite(vals[-1]):
        return Estimate("span_crossing", "fc", drift=tuple(rows), reason="the spanning probabilities do not cross")
    # The last crossing, with the change from the one before (and that change's own
    # uncertainty) as its systematic error.
    stat = rows[-1]["stat"]
    sys = float(np.hypot(vals[-1] - vals[-2], _half_width(np.subtract(reps[-1], reps[-2])))) \
        if len(vals) >= 2 and np.isfinite(vals[-2]) else np.nan
    total = float(np.hypot(stat, np.nan_to_num(sys)))
    return Estimate("span_crossing", "fc", vals[-1], stat, sys, total, tuple(n.tolist()), tuple(rows), (),
                    "" if np.isfinite(total) else "no error")


def _collapse_estimates(table, weights, kwargs, omegas, bootstrap, rng):
    """The collapse's Estimates, its central fit and its drift.

    The drift refits the collapse on the sizes >= each N_min and <= each N_max, and on the
    estimate's window slid one size down (bootstrap errors from `weights`). As for the other
    estimators, the estimate is the fit on the largest sizes that keep 3 sizes (all of them with
    fewer), refitted with `bootstrap` replicas and the window systematics. Its systematic error
    adds in quadrature the window scan, the largest change to a neighbouring size range (with
    that change's uncertainty) and the largest move among the accepted correction-to-scaling
    fits (amplitude and shift, on all sizes).
    """
    n = table.sizes
    s = n.shape[0]

    def replica(t, w, idx):
        m2 = np.array([w[q] @ table.samples[q] / w[q].sum() for q in idx])
        return M2Table(f=t.f, sizes=t.sizes, m2=m2, m2_err=t.m2_err, f_span=t.f_span, set_name=t.set_name,
                       variant=t.variant)

    def refits(t, idx, c):
        out = []
        for w in weights:
            try:
                r = scaling.fit_collapse(replica(t, w, idx), start=(c.phi, c.nu, c.f_c), systematics=False, **kwargs)
                out.append((r.phi, r.nu, r.f_c))
            except InvalidInputError:
                out.append((np.nan,) * 3)
        return np.array(out).reshape(-1, 3)

    rows, fits = [], {}
    ranges = [(q0, s) for q0 in range(0, s - 1)] + [(0, q1) for q1 in range(s - 1, 1, -1)]
    if s > 3 and (s - 4, s - 1) not in ranges:  # the estimate's window slid one size down
        ranges.append((s - 4, s - 1))
    for q0, q1 in ranges:
        idx = np.arange(q0, q1)
        row = dict(n_min=float(n[q0]), n_max=float(n[q1 - 1]))
        try:
            c = scaling.fit_collapse(subset(table, idx), systematics=False, **kwargs)
        except InvalidInputError as exc:
            rows.append(dict(row, error=str(exc)))
            continue
        rv = refits(subset(table, idx), idx, c) if weights and table.samples is not None else np.empty((0, 3))
        row.update(phi=c.phi, nu=c.nu, fc=c.f_c, quality=c.quality, n_points=c.n_points)
        for k, qn in enumerate(QUANTITIES):
            row[f"{qn}_err"] = _half_width(rv[:, k]) if rv.size else np.nan
        row["_reps"] = rv
        rows.append(row)
        fits[(q0, q1)] = c
    if (0, s) not in fits:
        raise InvalidInputError(next(r["error"] for r in rows if "error" in r))
    base = [(q0, r) for (q0, q1), r in zip(ranges, rows) if q1 == s and "phi" in r]
    use = max([q0 for q0, _ in base if s - q0 >= 3], default=0)
    fit = scaling.fit_collapse(subset(table, np.arange(use, s)), bootstrap=bootstrap, rng=rng,
                               start=None, **kwargs)
    # the neighbouring size ranges: one size more, one fewer, and the window slid one size down
    neighbours = [(r, True) for q0, r in base if q0 in (use - 1, use + 1)]
    neighbours += [(r, False) for (q0, q1), r in zip(ranges, rows) if (q0, q1) == (use - 1, s - 1) and "phi" in r]
    corr = []
    for om in omegas:
        try:
            c = scaling.fit_collapse(table, systematics=False, omega=om, shift=True,
                                     start=(fits[(0, s)].phi, fits[(0, s)].nu, fits[(0, s)].f_c), **kwargs)
            corr.append(dict(omega=om, phi=c.phi, nu=c.nu, fc=c.f_c, quality=c.quality, amplitude=c.correction,
                             shift=c.shift, accepted=bool(c.quality <= scaling.SYS_MAX_QUALITY * max(fit.quality, 1.0))))
        except InvalidInputError as exc:
            corr.append(dict(omega=om, error=str(exc), accepted=False))
    edges = [scaling.PHI_BOX[0], scaling.PHI_BOX[1]], [scaling.NU_BOX[0], scaling.NU_BOX[1]]
    at_edge = any(abs(v - e) <= 0.01 * abs(e) for v, es in ((fit.phi, edges[0]), (fit.nu, edges[1])) for e in es)
    estimates = []
    for k, qn in enumerate(QUANTITIES):
        name = {"fc": "f_c"}.get(qn, qn)
        value = getattr(fit, name)
        stat = getattr(fit, f"{name}_err")
        # The drift to the neighbouring size ranges and its uncertainty: for nested ranges the
        # variance of the difference is about the difference of the variances; the slid window
        # shares only some sizes, so its variances are added.
        steps = []
        for r, nested in neighbours:
            e2 = np.nan_to_num(r[f"{qn}_err"]) ** 2
            steps.append(float(np.hypot(r[qn] - value, np.sqrt(abs(stat ** 2 - e2) if nested else stat ** 2 + e2))))
        sys_parts = [getattr(fit, f"{name}_sys_window"), max(steps) if steps else np.nan,
                     _correction_move(value, [dict(value=c.get(qn, np.nan), accepted=c["accepted"]) for c in corr])]
        sys = float(np.sqrt(np.nansum(np.square(sys_parts)))) if np.any(np.isfinite(sys_parts)) else np.nan
        drift = [dict(n_min=r["n_min"], n_max=r["n_max"], value=r.get(qn), stat=r.get(f"{qn}_err"),
                      quality=r.get("quality"), error=r.get("error")) for r in rows]
        three = [r for q0, r in base if s - q0 >= 3]
        if len(three) >= 2:
            nm = [r["n_min"] for r in three]
            ex = _extrapolate(nm, [r[qn] for r in three])
            reps = [r["_reps"] for r in three]
            m = min(len(rv) for rv in reps)
            ex_stat = _half_width([_extrapolate(nm, [rv[i, k] for rv in reps]) for i in range(m)]) if m else np.nan
            drift.append(dict(n_min=None, n_max=float(n[-1]), value=ex, stat=ex_stat, form="extrapolated 1/L_min -> 0"))
        corrections = [dict(omega=c["omega"], value=c.get(qn), quality=c.get("quality"), amplitude=c.get("amplitude"),
                            shift=c.get("shift"), accepted=c["accepted"], error=c.get("error")) for c in corr]
        total = float(np.hypot(stat, np.nan_to_num(sys))) if np.isfinite(stat) else np.nan
        reason = "" if np.isfinite(total) else "no error: needs a bootstrap"
        if at_edge:
            reason = f"the collapse fit lies on the edge of its search box (phi {fit.phi:.3g}, nu {fit.nu:.3g})"
        estimates.append(Estimate("collapse", qn, value, stat, sys, total, tuple(n[use:].tolist()), tuple(drift),
                                  tuple(corrections), reason, "collapse"))
    for r in rows:
        r.pop("_reps", None)
    return estimates, fit, rows


def _combine(estimates, quantity):
    """Inverse-variance mean of the available estimates of one quantity; (value, stat, sys, chi2, dof)."""
    use = [e for e in estimates if e.quantity == quantity and e.ok and e.total > 0]
    if not use:
        return np.nan, np.nan, np.nan, np.nan, 0
    v = np.array([e.value for e in use])
    t = np.array([e.total for e in use])
    st = np.array([e.stat for e in use])
    w = 1.0 / t ** 2
    mean = float(np.sum(w * v) / np.sum(w))
    chi2 = float(np.sum(w * (v - mean) ** 2))
    dof = len(use) - 1
    # Correlated estimators: the error never shrinks below the best single one; Birge ratio on top.
    best = int(np.argmin(t))
    total = float(t[best]) * (max(1.0, np.sqrt(chi2 / dof)) if dof > 0 else 1.0)
    stat = float(min(st[best], total))
    sys = float(np.sqrt(max(total ** 2 - stat ** 2, 0.0)))
    return mean, stat, sys, chi2, dof


def parse_reference(text) -> float:
    """A reference value such as '4/3' or '1.6'."""
    try:
        return float(Fraction(str(text)))
    except (ValueError, ZeroDivisionError):
        raise InvalidInputError(f"compare: expected a number or fraction such as 4/3, got {text!r}") from None


def analyse(table: M2Table, *, bootstrap: int = 200, rng=0, x_max: float = scaling.DEFAULT_X_MAX,
            height: float | None = None, compare=(), collapse_bootstrap: int | None = None,
            corrections: bool = True) -> Analysis:
    """Estimate phi, nu, f_c of one table from every estimator that its data allow, and combine them.

    Parameters
    ----------
    table : M2Table, at least 2 sizes; per-sample m2 and f_span enable the spanning estimators
        and the bootstrap over samples (a table of means only gets a parametric bootstrap of the
        collapse and the peak estimators)
    bootstrap : replicas shared by all estimators (>= 20 for an error; 0 leaves them NaN)
    rng : seed or Generator of the bootstrap
    x_max, height : the collapse window (scaling.fit_collapse)
    compare : reference values of nu (floats or strings like '4/3'), reported in sigmas
    collapse_bootstrap : replicas for the collapse drift refits (default bootstrap // 10, at
        least 2: each refit costs a polish); corrections : also fit the profiled
        correction-to-scaling collapses

    Returns
    -------
    Analysis
    """
    if not isinstance(table, M2Table):
        raise InvalidInputError(f"table: expected an M2Table, got {type(table).__name__}")
    bootstrap = _check.integer("bootstrap", bootstrap, minimum=0)
    rng = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(_check.integer("rng", rng, minimum=0))
    refs = [parse_reference(c) for c in compare]
    if table.sizes.shape[0] < 2:
        raise InvalidInputError(f"table: expected at least 2 sizes, got {table.sizes.shape[0]} size(s) {table.sizes.tolist()}")
    diagnostics, notes = [], []
    fams = _families(table)
    usable = [(lab, idx) for lab, idx in fams if idx.size >= 2]
    if not usable:
        raise InvalidInputError("table: expected at least 2 sizes of one shape family, got "
                                + ", ".join(f"{lab}: {idx.size} size(s)" for lab, idx in fams))
    # The estimators fit every family with >= 2 sizes, with common exponents and an amplitude per
    # family; the collapse uses the family with the most sizes (the largest N on a tie).
    keep = np.sort(np.concatenate([idx for _, idx in usable]))
    work = subset(table, keep) if keep.size < table.sizes.shape[0] else table
    fam = np.zeros(work.sizes.shape[0], dtype=np.int64)
    for k, (_, idx) in enumerate(usable):
        fam[np.searchsorted(keep, idx)] = k
    lab, idx = collapse_family(table)
    collapse_idx = np.searchsorted(keep, idx)
    if len(fams) > 1:
        dropped = [f"{lab_}" for lab_, idx_ in fams if idx_.size < 2]
        notes.append(f"{len(fams)} shape families ({', '.join(f'{a}: {i.size} sizes' for a, i in fams)}): the estimators "
                     f"fit {len(usable)} of them with common exponents and one amplitude each"
                     + (f" ({', '.join(dropped)} left out: one size)" if dropped else "")
                     + f"; the collapse uses the {lab} family")
    family = lab if len(usable) == 1 else " + ".join(lab_ for lab_, _ in usable)
    kwargs = dict(x_max=x_max, height=height)
    spans, span_reason = _spans(work)
    weights = list(scaling.unit_weights(work, bootstrap, rng)) if work.samples is not None and bootstrap else []
    central = _Observables(work, spans)
    # The slope of the spanning probability is read at the crossing of the two largest sizes'
    # spanning probabilities (else the collapse's f_c, else the largest size's mean f_span).
    f_star = np.nan
    if spans is not None:
        r = work.sizes.shape[0] - 1
        q = int(np.nonzero(fam[:r] == fam[r])[0].max())  # the largest size of the same shape family
        f_star = central.crossing(q, r, central.span_mean[r], central.span_width[q])
    if spans is not None and not np.isfinite(f_star):
        try:
            f_star = scaling.fit_collapse(work, systematics=False, **kwargs).f_c
        except InvalidInputError:
            f_star = float(central.span_mean[-1])
    if work.samples is not None:
        reps = [_Observables(work, spans, w, central.bandwidth if spans is not None else None) for w in weights]
    else:  # means only: parametric replicas of each curve (thresholds independent)
        reps = [_Observables(work, None, curves=work.m2 + work.m2_err * rng.standard_normal(work.m2.shape))
                for _ in range(bootstrap)]
    estimates = []
    for spec in _specs(f_star):
        if spec.uses_spans and spans is None:
            reason = span_reason
        elif spec.name == "span_mass" and central.span_mass is None:
            reason = "the table has no per-sample masses of the spanning cluster (s_span)"
        elif not reps:
            reason = "needs a bootstrap (bootstrap >= 2)"
        else:
            estimates.extend(_run_spec(spec, work, fam, central, reps))
            continue
        estimates.extend(Estimate(spec.name, q, reason=reason) for q in spec.quantities)
    if work.samples is None or spans is None or not reps:
        estimates.append(Estimate("span_crossing", "fc", reason="the table has no per-sample data (e.g. a CSV of means)"
                                  if work.samples is None else span_reason or "needs a bootstrap (bootstrap >= 2)"))
    else:
        estimates.append(_crossing_estimate(work, central, reps, fam))
    cb = max(bootstrap // 10, 2) if collapse_bootstrap is None else _check.integer("collapse_bootstrap", collapse_bootstrap, minimum=0)
    cw = [[w[q] for q in collapse_idx] for w in weights[:cb]]
    try:
        col, fit, drift = _collapse_estimates(subset(work, collapse_idx), cw, kwargs, OMEGAS if corrections else (),
                                              bootstrap, rng)
    except InvalidInputError as exc:
        col, fit, drift = [Estimate("collapse", q, reason=str(exc)) for q in QUANTITIES], None, ()
    estimates.extend(col)
    if not any(e.ok for e in estimates):
        raise InvalidInputError("table: expected data that some estimator can use, got none: "
                                + "; ".join(sorted({f"{e.name}: {e.reason}" for e in estimates})))
    if fit is None:
        diagnostics.append(f"the collapse could not run: {col[0].reason}")
    if work.sizes.shape[0] < 3:
        diagnostics.append(f"only {work.sizes.shape[0]} sizes: no drift, so the corrections to scaling cannot be judged")
    if work.samples is not None:
        units = min(np.unique(work.groups[q] if work.groups is not None else np.arange(work.samples[q].shape[0])).size
                    for q in range(work.sizes.shape[0]))
        if units < MIN_UNITS:
            diagnostics.append(f"only {units} independent units (packings, chains) per size: the bootstrap errors mean "
                               f"little below {MIN_UNITS}")
    if fit is not None and fit.quality > S_BAD:
        diagnostics.append(f"the collapse is poor: S = {fit.quality:.1f} > {S_BAD:g} in its window")
    if work.samples is None:
        diagnostics.append("no per-sample data: the spanning estimators could not run, and the parametric bootstrap "
                           "of the others ignores the correlation of m2 between thresholds")

    result = {}
    for q in QUANTITIES:
        mean, stat, sys, c2, dof = _combine(estimates, q)
        result[q] = (mean, stat, sys)
        if dof > 0 and chi2_dist.sf(c2, dof) < P_DISAGREE:
            names = ", ".join(f"{e.name} {e.value:.4g}+-{e.total:.2g}" for e in estimates if e.quantity == q and e.ok)
            diagnostics.append(f"the estimators of {q} disagree beyond their errors (chi2 = {c2:.1f} for {dof} dof): {names}")
        if not np.isfinite(mean):
            diagnostics.append(f"no estimator of {q} could run")
    for e in estimates:
        ex = [r for r in e.drift if r.get("form") == "extrapolated 1/L_min -> 0"]
        if e.ok and ex and np.isfinite(ex[0]["value"]) and np.isfinite(ex[0]["stat"]):
            gap = abs(ex[0]["value"] - e.value) / np.hypot(e.total, ex[0]["stat"])
            if gap > DRIFT_SIGMA:
                diagnostics.append(f"{e.name} ({e.quantity}): its drift extrapolates to {ex[0]['value']:.4g}, "
                                   f"{gap:.1f} sigma from its estimate {e.value:.4g}: the sizes have not converged")
        used = [r for r in e.drift if e.ok and r.get("form") == "power law" and r["n_min"] == e.sizes[0]]
        if used and used[0]["dof"] > 0 and np.isfinite(used[0]["chi2"]) \
                and chi2_dist.sf(used[0]["chi2"], used[0]["dof"]) < P_DISAGREE:
            diagnostics.append(f"{e.name} ({e.quantity}): the fit behind its value (N >= {e.sizes[0]:g}) fails its chi^2 "
                               f"test (chi2 = {used[0]['chi2']:.1f} for {used[0]['dof']} dof)")
    compare_rows = []
    nu, nu_stat, nu_sys = result["nu"]
    nu_tot = float(np.hypot(nu_stat, np.nan_to_num(nu_sys)))
    for r in refs:
        compare_rows.append(dict(quantity="nu", reference=r, sigma=abs(nu - r) / nu_tot if nu_tot > 0 else np.nan))
    return Analysis(
        phi=result["phi"][0], nu=nu, fc=result["fc"][0],
        phi_stat=result["phi"][1], nu_stat=nu_stat, fc_stat=result["fc"][1],
        phi_sys=result["phi"][2], nu_sys=nu_sys, fc_sys=result["fc"][2],
        converged=not diagnostics, diagnostics=tuple(diagnostics), estimates=tuple(estimates), collapse=fit,
        drift=tuple(drift), family=family, n_bootstrap=bootstrap, compare=tuple(compare_rows), notes=tuple(notes),
    )


# ---------------------------------------------------------------- several sets, one scaling function


@dataclass(frozen=True, slots=True)
class UniversalAnalysis:
    """Several sets as one universality class: every set's own analysis, combined, and the joint collapse.

    phi, nu and *_stat, *_sys, total(q) : the inverse-variance combination of the sets' own
        combined estimates (independent sets), widened by the Birge ratio where they scatter
    per_set : the sets' own Analysis, in input order
    fit : scaling.UniversalFit of the sets' collapse families (common phi, nu; per set f_c, A,
        B): the scaling function and amplitudes; its bootstrap errors are not the verdict's
    converged, diagnostics, notes, compare : as in Analysis; `converged` is False when a set is
        not converged, when the sets' exponents disagree beyond their errors (p < P_DISAGREE:
        not one class at this precision), or when the joint collapse is poor (S > S_BAD)
    """

    phi: float
    nu: float
    phi_stat: float
    nu_stat: float
    phi_sys: float
    nu_sys: float
    per_set: tuple
    fit: object
    converged: bool
    diagnostics: tuple
    notes: tuple
    compare: tuple = ()

    def total(self, q) -> float:
        return float(np.hypot(getattr(self, f"{q}_stat"), np.nan_to_num(getattr(self, f"{q}_sys"))))

    def to_dict(self) -> dict:
        out = self.fit.to_dict()  # quality, window, sets (f_c, A, B), ... of the joint collapse
        out["collapse_phi"], out["collapse_nu"] = out["phi"], out["nu"]
        for q in ("phi", "nu"):
            out[q] = getattr(self, q)
            out[f"{q}_err"] = getattr(self, f"{q}_stat")
            out[f"{q}_sys"] = getattr(self, f"{q}_sys")
            out[f"{q}_total_err"] = self.total(q)
        for row, a in zip(out["sets"], self.per_set):
            row.update({f"{q}_own": getattr(a, q) for q in QUANTITIES})
            row.update({f"{q}_own_total_err": a.total(q) for q in QUANTITIES}, converged=a.converged, family=a.family)
        out.update(converged=self.converged, diagnostics=list(self.diagnostics), notes=list(self.notes),
                   compare=list(self.compare))
        return _clean(out)


def analyse_universal(tables, *, bootstrap: int = 100, rng=0, x_max: float = scaling.DEFAULT_X_MAX,
                      height: float | None = None, compare=(), analyses=None) -> UniversalAnalysis:
    """Are several sets one universality class? Each set's `analyse`, combined, and the joint collapse.

    analyses : the sets' own Analysis, in the order of `tables`, when already computed (with the
        same bootstrap, rng, x_max and height); None runs them here.

    The exponents are the combination of the sets' own estimates (each with its total error),
    because the joint collapse alone inherits the collapse's finite-size bias and its bootstrap
    errors are too small for a verdict (docs/fss.md). The joint collapse (scaling.fit_universal
    on each set's collapse family) supplies the common scaling function and the per-set f_c, A, B.
    """
    tables = list(tables)
    if len(tables) < 2:
        raise InvalidInputError(f"tables: expected at least 2 sets for a universal analysis, got {len(tables)}")
    refs = [parse_reference(c) for c in compare]
    if analyses is None:
        per_set = tuple(analyse(t, bootstrap=bootstrap, rng=rng, x_max=x_max, height=height) for t in tables)
    else:
        per_set = tuple(analyses)
        if len(per_set) != len(tables) or not all(isinstance(a, Analysis) for a in per_set):
            raise InvalidInputError(f"analyses: expected one Analysis per table ({len(tables)}), got {len(per_set)} items")
    diagnostics, notes = [], []
    for t, a in zip(tables, per_set):
        if not a.converged:
            diagnostics.append(f"{t.set_name} is not converged on its own: " + "; ".join(a.diagnostics))
    result = {}
    for q in ("phi", "nu"):
        v = np.array([getattr(a, q) for a in per_set])
        e = np.array([a.total(q) for a in per_set])
        ok = np.isfinite(v) & np.isfinite(e) & (e > 0)
        if ok.sum() == 0:
            result[q] = (np.nan, np.nan, np.nan)
            continue
        w = 1.0 / e[ok] ** 2
        mean = float(np.sum(w * v[ok]) / w.sum())
        err = float(1.0 / np.sqrt(w.sum()))
        c2, dof = float(np.sum(w * (v[ok] - mean) ** 2)), int(ok.sum()) - 1
        birge = max(1.0, float(np.sqrt(c2 / dof))) if dof > 0 else 1.0
        result[q] = (mean, err * birge, np.nan)
        if dof > 0 and chi2_dist.sf(c2, dof) < P_DISAGREE:
            diagnostics.append(f"the sets' {q} disagree beyond their errors (chi2 = {c2:.1f} for {dof} dof): not one "
                               f"class at this precision")
    used = []
    for t in tables:
        lab, idx = collapse_family(t)
        used.append(subset(t, idx) if idx.size < t.sizes.shape[0] else t)
        if idx.size < t.sizes.shape[0]:
            notes.append(f"{t.set_name}: the joint collapse uses its {lab} family ({idx.size} of {t.sizes.shape[0]} sizes)")
    fit = scaling.fit_universal(used, bootstrap=0, x_max=x_max, height=height)
    if fit.quality > S_BAD:
        diagnostics.append(f"the joint collapse is poor: S = {fit.quality:.3g} > {S_BAD:g}")
    nu, nu_err = result["nu"][0], result["nu"][1]
    rows = tuple(dict(quantity="nu", reference=r, sigma=abs(nu - r) / nu_err if nu_err > 0 else np.nan) for r in refs)
    return UniversalAnalysis(phi=result["phi"][0], nu=nu, phi_stat=result["phi"][1], nu_stat=nu_err,
                             phi_sys=result["phi"][2], nu_sys=result["nu"][2], per_set=per_set, fit=fit,
                             converged=not diagnostics, diagnostics=tuple(diagnostics), notes=tuple(notes),
                             compare=rows)
