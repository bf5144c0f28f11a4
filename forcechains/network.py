"""Force-network clusters at every threshold: ContactNetwork -> Sweep -> M2Table.

Units: thresholds f are in units of the sample's own mean normal force <F> (docs/science.md,
Force network and clusters); cluster sizes s are numbers of bonds; N is the sample's number of bonds.

At threshold f the bonds with F > f are kept; clusters are sets of kept bonds connected through
shared grains. The sweep adds bonds in order of decreasing force with union-find (Newman & Ziff,
PRE 64, 016706 (2001)); exactly tied forces enter as one step. After every step it records

- m2 = (sum over clusters except one largest of s^2) / N   (variant 'sum_excl_largest_over_N',
  the default, percolation's mean cluster size chi);
- m2_clusters = the same sum divided by the number of clusters minus one (variant
  'mean_s2_over_clusters', <s^2> over the clusters other than the largest; 0 with < 2 clusters);
- s_max, the number of clusters, and whether a cluster spans the sample.

Spanning: a periodic network with bond images (network.periodic and network.image) spans when a
cluster wraps the torus in any direction (each grain's image relative to its root is tracked); an
open network with network.boundary spans when one cluster touches left and right, or bottom and
top (the virtual-boundary-node construction, done with side bit masks so cluster sizes are not
altered). Otherwise f_span is nan. s_span is the largest cluster (bonds) once the first spanning
step is in (nan with f_span).
"""
from __future__ import annotations

import functools
from collections import namedtuple
from dataclasses import dataclass

import numpy as np

from . import _check
from ._network_kernels import (SPAN_NONE, SPAN_OPEN, SPAN_WRAP, PieceArrays, StepColumns, SweepBonds, _labels_kernel,
                               _order_from_keys_kernel, _sort_keys_kernel, _sweep_kernel)
from .errors import InvalidInputError
from .records import ContactNetwork, M2Table

VARIANTS = ("sum_excl_largest_over_N", "mean_s2_over_clusters")
FORCES = ("normal", "magnitude")

#: Default common threshold grid, in units of <F>: 0, 0.01, ..., 4 (401 points). m2 of force
#: networks and of percolation with U(0,1) forces is negligible above 4 <F>.
DEFAULT_F_GRID = np.linspace(0.0, 4.0, 401)


@dataclass(frozen=True, slots=True)
class Sweep:
    """Cluster statistics of one sample at each of its distinct thresholds.

    thresholds : (k,) float64 distinct forces / mean_force, decreasing; after step q the bonds
        with F >= thresholds[q] are present (so for thresholds[q+1] <= f < thresholds[q] the
        state kept at threshold f, bonds with F > f, is that of step q)
    m2 : (k,) float64 sum_{C != largest} s_C^2 / N
    m2_clusters : (k,) float64 sum_{C != largest} s_C^2 / (n_clusters - 1), 0 if < 2 clusters
    s_max, n_clusters : (k,) int64
    f_span : largest f at which a cluster spans or wraps, in units of <F> (nan if never or if
        the network carries no spanning information)
    s_span : bonds of the largest cluster in the state of the first spanning step (the bonds
        with F >= f_span <F> present), as a float; nan where f_span is nan
    n_bonds : N; mean_force : <F> in the source's force units (0 for an empty network)
    variant : the m2 definition that m2_on_grid and ensemble_table use for this sweep
    """

    thresholds: np.ndarray
    m2: np.ndarray
    m2_clusters: np.ndarray
    s_max: np.ndarray
    n_clusters: np.ndarray
    f_span: float
    n_bonds: int
    mean_force: float
    variant: str = "sum_excl_largest_over_N"
    s_span: float = float("nan")

    def observable(self) -> np.ndarray:
        """The per-threshold m2 of this sweep's variant."""
        return self.m2 if self.variant == VARIANTS[0] else self.m2_clusters


@dataclass(frozen=True, slots=True)
class GridSweep:
    """m2 of several samples read straight onto a common threshold grid (no per-step records).

    Row q of m2 equals m2_on_grid(sweep(sample q), f_grid) for the variant, bit for bit.

    f_grid : (k,) float64 non-decreasing thresholds in units of each sample's own <F>
    m2 : (n_samples, k) float64 the variant's m2 at each grid value (state with the bonds F > f)
    n_bonds : (n_samples,) int64 N; f_span : (n_samples,) float64 (nan: never spans)
    mean_force : (n_samples,) float64 <F> in the source's force units; variant : the m2 definition
    s_span : (n_samples,) float64 Sweep.s_span of each sample (nan: never spans)
    """

    f_grid: np.ndarray
    m2: np.ndarray
    n_bonds: np.ndarray
    f_span: np.ndarray
    mean_force: np.ndarray
    variant: str = "sum_excl_largest_over_N"
    s_span: np.ndarray | None = None


def _readonly(a):
    a = np.ascontiguousarray(a)
    a.setflags(write=False)
    return a


def _force_values(network, force):
    _check.choice("force", force, FORCES)
    if force == "normal":
        return network.force
    if network.tangential is None:
        raise InvalidInputError("force: expected 'normal' for a network without tangential forces, got 'magnitude'")
    return np.hypot(network.force, network.tangential)


def _span_mode(network):
    if network.periodic and network.image is not None:
        return SPAN_WRAP
    if not network.periodic and network.boundary is not None:
        return SPAN_OPEN
    return SPAN_NONE


def _force_order(forces):
    """Bond indices in order of non-increasing force, equal forces by index (the one sort of a
    sweep, all levels)."""
    bits = max(1, int(forces.shape[0] - 1).bit_length())
    keys = _sort_keys_kernel(forces, bits)
    keys.sort()
    return _order_from_keys_kernel(keys, forces, bits)


@functools.lru_cache(maxsize=16)
def _halve_order(levels):
    """Hierarchical index (_sweep_kernel's numbering) of every piece, in halve() order."""
    out = []
    for k in range(levels):
        nx = 2 ** ((k + 1) // 2)
        slot = np.empty(2 ** k, np.int64)
        for q in range(2 ** k):
            col = row = 0
            for j in range(1, k + 1):
                bit = (q >> (k - j)) & 1
                if j % 2:
                    col = 2 * col + bit
                else:
                    row = 2 * row + bit
            slot[row * nx + col] = q
        out.append(2 ** k - 1 + slot)
    out = np.concatenate(out)
    out.setflags(write=False)
    return out


#: What _run_levels returns: the step columns (StepColumns) and the per-piece arrays (PieceArrays).
LevelSweeps = namedtuple("LevelSweeps", StepColumns._fields + PieceArrays._fields)


def _run_levels(network, forces, order, hid, masks, depth, levels, mode0, grid=None):
    """Sweep every piece of every level in one pass over the sorted bonds (_sweep_kernel).

    forces : (m,) the swept force of each bond; order : from _force_order (one sort serves
    every level); hid, masks, depth : grains' finest pieces, packed side masks and bonds' finest
    levels (subsystems._level_arrays or _one_level); mode0 : span mode of level 0; grid : (G,)
    non-decreasing thresholds for m2 on a grid instead of per-step outputs, or None. Returns
    LevelSweeps, pieces in halve() order; raises for a piece with bonds but zero mean force.
    """
    wrap = mode0 == SPAN_WRAP
    image = network.image if wrap else np.zeros((0, 2), np.int64)
    # the step outputs in one block (rows: thresholds, m2, m2c, s_max, n_clusters), sized for
    # every bond in every level: one large allocation is faulted in far faster than five
    block = np.empty((5, 0 if grid is not None else order.shape[0] * levels))
    grid = np.zeros(0) if grid is None else grid
    steps = StepColumns(block[0], block[1], block[2], block[3].view(np.int64), block[4].view(np.int64))
    bonds = SweepBonds(network.i, network.j, forces, image, depth)
    pieces = _sweep_kernel(order, bonds, hid, masks, levels, wrap, grid, steps)
    if levels > 1:
        slot = _halve_order(levels)
        pieces = PieceArrays(*(a[slot] for a in pieces))
    if np.any((pieces.n_bonds > 0) & (pieces.mean_force <= 0.0)):
        raise InvalidInputError("force: expected a positive mean force per sample, got all forces 0")
    return LevelSweeps(*steps, *pieces)


def _f_span(span, mean, n):
    return float(span / mean) if n and not np.isnan(span) else float("nan")


def _s_span(size, n):
    return float(size) if n else float("nan")


def _sweeps_from(out, n_pieces, variant):
    """Per level, the list of Sweep records of _run_levels' per-step outputs (views, read-only)."""
    thresholds, m2, m2c, smax, ncl = out.thresholds, out.m2, out.m2_clusters, out.s_max, out.n_clusters
    start, n_steps, mean, nb, span = out.start, out.n_steps, out.mean_force, out.n_bonds, out.span_force
    size = out.span_size
    for a in (thresholds, m2, m2c, smax, ncl):
        a.setflags(write=False)
    levels, p = [], 0
    for count in n_pieces:
        level = []
        for _ in range(count):
            lo, hi = start[p], start[p] + n_steps[p]
            n = int(nb[p])
            level.append(Sweep(thresholds=thresholds[lo:hi], m2=m2[lo:hi], m2_clusters=m2c[lo:hi], s_max=smax[lo:hi],
                               n_clusters=ncl[lo:hi], f_span=_f_span(span[p], mean[p], n), n_bonds=n,
                               mean_force=float(mean[p]), variant=variant, s_span=_s_span(size[p], n)))
            p += 1
        levels.append(level)
    return levels


def _grids_from(out, n_pieces, f_grid, variant):
    """Per level, the GridSweep of _run_levels' grid outputs."""
    mean, nb, span = out.mean_force, out.n_bonds, out.span_force
    values = out.m2_grid if variant == VARIANTS[0] else out.m2_clusters_grid
    f_span = np.array([_f_span(span[p], mean[p], int(nb[p])) for p in range(nb.shape[0])])
    s_span = np.array([_s_span(out.span_size[p], int(nb[p])) for p in range(nb.shape[0])])
    f_grid = _readonly(f_grid)
    levels, lo = [], 0
    for count in n_pieces:
        hi = lo + count
        levels.append(GridSweep(f_grid=f_grid, m2=_readonly(values[lo:hi]), n_bonds=_readonly(nb[lo:hi]),
                                f_span=_readonly(f_span[lo:hi]), mean_force=_readonly(mean[lo:hi]), variant=variant,
                                s_span=_readonly(s_span[lo:hi])))
        lo = hi
    return levels


def _grid_arg(f_grid):
    f = DEFAULT_F_GRID if f_grid is None else _check.array("f_grid", f_grid, np.float64, (None,))
    if np.any(np.diff(f) < 0):
        raise InvalidInputError(f"f_grid: expected non-decreasing thresholds, got {f.tolist()[:6]}")
    return np.ascontiguousarray(f)


def _one_level(network):
    """hid, masks, depth and span mode of the whole network as the single level 0."""
    mode = _span_mode(network)
    masks = network.boundary.astype(np.int64) & 15 if mode == SPAN_OPEN else np.zeros(network.n_nodes, np.int64)
    return np.zeros(network.n_nodes, np.int64), masks, np.zeros(network.n_contacts, np.int64), mode


def sweep_on_grid(network: ContactNetwork, f_grid=None, *, variant: str = "sum_excl_largest_over_N",
                  force: str = "normal") -> GridSweep:
    """m2_on_grid(sweep(network), f_grid) without the per-step records (one-row GridSweep).

    f_grid : (k,) non-decreasing thresholds in units of <F>; default DEFAULT_F_GRID. The other
    arguments are those of sweep; f_span, s_span and N come along.
    """
    if not isinstance(network, ContactNetwork):
        raise InvalidInputError(f"network: expected a ContactNetwork, got {type(network).__name__}")
    _check.choice("variant", variant, VARIANTS)
    grid = _grid_arg(f_grid)
    hid, masks, depth, mode = _one_level(network)
    forces = _force_values(network, force)
    out = _run_levels(network, forces, _force_order(forces), hid, masks, depth, 1, mode, grid=grid)
    return _grids_from(out, (1,), grid, variant)[0]


def _sweep_one(network, forces, order, variant):
    """The Sweep of the whole network (level 0 alone)."""
    hid, masks, depth, mode = _one_level(network)
    out = _run_levels(network, forces, order, hid, masks, depth, 1, mode)
    return _sweeps_from(out, (1,), variant)[0][0]


def sweep(network: ContactNetwork, *, variant: str = "sum_excl_largest_over_N", force: str = "normal") -> Sweep:
    """Cluster statistics of `network` at every distinct threshold, exactly.

    Parameters
    ----------
    network : ContactNetwork
    variant : 'sum_excl_largest_over_N' (default) or 'mean_s2_over_clusters'; both are always
        computed, the variant says which one m2_on_grid / ensemble_table use
    force : 'normal' (default) or 'magnitude' (|F| = sqrt(F_n^2 + F_t^2), frictional networks;
        thresholds then in units of the mean |F|)

    Returns
    -------
    Sweep

    Examples
    --------
    >>> import numpy as np
    >>> from forcechains.records import ContactNetwork
    >>> net = ContactNetwork(4, np.array([0, 1, 2]), np.array([1, 2, 3]), np.array([3.0, 1.0, 2.0]))
    >>> s = sweep(net)
    >>> s.thresholds.tolist(), s.s_max.tolist(), s.m2.tolist()
    ([1.5, 1.0, 0.5], [1, 1, 3], [0.0, 0.3333333333333333, 0.0])
    """
    if not isinstance(network, ContactNetwork):
        raise InvalidInputError(f"network: expected a ContactNetwork, got {type(network).__name__}")
    _check.choice("variant", variant, VARIANTS)
    forces = _force_values(network, force)
    return _sweep_one(network, forces, _force_order(forces), variant)


def m2_on_grid(sweep: Sweep, f_grid) -> np.ndarray:
    """m2 of one sample on a threshold grid (a step function), shape (len(f_grid),).

    At grid value f the kept bonds are those with F > f, i.e. the state of the last step whose
    threshold is strictly above f; m2 = 0 for f at or above the largest force.
    """
    if not isinstance(sweep, Sweep):
        raise InvalidInputError(f"sweep: expected a Sweep, got {type(sweep).__name__}")
    grid = _check.array("f_grid", f_grid, np.float64, (None,))
    values = sweep.observable()
    # thresholds decrease; number of thresholds > f = index into the steps
    n_above = np.searchsorted(-sweep.thresholds, -grid, side="left")
    out = np.zeros(grid.shape[0])
    ok = n_above > 0
    out[ok] = values[n_above[ok] - 1]
    return out


def ensemble_table(
    sweeps_per_size,
    f_grid=None,
    groups=None,
    set_name: str = "default",
    variant: str | None = None,
    aspect=None,
    periodic=None,
) -> M2Table:
    """Ensemble mean of m2 per size on a common grid, with standard errors: an M2Table.

    Parameters
    ----------
    sweeps_per_size : list (one entry per size) of lists of Sweep
    f_grid : (k,) increasing thresholds in units of <F>; default DEFAULT_F_GRID (0 ... 4, 401)
    groups : list (per size) of (n_samples,) int ids of the independent unit (packing, chain)
        each sample comes from; default: every sample its own unit
    set_name : the parameter set
    variant : m2 definition; default the variant of the sweeps (they must agree)
    aspect, periodic : per size the samples' long / short side ratio and periodic flag
        (M2Table.aspect, M2Table.periodic), or None (unknown)

    Notes
    -----
    Sizes are the mean number of bonds N of each size's samples; sizes are reordered to be
    increasing. The standard error is that of the mean over independent units (the mean of each
    unit's samples, then std / sqrt(n_units)), so correlated pieces of one packing are not
    counted as independent. With a single unit the error is undefined and is stored as 0.
    """
    f = DEFAULT_F_GRID if f_grid is None else _check.array("f_grid", f_grid, np.float64, (None,))
    if not isinstance(sweeps_per_size, (list, tuple)) or not sweeps_per_size:
        raise InvalidInputError("sweeps_per_size: expected a non-empty list of lists of Sweep, got " + repr(type(sweeps_per_size).__name__))
    variants = set()
    for q, level in enumerate(sweeps_per_size):
        if not isinstance(level, (list, tuple)) or not level or not all(isinstance(s, Sweep) for s in level):
            raise InvalidInputError(f"sweeps_per_size[{q}]: expected a non-empty list of Sweep, got {level!r:.60}")
        variants.update(s.variant for s in level)
    if variant is None:
        if len(variants) != 1:
            raise InvalidInputError(f"variant: expected sweeps of one variant, got {sorted(variants)}")
        variant = variants.pop()
    _check.choice("variant", variant, VARIANTS)
    grids = [np.array([m2_on_grid(_with_variant(s, variant), f) for s in level]) for level in sweeps_per_size]
    n_bonds = [np.array([s.n_bonds for s in level]) for level in sweeps_per_size]
    f_span = [np.array([s.f_span for s in level]) for level in sweeps_per_size]
    s_span = [np.array([s.s_span for s in level]) for level in sweeps_per_size]
    return table_from_grids(grids, n_bonds, f, groups=groups, f_span=f_span, set_name=set_name, variant=variant,
                            aspect=aspect, periodic=periodic, s_span=s_span)


def table_from_grids(m2_per_size, n_bonds_per_size, f_grid, groups=None, f_span=None, set_name="default",
                     variant="sum_excl_largest_over_N", aspect=None, periodic=None, s_span=None) -> M2Table:
    """The M2Table of per-sample m2 already on a common grid (see ensemble_table for the rules).

    m2_per_size : per size a (n_samples, k) array; n_bonds_per_size : per size (n_samples,) N;
    f_span : per size (n_samples,) spanning thresholds or None (nan: never spans); s_span : per
    size (n_samples,) largest clusters at spanning (Sweep.s_span) or None, or None for a table
    without them; aspect, periodic : per size a
    float and a bool (M2Table.aspect, M2Table.periodic) or None. Lets a caller drop each Sweep
    as soon as it is on the grid (large ensembles), or combine chunks computed elsewhere.
    """
    f = _check.array("f_grid", f_grid, np.float64, (None,))
    n_sizes = len(m2_per_size)
    if n_sizes == 0 or len(n_bonds_per_size) != n_sizes:
        raise InvalidInputError(f"n_bonds_per_size: expected one array per size ({n_sizes}), got {len(n_bonds_per_size)}")
    if groups is None:
        groups = [None] * n_sizes
    if f_span is None:
        f_span = [None] * n_sizes
    shapes = {}
    for name, value in (("aspect", aspect), ("periodic", periodic)):
        if value is not None:
            value = np.asarray(value)
            if value.shape != (n_sizes,):
                raise InvalidInputError(f"{name}: expected one value per size ({n_sizes}), got shape {value.shape}")
            shapes[name] = value
    has_s_span = s_span is not None
    if s_span is None:
        s_span = [None] * n_sizes
    for name, value in (("groups", groups), ("f_span", f_span), ("s_span", s_span)):
        if len(value) != n_sizes:
            raise InvalidInputError(f"{name}: expected one array per size ({n_sizes}), got {len(value)}")
    rows = []
    for q in range(n_sizes):
        samples = _check.array(f"m2_per_size[{q}]", m2_per_size[q], np.float64, (None, f.shape[0]))
        n = samples.shape[0]
        if n == 0:
            raise InvalidInputError(f"m2_per_size[{q}]: expected at least one sample, got 0")
        nb = _check.array(f"n_bonds_per_size[{q}]", n_bonds_per_size[q], np.float64, (n,))
        g = np.arange(n) if groups[q] is None else _check.array(f"groups[{q}]", groups[q], np.int64, (n,))
        span = np.full(n, np.nan) if f_span[q] is None else _check.array(f"f_span[{q}]", f_span[q], np.float64, (n,), finite=False)
        size = np.full(n, np.nan) if s_span[q] is None else _check.array(f"s_span[{q}]", s_span[q], np.float64, (n,), finite=False)
        units, inverse = np.unique(g, return_inverse=True)
        unit_means = np.zeros((units.shape[0], f.shape[0]))
        np.add.at(unit_means, inverse, samples)
        unit_means /= np.bincount(inverse)[:, None]
        if units.shape[0] > 1:
            err = unit_means.std(axis=0, ddof=1) / np.sqrt(units.shape[0])
        else:
            err = np.zeros(f.shape[0])
        rows.append((float(nb.mean()), samples.mean(axis=0), err, samples, g, span, q, size))
    rows.sort(key=lambda r: r[0])
    sizes = np.array([r[0] for r in rows])
    if np.any(np.diff(sizes) <= 0):
        raise InvalidInputError(f"sizes: expected distinct mean N per size, got {sizes.tolist()}")
    fields = dict(
        f=f,
        sizes=sizes,
        m2=np.array([r[1] for r in rows]).reshape(n_sizes, f.shape[0]),
        m2_err=np.array([r[2] for r in rows]).reshape(n_sizes, f.shape[0]),
        samples=tuple(r[3] for r in rows),
        groups=tuple(r[4] for r in rows),
        set_name=set_name,
        variant=variant,
        **{name: value[[r[6] for r in rows]] for name, value in shapes.items()},
    )
    return M2Table(f_span=tuple(r[5] for r in rows), s_span=tuple(r[7] for r in rows) if has_s_span else None, **fields)


def _with_variant(s, variant):
    if s.variant == variant:
        return s
    from dataclasses import replace

    return replace(s, variant=variant)


class LabelIndex:
    """Cluster labels of one network at any threshold, cheaply (the app's live slider).

    The force order and the sweep are computed once; `labels(f)` re-runs union-find over the
    bonds kept at f only (no sort), and `summary(f)` reads the sweep, so both agree exactly with
    sweep(network). Thresholds f in units of the network's mean normal force.
    """

    def __init__(self, network: ContactNetwork, *, force: str = "normal"):
        if not isinstance(network, ContactNetwork):
            raise InvalidInputError(f"network: expected a ContactNetwork, got {type(network).__name__}")
        self.network = network
        forces = _force_values(network, force)
        self._order = _force_order(forces)
        self.sweep = _sweep_one(network, forces, self._order, VARIANTS[0])
        mean = self.sweep.mean_force
        # forces in units of <F>, decreasing along the order (the same division as the sweep)
        self._sorted_f = forces[self._order] / mean if network.n_contacts else np.empty(0)

    def n_kept(self, f) -> int:
        """Number of bonds with F > f (f in units of <F>)."""
        f = _check.real("f", f)
        return int(np.searchsorted(-self._sorted_f, -f, side="left"))

    def labels(self, f) -> np.ndarray:
        """(m,) int64 cluster id of each bond at threshold f; -1 for bonds with F <= f.

        Ids are 0 for the largest cluster, then by decreasing size (ties: the cluster holding
        the stronger bond first).
        """
        k = self.n_kept(f)
        net = self.network
        labels, sizes = _labels_kernel(self._order, k, net.i, net.j, net.n_nodes)
        if sizes.shape[0] > 1:
            rank = np.empty(sizes.shape[0], np.int64)
            rank[np.argsort(-sizes, kind="stable")] = np.arange(sizes.shape[0])
            kept = labels >= 0
            labels[kept] = rank[labels[kept]]
        return labels

    def summary(self, f) -> dict:
        """n_clusters, s_max, m2, m2_clusters and spans at threshold f (from the sweep)."""
        s = self.sweep
        f = _check.real("f", f)
        q = int(np.searchsorted(-s.thresholds, -f, side="left"))
        if q == 0:
            return {"n_clusters": 0, "s_max": 0, "m2": 0.0, "m2_clusters": 0.0, "spans": False, "n_kept": 0}
        step = q - 1
        return {
            "n_clusters": int(s.n_clusters[step]),
            "s_max": int(s.s_max[step]),
            "m2": float(s.m2[step]),
            "m2_clusters": float(s.m2_clusters[step]),
            "spans": bool(not np.isnan(s.f_span) and s.thresholds[step] <= s.f_span),
            "n_kept": self.n_kept(f),
        }


def force_histogram(networks, bins=100, *, component: str = "normal", f_max=None):
    """P(F / <F>) pooled over networks, each scaled by its own mean normal force.

    Parameters
    ----------
    networks : ContactNetwork or list of them
    bins : number of bins on [0, f_max] or (b+1,) increasing edges in units of <F>
    component : 'normal', 'tangential' (|F_t| / <F_n>) or 'magnitude' (|F| / <F_n>)
    f_max : upper edge when bins is an int; default the largest value found

    Returns
    -------
    edges : (b+1,) float64; density : (b,) float64 = counts / (total count * bin width), so
        values outside the edges are not renormalised away.
    """
    if isinstance(networks, ContactNetwork):
        networks = [networks]
    _check.choice("component", component, ("normal", "tangential", "magnitude"))
    values = []
    for q, net in enumerate(networks):
        if not isinstance(net, ContactNetwork):
            raise InvalidInputError(f"networks[{q}]: expected a ContactNetwork, got {type(net).__name__}")
        if net.n_contacts == 0:
            continue
        mean = net.force.mean()
        if mean <= 0:
            raise InvalidInputError(f"networks[{q}]: expected a positive mean force, got {mean}")
        if component == "normal":
            v = net.force
        else:
            if net.tangential is None:
                raise InvalidInputError(f"component: expected 'normal' for networks without tangential forces, got {component!r}")
            v = net.tangential if component == "tangential" else np.hypot(net.force, net.tangential)
        values.append(v / mean)
    values = np.concatenate(values) if values else np.empty(0)
    if isinstance(bins, (int, np.integer)) and not isinstance(bins, bool):
        nb = _check.integer("bins", int(bins), minimum=1)
        top = _check.real("f_max", f_max, 0.0, low_open=True) if f_max is not None else (float(values.max()) if values.size and values.max() > 0 else 1.0)
        edges = np.linspace(0.0, top, nb + 1)
    else:
        edges = _check.array("bins", bins, np.float64, (None,))
        if edges.shape[0] < 2 or np.any(np.diff(edges) <= 0):
            raise InvalidInputError("bins: expected an int or at least two increasing edges, got " + str(edges.tolist()[:5]))
    counts, _ = np.histogram(values, bins=edges)
    total = max(values.size, 1)
    return edges, counts / (total * np.diff(edges))
