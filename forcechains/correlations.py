"""Spatial correlations of bond forces and their decay exponent a, C(r) ~ r^(-a).

Why. Long-range correlated disorder with C(r) ~ r^(-a) in d = 2 changes the percolation
exponent to nu = 2/a only if a < 2/nu_perc = 3/2 (Weinrib & Halperin 1983); otherwise the force
chains stay in the random-percolation class, nu = 4/3. The Nature paper's nu = 1.6 would need
a = 2/1.6 = 1.25. This module measures a on force networks with an estimator that survives the
finite periodic cell.

What is measured. A sample is a ForceField: bond midpoints x_b and forces F_b, with the forces in
units of the sample's own mean (F_b / <F>) and lengths in units of the mean grain diameter
(2 x mean radius; lattice spacing for lattices; the CSV's own unit times --diameter).

Estimators (docs/correlations.md):

- ``block`` (open samples; a cross-check on periodic cells): tile the cell with m x m square blocks of side l = L/m, take the mean
  bond force of every block, and its variance V(l) over the blocks about their common mean. For
  a < 2, V(l) ~ l^(-a); short-range (or any a >= 2 with a finite integral of C): V(l) ~ l^(-2).
  The subtracted mean would bend a naive power law (V_obs = V(l) - V(L) exactly, by the law of
  total variance), so on a periodic cell the model is the exact torus sum
  V(l) = A sum_{n != 0} |n|^(a-2) W_m(n), W_m(n) = sinc^2(pi n_x/m) sinc^2(pi n_y/m),
  i.e. the block variance of a field whose spectrum is |k|^(a-2) on the cell's own wavevectors
  k = 2 pi n / L; the k = 0 mode (the subtracted mean) is left out exactly. Open samples (a
  snooker rack, a CSV without --box) use the blocks lying wholly inside the region and the
  approximate model V = A (l^(-a) - (sqrt(M) l)^(-a)), M blocks.
- ``sk`` (primary on periodic cells: 3x smaller errors than block on the same data): the structure factor S(k) = |sum_b w_b exp(i k.x_b)|^2 / n_bonds of the weights
  w_b = F_b/<F> - 1 on the cell's wavevectors (periodic cells only), shell-averaged; on a torus
  the mean subtraction touches only k = 0, so S(k) ~ k^(a-2) (flat for short range) is fitted as
  it is. Scales are quoted as r = 2 pi / k.

The exponent is fitted by least squares in log V (log S) over the scales in [r_min, r_max]
(diameters), each scale weighted equally, on the mean over samples. Errors: a jackknife over
independent samples (a_stat) and the largest shift of a when the range is narrowed by a factor
1.5 at either end (a_sys); a_err = sqrt(a_stat^2 + a_sys^2). A single sample has no
statistical error (a_stat = nan).

A short-range (white) part of the forces adds ~ l^(-2) to V and so pulls a towards 2 at small
l: r_min is several diameters by default and the range sensitivity is part of the error.
"""
from __future__ import annotations

import math
import os
from dataclasses import dataclass, field

import numpy as np

from . import _check
from .errors import InvalidInputError
from .records import ContactNetwork

METHODS = ("block", "sk")
DEFAULT_METHOD = "sk"
"""Primary estimator on periodic cells (open samples: 'block', the only one defined there)."""
DEFAULT_R_MIN = 3.0
"""Default smallest fitted scale, in mean grain diameters."""
A_RELEVANT = 1.5
"""Weinrib-Halperin: correlations change nu only if a < 2 / nu_perc = 3/2."""
A_PAPER = 1.25
"""a = 2 / 1.6: what the paper's nu = 1.6 would need."""
A_SHORT = 2.0
"""a = 2: short-range correlations (and the snooker flat ensemble, Turitsyn et al.)."""
NU_PERC = 4.0 / 3.0
_SCALE_RATIO = 1.15  # scales closer than this factor are thinned out (equal weight per log l)
_RANGE_FACTOR = 1.5  # the fit range is narrowed by this factor at either end for a_sys
_A_BOUNDS = (0.02, 3.5)


@dataclass(frozen=True)
class ForceField:
    """One sample of bond forces at bond midpoints.

    points : (m, 2) float64 bond midpoints, in mean grain diameters (periodic: wrapped into
        [0, box))
    force : (m,) float64 bond forces in units of the sample's own mean (mean exactly 1)
    box : (2,) float64 cell extent (periodic) or bounding box (open), in diameters
    origin : (2,) float64 lower-left corner (open samples; zeros for periodic ones)
    periodic : True for a periodic cell
    region : (v, 2) float64 convex polygon (counter-clockwise) holding the sample (open samples),
        or None (periodic: the cell)
    unit : length of one diameter in the source's own units (positions were divided by it)
    source : what produced it
    """

    points: np.ndarray
    force: np.ndarray
    box: np.ndarray
    origin: np.ndarray
    periodic: bool
    region: np.ndarray | None = None
    unit: float = 1.0
    source: str = "unknown"

    @property
    def n_bonds(self) -> int:
        return int(self.force.shape[0])


def make_field(points, force, box=None, region=None, unit=1.0, source="unknown") -> ForceField:
    """A validated ForceField from midpoints and forces in the source's units.

    points (m, 2) and force (m,) finite, force >= 0 with a positive mean; box L (float) or
    (lx, ly) makes a periodic cell (points wrapped into it), None an open sample whose region
    is `region` (convex polygon, source units) or else the bounding box of the points; unit is
    the mean grain diameter in the same units (lengths are divided by it).
    """
    unit = _check.real("unit", unit, low=0.0, low_open=True)
    p = _check.array("points", points, np.float64, (None, 2))
    m = p.shape[0]
    f = _check.array("force", force, np.float64, (m,))
    if m < 2:
        raise InvalidInputError(f"force: expected at least 2 bonds in a sample, got {m}")
    if f.min() < 0:
        raise InvalidInputError(f"force: expected values >= 0, got {float(f.min())!r}")
    mean = float(f.mean())
    if not mean > 0:
        raise InvalidInputError(f"force: expected a positive mean force, got {mean!r}")
    if box is not None:
        b = np.broadcast_to(np.asarray(box, dtype=np.float64), (2,)).copy()
        if not np.all(np.isfinite(b)) or b.min() <= 0:
            raise InvalidInputError(f"box: expected a finite cell length > 0, got {box!r}")
        b = b / unit
        q = np.mod(p / unit, b)
        q = np.where(q >= b, q - b, q)  # mod can round up to b itself
        out_region, origin, periodic = None, np.zeros(2), True
    else:
        q = p / unit
        if region is None:
            lo, hi = q.min(axis=0), q.max(axis=0)
            out_region = np.array([[lo[0], lo[1]], [hi[0], lo[1]], [hi[0], hi[1]], [lo[0], hi[1]]])
        else:
            out_region = _check.array("region", region, np.float64, (None, 2)) / unit
            if out_region.shape[0] < 3:
                raise InvalidInputError(f"region: expected a polygon of >= 3 vertices, got {out_region.shape[0]}")
        origin = out_region.min(axis=0)
        b = out_region.max(axis=0) - origin
        if b.min() <= 0:
            raise InvalidInputError(f"points: expected an open sample of nonzero extent, got extent {tuple(b * unit)}")
        periodic = False
    q = np.ascontiguousarray(q)
    fn = np.ascontiguousarray(f / mean)
    for a in (q, fn, b, origin):
        a.setflags(write=False)
    if out_region is not None:
        out_region = np.ascontiguousarray(out_region)
        out_region.setflags(write=False)
    return ForceField(points=q, force=fn, box=b, origin=np.asarray(origin, float), periodic=periodic,
                      region=out_region, unit=unit, source=source)


def force_field(network: ContactNetwork, region=None) -> ForceField:
    """The bond midpoints, normalised forces and cell of a ContactNetwork with positions.

    Periodic networks (packings, lattices) need branch vectors (or images) and a box: midpoint =
    x_i + branch / 2, wrapped into the cell. Open networks (a snooker rack) use the plain
    midpoints and the convex `region` (default: the network's box from its origin). Lengths are
    divided by the mean grain diameter 2 <radius> (1 without radii).
    """
    if not isinstance(network, ContactNetwork):
        raise InvalidInputError(f"network: expected a ContactNetwork, got {type(network).__name__}")
    if network.positions is None:
        raise InvalidInputError(f"network: expected grain positions, got a {network.source!r} network without them")
    unit = 2.0 * float(np.mean(network.radii)) if network.radii is not None else 1.0
    pos = network.positions
    if network.periodic:
        if network.box is None:
            raise InvalidInputError("network: expected a periodic network with a box, got box None")
        if network.branch is not None:
            branch = network.branch
        elif network.image is not None:
            branch = pos[network.j] + network.image * network.box - pos[network.i]
        else:
            raise InvalidInputError("network: expected branch vectors or images of a periodic network, got neither")
        mid = pos[network.i] + 0.5 * branch
        return make_field(mid, network.force, box=network.box, unit=unit, source=network.source)
    mid = 0.5 * (pos[network.i] + pos[network.j])
    if region is None and network.box is not None and network.origin is not None:
        lo, hi = network.origin, network.origin + network.box
        region = np.array([[lo[0], lo[1]], [hi[0], lo[1]], [hi[0], hi[1]], [lo[0], hi[1]]])
    return make_field(mid, network.force, region=region, unit=unit, source=network.source)


def snooker_region(n_rows) -> np.ndarray:
    """The rack triangle through the centres of its three corner disks (radius 1 units): every
    bond midpoint lies inside it. Counter-clockwise vertices."""
    n = _check.integer("n_rows", n_rows, minimum=2)
    h = math.sqrt(3.0) * (n - 1)
    return np.array([[-(n - 1.0), 0.0], [n - 1.0, 0.0], [0.0, h]])


def shuffled(field_: ForceField, rng) -> ForceField:
    """The same midpoints with the forces randomly permuted among the bonds: the control.

    Equivalent to forcechains.sources.percolation.shuffled_forces on the network: P(F) exactly
    kept, every spatial correlation destroyed.
    """
    g = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
    f = np.ascontiguousarray(field_.force[g.permutation(field_.n_bonds)])
    f.setflags(write=False)
    return ForceField(points=field_.points, force=f, box=field_.box, origin=field_.origin, periodic=field_.periodic,
                      region=field_.region, unit=field_.unit, source=field_.source + "+shuffled")


# --- block variances -------------------------------------------------------------------------


def _inside(region, pts):
    """Boolean: points inside (or on) the convex counter-clockwise polygon."""
    ok = np.ones(pts.shape[0], dtype=bool)
    v = region
    for q in range(v.shape[0]):
        a, b = v[q], v[(q + 1) % v.shape[0]]
        cross = (b[0] - a[0]) * (pts[:, 1] - a[1]) - (b[1] - a[1]) * (pts[:, 0] - a[0])
        ok &= cross >= -1e-9 * max(1.0, float(np.abs(v).max()))
    return ok


def _ccw(region):
    v = np.asarray(region, float)
    area2 = np.sum(v[:, 0] * np.roll(v[:, 1], -1) - np.roll(v[:, 0], -1) * v[:, 1])
    return v if area2 >= 0 else v[::-1].copy()


def _block_stats(fld: ForceField, l, m=None):
    """(variance about the mean of block means, number of blocks with bonds) at block side l.

    Periodic: m x m blocks tiling the cell (l = box / m). Open: a grid of side l from the
    region's lower-left corner, blocks whose four corners lie inside the region.
    """
    p, f = fld.points, fld.force
    if fld.periodic:
        lx, ly = fld.box / m
        bx = np.minimum((p[:, 0] / lx).astype(np.int64), m - 1)
        by = np.minimum((p[:, 1] / ly).astype(np.int64), m - 1)
        idx = by * m + bx
        nblock = m * m
        keep = np.ones(nblock, dtype=bool)
    else:
        nx = int(math.floor(fld.box[0] / l + 1e-9))
        ny = int(math.floor(fld.box[1] / l + 1e-9))
        if nx < 1 or ny < 1:
            return math.nan, 0
        gx, gy = np.meshgrid(np.arange(nx), np.arange(ny))
        gx, gy = gx.ravel(), gy.ravel()
        region = _ccw(fld.region)
        keep = np.ones(gx.size, dtype=bool)
        for cx, cy in ((0, 0), (1, 0), (0, 1), (1, 1)):
            corners = np.column_stack([fld.origin[0] + (gx + cx) * l, fld.origin[1] + (gy + cy) * l])
            keep &= _inside(region, corners)
        rel = (p - fld.origin) / l
        bx = np.floor(rel[:, 0]).astype(np.int64)
        by = np.floor(rel[:, 1]).astype(np.int64)
        good = (bx >= 0) & (bx < nx) & (by >= 0) & (by < ny)
        idx = np.where(good, by * nx + bx, -1)
        nblock = nx * ny
        sel = idx >= 0
        idx, f = idx[sel], f[sel]
    count = np.bincount(idx, minlength=nblock)
    total = np.bincount(idx, weights=f, minlength=nblock)
    use = keep & (count > 0)
    k = int(use.sum())
    if k < 2:
        return math.nan, k
    means = total[use] / count[use]
    return float(np.mean((means - means.mean()) ** 2)), k


def block_scales(box, r_min, r_max, periodic=True):
    """The block sides (diameters) of a fit: periodic cells l = L/m for integer m >= 2, open
    regions log-spaced; thinned so neighbouring scales differ by >= 15% (equal weight per log l).
    Returns (l, m) arrays (m = 0 for open regions)."""
    L = float(np.min(box))
    if periodic:
        ms = np.arange(2, int(L / r_min) + 1)
        ls = float(np.mean(box)) / ms
        sel = (ls >= r_min * (1 - 1e-9)) & (ls <= r_max * (1 + 1e-9))
        ls, ms = ls[sel], ms[sel]
    else:
        if r_max <= r_min:
            return np.array([]), np.array([], dtype=np.int64)
        n = int(math.floor(math.log(r_max / r_min) / math.log(_SCALE_RATIO))) + 1
        ls = r_max / _SCALE_RATIO ** np.arange(n)
        ms = np.zeros(n, dtype=np.int64)
    keep, last = [], None
    for q in np.argsort(-ls):
        if last is None or last / ls[q] >= _SCALE_RATIO - 1e-12:
            keep.append(q)
            last = ls[q]
    keep = np.array(keep, dtype=np.int64)
    return ls[keep], ms[keep]


def block_variance(fields, r_min=DEFAULT_R_MIN, r_max=None):
    """Block variances of one or more samples of the same geometry.

    Returns dict with l (scales, diameters), m (blocks per side, periodic; 0 open), n_blocks
    (mean per sample), var (n_samples, n_scales). Samples must be all periodic (their scales
    are set by the first cell) or all open.
    """
    fields = _fields(fields)
    periodic = fields[0].periodic
    r_min, r_max = _range(fields[0], r_min, r_max, "block")
    ls, ms = block_scales(fields[0].box if periodic else _open_extent(fields[0]), r_min, r_max, periodic)
    var = np.full((len(fields), ls.size), np.nan)
    nb = np.zeros((len(fields), ls.size))
    for s, fld in enumerate(fields):
        for q in range(ls.size):
            var[s, q], nb[s, q] = _block_stats(fld, ls[q], int(ms[q]) if periodic else None)
    ok = np.all(np.isfinite(var), axis=0) & (nb.min(axis=0) >= (2 if periodic else 3))
    return {"l": ls[ok], "m": ms[ok], "n_blocks": nb[:, ok].mean(axis=0), "var": var[:, ok], "r_min": r_min,
            "r_max": r_max}


def _open_extent(fld):
    return fld.box


def _torus_basis(ms, k_factor=16, k_min=64):
    """Per block count m: (log |n|^2 bins, summed window weights) of the exact torus sum.

    sum_{n != 0} |n|^(a-2) W_m(n) over |n_x|, |n_y| <= K (K = max(k_min, k_factor * max m)),
    grouped into fine bins of log |n|^2 (width 1e-3) so that any a costs one small dot product.
    """
    K = max(k_min, k_factor * int(max(ms)))
    n = np.arange(0, K + 1, dtype=np.float64)
    mult = np.where(n == 0, 1.0, 2.0)  # +-n
    n2 = n[:, None] ** 2 + n[None, :] ** 2
    mult2 = mult[:, None] * mult[None, :]
    mask = n2 > 0
    logn2 = np.log(n2[mask])
    edges_w = 1e-3
    bins = np.floor(logn2 / edges_w).astype(np.int64)
    nbins = int(bins.max()) + 1
    centre_sum = np.bincount(bins, weights=logn2, minlength=nbins)
    out = []
    for m in ms:
        s = np.sinc(n / m) ** 2  # numpy sinc(x) = sin(pi x)/(pi x)
        w = (s[:, None] * s[None, :] * mult2)[mask]
        wsum = np.bincount(bins, weights=w, minlength=nbins)
        out.append(wsum)
    counts = np.bincount(bins, minlength=nbins)
    used = counts > 0
    centres = centre_sum[used] / counts[used]
    return centres, np.array([w[used] for w in out])


@dataclass(frozen=True)
class _Model:
    """log model(scale; a) up to an additive constant, for the fit."""

    kind: str
    scales: np.ndarray
    extra: tuple = ()

    def log(self, a, sel):
        if self.kind == "torus":
            centres, weights = self.extra
            return np.log(weights[sel] @ np.exp(0.5 * (a - 2.0) * centres))
        if self.kind == "open":
            (nblocks,) = self.extra
            l = self.scales[sel]
            big = np.sqrt(nblocks[sel]) * l
            return np.log(np.maximum(l ** -a - big ** -a, 1e-300))
        return (a - 2.0) * np.log(2.0 * math.pi / self.scales[sel])  # sk: S ~ k^(a-2), r = 2 pi / k


def _fit_a(model: _Model, y, sel):
    """Best a of log y = c + log model(a) over the scales sel (equal weights)."""
    y = y[sel]
    if model.kind == "sk":
        x = np.log(2.0 * math.pi / model.scales[sel])
        slope = np.polyfit(x, y, 1)[0]
        return float(slope + 2.0)

    def q(a):
        r = y - model.log(a, sel)
        return float(np.sum((r - r.mean()) ** 2))

    grid = np.linspace(*_A_BOUNDS, 175)
    vals = np.array([q(a) for a in grid])
    k = int(np.argmin(vals))
    lo, hi = grid[max(k - 1, 0)], grid[min(k + 1, grid.size - 1)]
    from scipy.optimize import minimize_scalar

    res = minimize_scalar(q, bounds=(lo, hi), method="bounded", options={"xatol": 1e-5})
    return float(res.x)


# --- structure factor ------------------------------------------------------------------------


_SK_CHUNK_VALUES = 1 << 24  # values per work array of structure_factor (128 MB of float64)


def structure_factor(fields, r_min=DEFAULT_R_MIN, r_max=None):
    """Shell-averaged S(k) of the weights w_b = F_b/<F> - 1 on the cell's wavevectors.

    Periodic samples only. k = 2 pi (n_x / L_x, n_y / L_y), n != 0, half plane (S(k) = S(-k)),
    2 pi / r_max <= |k| <= 2 pi / r_min, in shells |k| in [k0 q^j, k0 q^(j+1)) with q = 1.15.
    Returns dict with r (2 pi / shell-mean |k|, diameters), k, n_modes, S (n_samples, n_shells).
    """
    fields = _fields(fields)
    if not fields[0].periodic:
        raise InvalidInputError("method: expected 'block' for an open sample, got 'sk' (the structure factor needs a periodic cell)")
    r_min, r_max = _range(fields[0], r_min, r_max, "sk")
    box = fields[0].box
    kmax = 2 * math.pi / r_min
    Kx = int(math.floor(kmax * box[0] / (2 * math.pi)))
    Ky = int(math.floor(kmax * box[1] / (2 * math.pi)))
    nx = np.arange(-Kx, Kx + 1)
    ny = np.arange(0, Ky + 1)
    kx = 2 * math.pi * nx / box[0]
    ky = 2 * math.pi * ny / box[1]
    kk = np.hypot(kx[None, :], ky[:, None])
    half = (ny[:, None] > 0) | ((ny[:, None] == 0) & (nx[None, :] > 0))
    k_lo = 2 * math.pi / r_max
    use = half & (kk >= k_lo * (1 - 1e-9)) & (kk <= kmax * (1 + 1e-9))
    shell = np.floor(np.log(np.maximum(kk, 1e-300) / k_lo) / math.log(_SCALE_RATIO) + 1e-9).astype(np.int64)
    shell = np.where(use, shell, -1)
    nsh = int(shell.max()) + 1 if use.any() else 0
    flat = shell.ravel()
    sel = flat >= 0
    n_modes = np.bincount(flat[sel], minlength=nsh)
    kmean = np.bincount(flat[sel], weights=kk.ravel()[sel], minlength=nsh)
    S = np.zeros((len(fields), nsh))
    for s, fld in enumerate(fields):
        if not np.allclose(fld.box, box, rtol=0.05):
            raise InvalidInputError(f"samples: expected cells of one size (within 5%), got {tuple(fld.box)} and {tuple(box)}")
        w = fld.force - 1.0
        p = fld.points
        # rescale each sample's wavevectors to its own cell (same n, slightly different L)
        # sum_b w_b exp(i (kx x_b + ky y_b)) by separable real products (m, Ky+1)^T (m, 2Kx+1),
        # over chunks of bonds so that the work arrays stay near _SK_CHUNK_VALUES values each
        re = np.zeros((ny.size, nx.size))
        im = np.zeros((ny.size, nx.size))
        step = max(1, _SK_CHUNK_VALUES // max(nx.size, ny.size))
        for a in range(0, p.shape[0], step):
            ax = np.outer(p[a:a + step, 0], 2 * math.pi * nx / fld.box[0])
            ay = np.outer(p[a:a + step, 1], 2 * math.pi * ny / fld.box[1])
            cx, sx = np.cos(ax), np.sin(ax)
            cy = np.ascontiguousarray((np.cos(ay) * w[a:a + step, None]).T)
            sy = np.ascontiguousarray((np.sin(ay) * w[a:a + step, None]).T)
            re += cy @ cx - sy @ sx
            im += cy @ sx + sy @ cx
        power = (re * re + im * im).ravel() / fld.n_bonds
        S[s] = np.bincount(flat[sel], weights=power[sel], minlength=nsh)
    good = n_modes > 0
    S = S[:, good] / n_modes[good]
    k = kmean[good] / n_modes[good]
    return {"r": 2 * math.pi / k, "k": k, "n_modes": n_modes[good], "S": S, "r_min": r_min, "r_max": r_max}


# --- the fit ---------------------------------------------------------------------------------


@dataclass(frozen=True)
class CorrelationFit:
    """The decay exponent a of bond-force correlations, C(r) ~ r^(-a).

    a : best fit on the mean over samples; a_err = sqrt(a_stat^2 + a_sys^2); a_stat: jackknife
        over samples (nan for one sample); a_sys: largest shift when the range is narrowed by
        1.5x at either end (ranges a_sys_ranges)
    r_min, r_max : fitted scale range (mean grain diameters; block side l for 'block',
        r = 2 pi / k for 'sk')
    method : 'block' or 'sk'
    scales : per-scale table, a list of dicts (block: l, m, n_blocks, var, var_err, model;
        sk: r, k, n_modes, S, S_err, model)
    n_samples, n_bonds (mean per sample), box (cell or region extent), periodic, source
    verdict : the Weinrib-Halperin statement (weinrib_halperin); kind: 'short-range',
        'long-range-irrelevant', 'long-range-relevant', 'undecided'
    """

    a: float
    a_err: float
    a_stat: float
    a_sys: float
    r_min: float
    r_max: float
    method: str
    n_samples: int
    n_bonds: float
    box: tuple
    periodic: bool
    source: str
    scales: list
    verdict: str
    kind: str
    a_sys_ranges: list = field(default_factory=list)
    shuffled: bool = False

    def to_dict(self) -> dict:
        """Plain JSON-able dict (nan -> None)."""
        out = {}
        for k in self.__dataclass_fields__:
            out[k] = _plain(getattr(self, k))
        out["a_relevant"] = A_RELEVANT
        out["a_paper"] = A_PAPER
        out["nu_wh"] = _plain(2.0 / self.a) if self.kind == "long-range-relevant" else NU_PERC
        out["length_unit"] = "mean grain diameter"
        return out


def _plain(v):
    if isinstance(v, float) or isinstance(v, np.floating):
        return None if not math.isfinite(float(v)) else float(v)
    if isinstance(v, (np.integer,)):
        return int(v)
    if isinstance(v, np.ndarray):
        return [_plain(x) for x in v.tolist()]
    if isinstance(v, (list, tuple)):
        return [_plain(x) for x in v]
    if isinstance(v, dict):
        return {k: _plain(x) for k, x in v.items()}
    return v


def _fields(fields):
    if isinstance(fields, (ForceField, ContactNetwork)):
        fields = [fields]
    out = []
    for q, f in enumerate(fields):
        if isinstance(f, ContactNetwork):
            f = force_field(f)
        if not isinstance(f, ForceField):
            raise InvalidInputError(f"samples[{q}]: expected a ForceField or ContactNetwork, got {type(f).__name__}")
        out.append(f)
    if not out:
        raise InvalidInputError("samples: expected at least one sample, got none")
    if len({f.periodic for f in out}) > 1:
        raise InvalidInputError("samples: expected all periodic or all open samples, got a mix")
    return out


def _range(fld, r_min, r_max, method):
    """Validated (r_min, r_max) in diameters with the method's defaults."""
    r_min = DEFAULT_R_MIN if r_min is None else _check.real("r_min", r_min, low=0.0, low_open=True)
    L = float(np.min(fld.box))
    if r_max is None:
        if fld.periodic:
            r_max = L / 2.0 if method == "block" else L
        else:
            r_max = L / 2.0
    else:
        r_max = _check.real("r_max", r_max, low=0.0, low_open=True)
    if r_max <= r_min:
        raise InvalidInputError(f"r_max: expected a value > r_min = {r_min:g}, got {r_max:g}")
    return r_min, r_max


def default_method(periodic: bool) -> str:
    """'sk' on periodic cells (3x smaller jackknife errors than 'block' on the same synthetic
    fields, docs/correlations.md), 'block' on open samples."""
    return DEFAULT_METHOD if periodic else "block"


def decay_exponent(samples, method=None, r_min=None, r_max=None, shuffled_control=False, groups=None) -> CorrelationFit:
    """Fit the decay exponent a of C(r) ~ r^(-a) over independent samples.

    samples : ForceFields or ContactNetworks (with positions), independent of each other (the
        jackknife treats them so), all periodic (cells within 5% of one size) or all open
    method : 'sk' (structure factor, periodic only) or 'block' (block variances); None: 'sk'
        on periodic cells, 'block' on open samples (default_method)
    r_min, r_max : fit range in mean grain diameters (default r_min = 3; r_max = L/2 for block
        (2 x 2 blocks), L for sk (the smallest wavevector), half the region's smaller side open)

    groups : optional (n_samples,) ints: samples sharing a group (e.g. one Markov chain) are
        averaged into one independent unit before the jackknife; n_samples then counts units

    Needs at least 3 scales in the range (InvalidInputError names the range otherwise).
    """
    fields = _fields(samples)
    method = default_method(fields[0].periodic) if method is None else _check.choice("method", method, METHODS)
    if method == "block":
        data = block_variance(fields, r_min, r_max)
        scales, y_s = data["l"], data["var"]
        if fields[0].periodic:
            model = _Model("torus", scales, _torus_basis(data["m"]))
        else:
            model = _Model("open", scales, (data["n_blocks"],))
    else:
        data = structure_factor(fields, r_min, r_max)
        scales, y_s = data["r"], data["S"]
        model = _Model("sk", scales)
    r_min, r_max = data["r_min"], data["r_max"]
    if scales.size < 3:
        raise InvalidInputError(f"r_min, r_max: expected a range holding >= 3 scales, got {scales.size} in "
                                f"[{r_min:g}, {r_max:g}] diameters (cell {float(np.min(fields[0].box)):.3g})")
    if np.any(y_s <= 0):
        raise InvalidInputError("force: expected fluctuating forces, got a sample whose block variance is 0")
    if groups is not None:
        g = _check.array("groups", groups, np.int64, (len(fields),))
        units = np.unique(g)
        y_s = np.array([y_s[g == u].mean(axis=0) for u in units])
    n = y_s.shape[0]
    all_sel = np.ones(scales.size, dtype=bool)
    ybar = np.log(y_s.mean(axis=0))
    a = _fit_a(model, ybar, all_sel)
    # jackknife over samples
    if n >= 2:
        total = y_s.sum(axis=0)
        a_i = np.array([_fit_a(model, np.log((total - y_s[s]) / (n - 1)), all_sel) for s in range(n)])
        a_stat = float(math.sqrt((n - 1) / n * np.sum((a_i - a_i.mean()) ** 2)))
        y_err = np.sqrt((n - 1) / n * np.sum(((total[None, :] - y_s) / (n - 1) - y_s.mean(axis=0)) ** 2, axis=0))
    else:
        a_stat = math.nan
        y_err = np.full(scales.size, math.nan)
    # range sensitivity
    shifts, ranges = [], []
    for lo, hi in ((r_min * _RANGE_FACTOR, r_max), (r_min, r_max / _RANGE_FACTOR)):
        sel = (scales >= lo * (1 - 1e-9)) & (scales <= hi * (1 + 1e-9))
        if sel.sum() >= 3:
            a_alt = _fit_a(model, ybar, sel)
            shifts.append(abs(a_alt - a))
            ranges.append({"r_min": lo, "r_max": hi, "a": a_alt})
    a_sys = max(shifts) if shifts else math.nan
    a_err = math.hypot(a_stat, a_sys) if math.isfinite(a_stat) else (a_sys if n >= 2 else math.nan)
    if not math.isfinite(a_err):
        a_err = math.nan
    c = float(np.mean(ybar - model.log(a, all_sel)))
    fitted = np.exp(c + model.log(a, all_sel))
    rows = []
    mean = y_s.mean(axis=0)
    for q in range(scales.size):
        if method == "block":
            rows.append({"l": float(scales[q]), "m": int(data["m"][q]), "n_blocks": float(data["n_blocks"][q]),
                         "var": float(mean[q]), "var_err": float(y_err[q]), "model": float(fitted[q])})
        else:
            rows.append({"r": float(scales[q]), "k": float(data["k"][q]), "n_modes": int(data["n_modes"][q]),
                         "S": float(mean[q]), "S_err": float(y_err[q]), "model": float(fitted[q])})
    verdict, kind = _verdict(a, a_err)
    return CorrelationFit(
        a=a, a_err=a_err, a_stat=a_stat, a_sys=a_sys, r_min=float(r_min), r_max=float(r_max), method=method,
        n_samples=n, n_bonds=float(np.mean([f.n_bonds for f in fields])), box=tuple(float(x) for x in fields[0].box),
        periodic=fields[0].periodic, source=fields[0].source, scales=rows, verdict=verdict, kind=kind,
        a_sys_ranges=ranges, shuffled=bool(shuffled_control),
    )


# --- what it means ---------------------------------------------------------------------------


def _sigmas(a, a_err, ref):
    return (a - ref) / a_err if a_err > 0 else math.copysign(math.inf, a - ref)


def _verdict(a, a_err):
    """(statement, kind) of weinrib_halperin."""
    if not math.isfinite(a):
        return "no exponent: the fit failed", "undecided"
    if not (math.isfinite(a_err) and a_err >= 0):
        return (f"a = {a:.3f} with no error estimate (one sample: the jackknife needs >= 2 independent samples); "
                f"the data cannot decide the Weinrib-Halperin question", "undecided")
    s_paper = _sigmas(a, a_err, A_PAPER)
    s_short = _sigmas(a, a_err, A_SHORT)
    s_rel = _sigmas(a, a_err, A_RELEVANT)
    head = f"a = {a:.3f} +- {a_err:.3f}"
    tail = (f"a is {abs(s_paper):.1f} sigma {'above' if s_paper > 0 else 'below'} 1.25 (what nu = 1.6 would need) "
            f"and {abs(s_short):.1f} sigma {'above' if s_short > 0 else 'below'} 2 (short range)")
    if a >= A_SHORT or s_short >= -2.0:
        if s_rel >= 2.0:
            body = (f"short-range: a >= 2 within errors; correlations irrelevant (a > 3/2 by {s_rel:.1f} sigma): "
                    f"random-percolation class, nu = 4/3")
            return f"{head}: {body}; {tail}", "short-range"
        body = "consistent with short range (a >= 2 within errors) but also with a < 3/2: the data cannot decide"
        return f"{head}: {body}; {tail}", "undecided"
    if s_rel >= 2.0:
        body = (f"long-range correlations with 3/2 < a < 2: irrelevant by Weinrib-Halperin (a > 3/2 by {s_rel:.1f} "
                f"sigma): random-percolation class, nu = 4/3")
        return f"{head}: {body}; {tail}", "long-range-irrelevant"
    if s_rel <= -2.0:
        nu = 2.0 / a
        nu_err = 2.0 * a_err / (a * a)
        body = (f"long-range correlations with a < 3/2 (by {-s_rel:.1f} sigma): relevant by Weinrib-Halperin, "
                f"nu_WH = 2/a = {nu:.2f} +- {nu_err:.2f}")
        return f"{head}: {body}; {tail}", "long-range-relevant"
    body = f"a within 2 sigma of 3/2 ({s_rel:+.1f} sigma): the data cannot decide whether the correlations are relevant"
    return f"{head}: {body}; {tail}", "undecided"


def weinrib_halperin(a, a_err) -> str:
    """The plain-words implication of a +- a_err for the force-chain transition.

    nu_WH = 2/a if a < 3/2 (correlations relevant), else the random-percolation nu = 4/3; says
    how many sigma a is from 1.25 (the paper's nu = 1.6) and from 2 (short range), and that the
    data cannot decide when a is within 2 sigma of 3/2 or has no error.
    """
    a = _check.real("a", a)
    a_err = math.nan if a_err is None else float(a_err)
    if math.isfinite(a_err) and a_err < 0:
        raise InvalidInputError(f"a_err: expected a value >= 0, got {a_err!r}")
    return _verdict(a, a_err)[0]


# --- synthetic fields with a known exponent (validation) -------------------------------------


def gaussian_field(a, size, rng, grid=None):
    """A periodic Gaussian random field with spectrum |k|^(a-2) (k != 0), unit variance.

    size : cell side L (diameters); grid : cells per side (default L: one cell per diameter).
    The real-space correlation decays as r^(-a) for 0 < a < 2 (white noise at a = 2). Returns
    (grid, grid) float64; cell (iy, ix) covers [ix, ix+1) x [iy, iy+1) * L / grid.
    """
    a = _check.real("a", a, low=0.0, high=4.0)
    g = int(round(size)) if grid is None else _check.integer("grid", grid, minimum=4)
    rng = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
    kx = np.fft.fftfreq(g)
    ky = np.fft.rfftfreq(g)
    k = np.hypot(kx[:, None], ky[None, :])
    amp = np.zeros_like(k)
    amp[k > 0] = k[k > 0] ** (0.5 * (a - 2.0))
    noise = rng.standard_normal(k.shape) + 1j * rng.standard_normal(k.shape)
    phi = np.fft.irfft2(amp * noise, s=(g, g))
    phi -= phi.mean()
    return phi / phi.std()


def synthetic_field(a, size, rng, density=3.0, sigma=0.5, lattice=False, noise=0.0) -> ForceField:
    """Bond forces with a known decay exponent a on a periodic cell of side `size` diameters.

    forces = exp(sigma phi(x_b)) (* (1 + noise e_b), e_b i.i.d. U(-1, 1)) at `density` midpoints
    per unit area, placed at random (or on a square lattice of that density when lattice=True);
    phi = gaussian_field(a). exp(sigma phi) has correlations e^(sigma^2 C) - 1 ~ r^(-a) at large
    r, a = 2 gives short-range (white) forces.
    """
    rng = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
    L = float(size)
    phi = gaussian_field(a, L, rng)
    g = phi.shape[0]
    if lattice:
        s = int(round(L * math.sqrt(density)))
        x, y = np.meshgrid((np.arange(s) + 0.5) * L / s, (np.arange(s) + 0.5) * L / s)
        pts = np.column_stack([x.ravel(), y.ravel()])
    else:
        pts = rng.random((int(round(density * L * L)), 2)) * L
    ix = np.minimum((pts[:, 0] * g / L).astype(np.int64), g - 1)
    iy = np.minimum((pts[:, 1] * g / L).astype(np.int64), g - 1)
    f = np.exp(sigma * phi[iy, ix])
    if noise:
        f = f * (1.0 + noise * rng.uniform(-1.0, 1.0, f.size))
    return make_field(pts, f, box=L, source=f"synthetic:a={a:g}")


# --- inputs ------------------------------------------------------------------------------------

CSV_COLUMNS = ("x", "y", "force")


def read_csv_fields(path, box=None, diameter=1.0) -> list[ForceField]:
    """ForceFields from a CSV with header `x,y,force` (bond midpoints), optional `sample` column.

    One sample per distinct `sample` value (in order of first appearance), else one sample.
    box : periodic square cell side L (CSV units; points are wrapped into [0, L)), or None: an
    open sample in the bounding box of its points. diameter : the mean grain diameter in CSV
    units (scales are reported in diameters). One-line errors name the bad value and its line.
    """
    from .io.sweeps import _column, _rows

    diameter = _check.real("diameter", diameter, low=0.0, low_open=True)
    if box is not None:
        box = _check.real("box", box, low=0.0, low_open=True)
    path, header, rows = _rows(path, CSV_COLUMNS)
    if not rows:
        raise InvalidInputError(f"{path}: expected at least one bond midpoint, got none")
    cols = {c: _column(path, header, rows, c, "number") for c in CSV_COLUMNS}
    for c, v in cols.items():
        bad = np.flatnonzero(~np.isfinite(v) | ((v < 0) if c == "force" else False))
        if bad.size:
            want = "a finite number >= 0" if c == "force" else "a finite number"
            raise InvalidInputError(f"{path} line {rows[bad[0]][0]}: {c}: expected {want}, got {float(v[bad[0]])!r}")
    if "sample" in header:
        c = header.index("sample")
        labels = [row[c].strip() if c < len(row) else "" for _, row in rows]
        order = list(dict.fromkeys(labels))
    else:
        labels, order = None, [None]
    pts = np.column_stack([cols["x"], cols["y"]])
    out = []
    for lab in order:
        sel = np.ones(len(rows), bool) if lab is None else np.array([x == lab for x in labels])
        name = os.path.basename(path) + ("" if lab is None else f"#{lab}")
        if sel.sum() < 2:
            raise InvalidInputError(f"{path}: sample: expected >= 2 bonds per sample, got {int(sel.sum())} in sample {lab!r}")
        try:
            out.append(make_field(pts[sel], cols["force"][sel], box=box, unit=diameter, source=f"csv:{name}"))
        except InvalidInputError as exc:
            raise InvalidInputError(f"{path} sample {lab!r}: {exc}") from None
    return out


def read_hdf5_fields(path, set_=None) -> list[ForceField]:
    """ForceFields of the packings in a forcechains HDF5 file (`forcechains pack` output or an
    ensemble job file): /packings/<set>/<index>, contact networks by forcechains.contacts.

    A file with several packing sets needs `set_`; one without packings is refused.
    """
    from .contacts import find_contacts
    from .io import group_names, open_store, read_packings

    with open_store(path, "r") as f:
        sets = group_names(f, "packings") if "packings" in f else []
        if not sets:
            content = ", ".join(sorted(k for k in f.keys() if not k.startswith("_"))) or "nothing"
            raise InvalidInputError(f"{path}: expected packings (/packings/<set>), got a file holding {content} "
                                    f"(sweep and snooker tables keep no positions)")
        if set_ is None:
            if len(sets) > 1:
                raise InvalidInputError(f"set: expected one of {', '.join(sets)} for a file of {len(sets)} packing sets, got none")
            set_ = sets[0]
        elif set_ not in sets:
            raise InvalidInputError(f"set: expected one of {', '.join(sets)}, got {set_!r}")
        packings = [p for _, _, p in read_packings(f, set_)]
    return [force_field(find_contacts(p)) for p in packings]


def snooker_fields(n_rows, n_chains, n_samples, thin, burn_in, seed=0):
    """Samples of the snooker flat ensemble as open ForceFields inside the rack triangle.

    Chain c is seeded by SeedSequence(seed, spawn_key=(n_rows, c)) (forcechains.sources.snooker
    convention); per chain `burn_in` sweeps, then `n_samples` samples `thin` sweeps apart.
    Returns (fields, groups): groups = chain index, the independent unit of the jackknife.
    """
    from .sources.snooker import SnookerChain

    n_chains = _check.integer("chains", n_chains, minimum=1)
    n_samples = _check.integer("samples", n_samples, minimum=1)
    thin = _check.integer("thin", thin, minimum=1)
    burn_in = _check.integer("burn_in", burn_in, minimum=0)
    seed = _check.integer("seed", seed, minimum=0)
    n = _check.integer("rows", n_rows, minimum=4)
    region = snooker_region(n)
    fields, groups = [], []
    for c in range(n_chains):
        chain = SnookerChain(n, np.random.SeedSequence(seed, spawn_key=(n, c)))
        chain.sweep(burn_in)
        for _ in range(n_samples):
            chain.sweep(thin)
            fields.append(force_field(chain.network(), region=region))
            groups.append(c)
    return fields, np.array(groups, dtype=np.int64)


def is_hdf5(path) -> bool:
    from .io.sweeps import HDF5_MAGIC

    try:
        with open(path, "rb") as fh:
            return fh.read(8) == HDF5_MAGIC
    except OSError:
        return False
