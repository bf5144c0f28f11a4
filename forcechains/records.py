"""Frozen records passed between stages: Packing -> ContactNetwork.

Units (docs/science.md, Packings): lengths in the mean radius R; forces in E'R^2 (Hertz) or kR
(harmonic); pressure p = p_2D / (2R) in E' (Hertz) or p_2D / k (harmonic), where
p_2D = (1 / 2A) sum_c F_c l_c is the virial pressure of the periodic cell.
Arrays are owned, read-only, C-contiguous float64 / int64 and validated once.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from . import _check
from .errors import InvalidInputError

FORCE_LAWS = ("hertz", "harmonic", "hertz-mindlin")


@dataclass(frozen=True, slots=True)
class Packing:
    """Disks in a periodic square cell of side `box_length`.

    positions : (n, 2) float64, wrapped into [0, box_length)
    radii : (n,) float64
    law : force law, one of FORCE_LAWS
    params : the parameters it was made with (target pressure, polydispersity, seed, ...)
    info : convergence figures (iterations, residual, pressure error, wall_s, ...)
    spring_pairs : (m, 2) int64 contacts (i, j) carrying a tangential (Mindlin) force, or None
    spring_forces : (m, 2) float64 tangential force on i from j at those contacts, or None;
        frictional packings need them because F_t is history dependent, not a function of positions
    """

    positions: np.ndarray
    radii: np.ndarray
    box_length: float
    law: str
    params: dict = field(default_factory=dict)
    info: dict = field(default_factory=dict)
    spring_pairs: np.ndarray | None = None
    spring_forces: np.ndarray | None = None

    def __post_init__(self):
        pos = _check.array("positions", self.positions, np.float64, (None, 2))
        n = pos.shape[0]
        object.__setattr__(self, "positions", pos)
        object.__setattr__(self, "radii", _check.array("radii", self.radii, np.float64, (n,)))
        object.__setattr__(self, "box_length", _check.real("box_length", self.box_length, 0.0, low_open=True))
        _check.choice("law", self.law, FORCE_LAWS)
        if np.any(self.radii <= 0):
            raise InvalidInputError("radii: expected positive values, got a radius <= 0")
        if (self.spring_pairs is None) != (self.spring_forces is None):
            raise InvalidInputError("spring_pairs, spring_forces: expected both or neither, got one")
        if self.spring_pairs is not None:
            pairs = _check.array("spring_pairs", self.spring_pairs, np.int64, (None, 2))
            object.__setattr__(self, "spring_pairs", pairs)
            object.__setattr__(
                self, "spring_forces", _check.array("spring_forces", self.spring_forces, np.float64, (pairs.shape[0], 2))
            )

    @property
    def n_particles(self) -> int:
        return self.positions.shape[0]


@dataclass(frozen=True, slots=True)
class ContactNetwork:
    """Bonds (i, j, force) between `n_nodes` grains: what every force source produces.

    i, j : (m,) int64 grain indices in [0, n_nodes)
    force : (m,) float64 normal force magnitude, >= 0 (units of the source; the sweep rescales
        by the sample's own mean)
    tangential : (m,) float64 tangential force magnitude, or None (frictionless sources)
    sliding : (m,) bool, True where a frictional contact sits at its Coulomb cap
        (|F_t| >= mu F_n to 1e-9 relative), or None (frictionless sources)
    branch : (m, 2) float64 vector from i to j's nearest image, or None
    image : (m, 2) int64 periodic image of j seen from i (branch = x_j + image * box - x_i),
        or None; used to detect wrapping clusters on a torus
    positions : (n_nodes, 2) float64 or None; radii : (n_nodes,) float64 or None
    box : (2,) float64 cell or piece extent (lx, ly), or None
    origin : (2,) float64 lower-left corner of the piece (open samples), or None
    periodic : True for a periodic full cell, False for an open sample
    boundary : (n_nodes,) int64 bit mask of the sides a grain touches in an open sample
        (1 left, 2 right, 4 bottom, 8 top), or None
    rattler : (n_nodes,) bool, or None
    source : what produced it ("packing", "snooker", "qmodel", "percolation", "csv", ...)
    """

    n_nodes: int
    i: np.ndarray
    j: np.ndarray
    force: np.ndarray
    tangential: np.ndarray | None = None
    sliding: np.ndarray | None = None
    branch: np.ndarray | None = None
    image: np.ndarray | None = None
    positions: np.ndarray | None = None
    radii: np.ndarray | None = None
    box: np.ndarray | None = None
    origin: np.ndarray | None = None
    periodic: bool = False
    boundary: np.ndarray | None = None
    rattler: np.ndarray | None = None
    source: str = "unknown"

    def __post_init__(self):
        n = _check.integer("n_nodes", self.n_nodes, minimum=0)
        i = _check.array("i", self.i, np.int64, (None,))
        m = i.shape[0]
        j = _check.array("j", self.j, np.int64, (m,))
        force = _check.array("force", self.force, np.float64, (m,))
        if m and (i.min() < 0 or j.min() < 0 or i.max() >= n or j.max() >= n):
            bad = int(np.concatenate([i, j])[np.argmax((np.concatenate([i, j]) < 0) | (np.concatenate([i, j]) >= n))])
            raise InvalidInputError(f"i, j: expected grain indices in [0, {n}), got {bad}")
        if m and force.min() < 0:
            raise InvalidInputError(f"force: expected values >= 0, got {force.min()!r}")
        set_ = lambda k, v: object.__setattr__(self, k, v)  # noqa: E731
        set_("n_nodes", n)
        set_("i", i)
        set_("j", j)
        set_("force", force)
        optional = {
            "tangential": (np.float64, (m,)),
            "sliding": (np.bool_, (m,)),
            "branch": (np.float64, (m, 2)),
            "image": (np.int64, (m, 2)),
            "positions": (np.float64, (n, 2)),
            "radii": (np.float64, (n,)),
            "box": (np.float64, (2,)),
            "origin": (np.float64, (2,)),
            "boundary": (np.int64, (n,)),
            "rattler": (np.bool_, (n,)),
        }
        for name, (dtype, shape) in optional.items():
            value = getattr(self, name)
            if value is not None:
                set_(name, _check.array(name, value, dtype, shape))
        set_("periodic", bool(self.periodic))

    @property
    def n_contacts(self) -> int:
        """N of the paper: the number of bonds."""
        return self.i.shape[0]


@dataclass(frozen=True, slots=True)
class M2Table:
    """m2(f, N) of one parameter set at several sizes on a common threshold grid.

    The interface between the sweep (network.py) and the collapse (scaling.py).
    f : (k,) float64 thresholds in units of the sample's own mean normal force, increasing
    sizes : (s,) float64 N per size = mean number of bonds of that size's samples, increasing
    m2, m2_err : (s, k) float64 ensemble mean of m2 and its standard error
    samples : per size a (n_samples, k) float64 array of per-sample m2, or None (a table read
        from CSV carries only means and errors)
    groups : per size a (n_samples,) int64 id of the independent unit a sample comes from
        (the packing or chain; subsystem pieces of one packing share it) for the bootstrap,
        or None
    f_span : per size a (n_samples,) float64 spanning threshold per sample (NaN: never spans), or None
    set_name : the parameter set, e.g. 'hertz_p1e-03_d0.20_n10000'
    variant : 'sum_excl_largest_over_N' (default) or 'mean_s2_over_clusters' (docs/science.md,
        Force network and clusters)
    aspect : (s,) float64 long side / short side (>= 1) of each size's samples, or None (unknown)
    periodic : (s,) bool, True where a size's samples are periodic (torus), or None (unknown)
    s_span : per size a (n_samples,) float64 number of bonds of the largest cluster at each
        sample's spanning threshold (NaN: never spans), or None

    Each shape and boundary has its own scaling function: families() splits the sizes by them.
    """

    f: np.ndarray
    sizes: np.ndarray
    m2: np.ndarray
    m2_err: np.ndarray
    samples: tuple | None = None
    groups: tuple | None = None
    f_span: tuple | None = None
    set_name: str = "default"
    variant: str = "sum_excl_largest_over_N"
    aspect: np.ndarray | None = None
    periodic: np.ndarray | None = None
    s_span: tuple | None = None

    def __post_init__(self):
        f = _check.array("f", self.f, np.float64, (None,))
        sizes = _check.array("sizes", self.sizes, np.float64, (None,))
        s, k = sizes.shape[0], f.shape[0]
        if k and np.any(np.diff(f) <= 0):
            raise InvalidInputError("f: expected strictly increasing thresholds, got a non-increasing grid")
        if s and np.any(np.diff(sizes) <= 0):
            raise InvalidInputError("sizes: expected strictly increasing sizes, got " + str(sizes.tolist()))
        object.__setattr__(self, "f", f)
        object.__setattr__(self, "sizes", sizes)
        object.__setattr__(self, "m2", _check.array("m2", self.m2, np.float64, (s, k)))
        object.__setattr__(self, "m2_err", _check.array("m2_err", self.m2_err, np.float64, (s, k)))
        for name in ("samples", "groups", "f_span", "s_span"):
            value = getattr(self, name)
            if value is None:
                continue
            if len(value) != s:
                raise InvalidInputError(f"{name}: expected one array per size ({s}), got {len(value)}")
            dtype = np.int64 if name == "groups" else np.float64
            shape = (None, k) if name == "samples" else (None,)
            # f_span and s_span are NaN for a sample that never spans.
            finite = name not in ("f_span", "s_span")
            object.__setattr__(
                self, name, tuple(_check.array(f"{name}[{q}]", a, dtype, shape, finite=finite) for q, a in enumerate(value))
            )
        _check.choice("variant", self.variant, ("sum_excl_largest_over_N", "mean_s2_over_clusters"))
        if self.aspect is not None:
            aspect = _check.array("aspect", self.aspect, np.float64, (s,))
            if np.any(aspect < 1.0):
                raise InvalidInputError(f"aspect: expected long side / short side >= 1, got {float(aspect[aspect < 1.0][0])!r}")
            object.__setattr__(self, "aspect", aspect)
        if self.periodic is not None:
            periodic = np.asarray(self.periodic)
            flags = periodic.ravel().tolist()
            bad = [v for v in flags if v not in (0, 1)] if periodic.dtype.kind in "biu" else flags
            if bad:
                raise InvalidInputError(f"periodic: expected True or False per size, got {bad[0]!r}")
            object.__setattr__(self, "periodic", _check.array("periodic", periodic, np.bool_, (s,)))

    def families(self) -> list[tuple[tuple, np.ndarray]]:
        """The shape families, in order of first appearance: [((aspect, periodic), sizes)].

        The key holds the aspect rounded to 2 decimals and the periodic flag (None where
        unknown); sizes are the int64 indices of the family's sizes, increasing. A table without
        shape information is the one family (None, None).
        """
        s = self.sizes.shape[0]
        aspect = [None] * s if self.aspect is None else [round(float(a), 2) for a in self.aspect]
        periodic = [None] * s if self.periodic is None else [bool(p) for p in self.periodic]
        members = {}
        for q, key in enumerate(zip(aspect, periodic)):
            members.setdefault(key, []).append(q)
        return [(key, np.array(qs, np.int64)) for key, qs in members.items()]


def family_label(key) -> str:
    """A readable name of an M2Table.families() key: 'periodic 1:1', 'open 2:1', 'unknown shape'."""
    aspect, periodic = key
    boundary = {True: "periodic", False: "open", None: None}[periodic]
    ratio = None if aspect is None else f"{aspect:g}:1"
    if ratio is None and boundary is None:
        return "unknown shape"
    if ratio is None:
        return f"{boundary}, aspect unknown"
    return ratio + ", boundary unknown" if boundary is None else f"{boundary} {ratio}"


def box_aspect(box) -> float:
    """Long side / short side of a sample box (lx, ly) with positive sides (M2Table.aspect)."""
    lx, ly = (float(v) for v in box)
    if not (lx > 0 and ly > 0 and np.isfinite(lx) and np.isfinite(ly)):
        raise InvalidInputError(f"box: expected two positive finite side lengths, got {[lx, ly]}")
    return max(lx, ly) / min(lx, ly)
