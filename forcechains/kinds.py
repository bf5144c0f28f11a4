"""The task kinds of an ensemble job, each declared once: one `Kind` per force source.

A declaration holds everything kind-specific: the spec keys with their defaults and checks, the
default set name, the m2 table and system size of a set, the rough cost of a task, the shape of
its samples, what it imports, how it runs and its warm-up task. forcechains.spec, .tasks,
.warmup and .io.tasks read kinds only from `KINDS`, so a new force source is one more `Kind`
(plus its source module). Source modules are imported lazily, when a task of the kind runs or
is checked, so the core never imports what a job does not use.
"""
from __future__ import annotations

import importlib
from dataclasses import dataclass
from typing import Callable

import numpy as np

from .errors import InvalidInputError
from .records import FORCE_LAWS, box_aspect

#: Spec key markers: a required key, and the kinds of values (also the words of error messages).
REQUIRED = object()
INT, REAL, STR = "an integer", "a real number", "a string"


@dataclass(frozen=True, slots=True)
class Kind:
    """One task kind. Callables take a parameter set's canonical parameters `p`.

    name : the spec's [[name]] tables, the first part of task ids
    fields : spec key -> (value kind, default or REQUIRED, extra check); a None default means
        "the library's own default" and is recorded as null
    set_name(p) : the set's name when the spec gives none
    table(p) : the M2Table (and /tables/<name>) the set's samples belong to
    size(p) : what fixes the set's system size within its table (sizes must differ)
    cost(p) : a rough relative cost of one task, only to start the longest first
    shape(p, level) : (aspect, periodic) of the samples at `level`, as M2Table.aspect / .periodic
    needs : (module, attribute) pairs a task imports; checked before a job starts
    networks(p, seed) : the task's samples as an iterable of ContactNetworks (one row each), or
    run(task, f_grid) : (rows, summary, packing) for a kind with its own runner
    check(where, p) : further checks of a set, raising InvalidInputError
    series : keys the sets of one table must agree in
    pool(p, level, shape) : the size a level's rows join within the table, pooled over sets;
        None: every (set, level) is a size of its own
    tiny : parameters of the warm-up task; warm_by : keys whose values compile other kernels
        (one warm-up task per value)
    independent : True where a task's samples are independent of each other (fresh random
        draws, not a chain or the pieces of one packing): each sample is then its own bootstrap
        unit; otherwise the task is one unit
    """

    name: str
    fields: dict
    set_name: Callable
    table: Callable
    size: Callable
    cost: Callable
    shape: Callable
    needs: tuple
    tiny: dict
    networks: Callable | None = None
    run: Callable | None = None
    check: Callable | None = None
    series: tuple = ()
    pool: Callable | None = None
    warm_by: tuple = ()
    independent: bool = False

    def function(self, index=0):
        """The attribute needs[index], imported now."""
        module, name = self.needs[index]
        return getattr(importlib.import_module(module), name)


# ----------------------------------------------------------------------------------- packings
def _packing_name(p):
    # The canonical name of forcechains.io.set_name, restated here so the spec stays free of
    # h5py; tests check that the two agree.
    name = f"{p['law']}_p{p['pressure']:.0e}_d{p['polydispersity']:.2f}_n{p['n_particles']}"
    if p["friction"] is not None:
        name += f"_mu{p['friction']:g}"
    return name


def _packing_check(where, p):
    if p["friction"] is not None and p["law"] != "hertz-mindlin":
        raise InvalidInputError(
            f"{where}.friction: expected no friction for the frictionless law {p['law']!r}, got {p['friction']!r}"
        )
    pieces = 2 ** (p["levels"] - 1)
    if p["n_particles"] < 8 * pieces:
        raise InvalidInputError(
            f"{where}.levels: expected at least 8 grains per piece ({pieces} pieces need n_particles >= {8 * pieces}), "
            f"got levels {p['levels']} for n_particles {p['n_particles']}"
        )


def _packing_shape(p, level):
    from .subsystems import level_shapes

    aspect, periodic = level_shapes((1.0, 1.0), True, level + 1)
    return float(aspect[level]), bool(periodic[level])


def _run_packings(task, f_grid):
    from .tasks import FORCE_ARRAYS, rows_from_levels

    p = task.params
    kwargs = {k: p[k] for k in ("residual_tol", "pressure_tol", "max_steps", "time_limit") if p.get(k) is not None}
    if p["law"] == "hertz-mindlin" and p["friction"] is not None:
        kwargs["friction"] = p["friction"]
    packing = PACKINGS.function(0)(p["n_particles"], p["pressure"], p["polydispersity"], p["law"], task.seed, **kwargs)
    network = PACKINGS.function(1)(packing)
    rows = rows_from_levels(network, p["levels"], f_grid)
    if network.tangential is not None:  # the |F| = sqrt(F_n^2 + F_t^2) thresholds (docs/science.md, Force network and clusters)
        extra = rows_from_levels(network, p["levels"], f_grid, force="magnitude")
        rows.update({f"{key}_magnitude": extra[key] for key in FORCE_ARRAYS})
    summary = {"n_contacts": network.n_contacts, "n_rattlers": int(np.sum(network.rattler)) if network.rattler is not None else None}
    stats = getattr(importlib.import_module("forcechains.contacts"), "packing_stats", None)
    if stats is not None:
        summary.update(stats(packing))
    summary["info"] = packing.info
    return rows, summary, packing


PACKINGS = Kind(
    name="packings",  # one task = one packing, its contacts and its sweeps at every halving level
    fields={
        "name": (STR, None, None),
        # the m2 table the set joins (default: its own); sets of one table form one size series
        "table": (STR, None, None),
        "law": (STR, REQUIRED, ("choice", FORCE_LAWS)),
        "pressure": (REAL, REQUIRED, ("real", 0.0, None, True)),
        "polydispersity": (REAL, 0.2, ("real", 0.0, 1.0, False, True)),
        "n_particles": (INT, REQUIRED, ("int", 2)),
        "count": (INT, REQUIRED, ("int", 0)),
        "levels": (INT, 5, ("int", 1, 13)),
        "residual_tol": (REAL, None, ("real", 0.0, None, True)),
        "pressure_tol": (REAL, None, ("real", 0.0, None, True)),
        "max_steps": (INT, None, ("int", 1)),
        # a wall-clock cap per packing: bounded tasks, but machine-dependent outcomes
        "time_limit": (REAL, None, ("real", 0.0, None, True)),
        "friction": (REAL, None, ("real", 0.0, None)),
    },
    set_name=_packing_name,
    # its own table, named like the set (sizes: its levels), unless it names a `table`
    table=lambda p: p.get("table") or p["name"],
    size=lambda p: p["n_particles"],
    cost=lambda p: float(p["n_particles"]) ** 1.25,
    shape=_packing_shape,
    needs=(("forcechains.packing", "make_packing"), ("forcechains.contacts", "find_contacts"),
           ("forcechains.subsystems", "sweep_levels_on_grid")),
    run=_run_packings,
    check=_packing_check,
    series=("law", "pressure", "polydispersity", "friction"),
    # a size series pools the pieces of equal grain count and shape of all its sets
    pool=lambda p, level, shape: (round(p["n_particles"] / 2**level), *shape),
    tiny={"law": "hertz", "pressure": 1e-2, "polydispersity": 0.2, "n_particles": 32, "levels": 2, "residual_tol": None,
          "pressure_tol": None, "max_steps": None, "time_limit": None, "friction": None},
    warm_by=("law",),  # the force laws have different kernels
)


# ------------------------------------------------------------------------------- percolation
def _percolation_networks(p, seed):
    lattice_network = PERCOLATION.function()
    rng = np.random.default_rng(seed)
    return (lattice_network(p["lattice"], p["size"], rng) for _ in range(p["samples"]))


def _percolation_shape(p, level):
    from .sources.percolation import cell_box

    return box_aspect(cell_box(p["lattice"], p["size"])), True


PERCOLATION = Kind(
    name="percolation",  # one task = `samples` periodic lattices with i.i.d. U(0,1) bond forces
    fields={
        "name": (STR, None, None),
        "lattice": (STR, "triangular", ("choice", ("triangular", "square"))),
        "size": (INT, REQUIRED, ("int", 2)),
        "samples": (INT, REQUIRED, ("int", 1)),
        "count": (INT, REQUIRED, ("int", 0)),
    },
    set_name=lambda p: f"{p['lattice']}_L{p['size']}",
    table=lambda p: f"percolation_{p['lattice']}",
    size=lambda p: p["size"],
    cost=lambda p: float(p["size"]) ** 2 * p["samples"],
    shape=_percolation_shape,  # periodic, the aspect of the lattice's cell
    needs=(("forcechains.sources.percolation", "lattice_network"),),
    networks=_percolation_networks,
    tiny={"lattice": "triangular", "size": 4, "samples": 1},
    warm_by=("lattice",),
    independent=True,  # every lattice a fresh draw
)


# ----------------------------------------------------------------------------------- snooker
def _snooker_networks(p, seed):
    # streamed: one network at a time, constant memory
    return SNOOKER.function()(p["rows"], p["samples"], p["thin"], p["burn_in"], seed)


def _snooker_shape(p, level):
    from .sources.snooker import RACK_ASPECT

    return RACK_ASPECT, False


SNOOKER = Kind(
    name="snooker",  # one task = one flat-ensemble chain on an n-row rack
    fields={
        "name": (STR, None, None),
        "rows": (INT, REQUIRED, ("int", 4)),
        "samples": (INT, REQUIRED, ("int", 1)),
        # defaults well past the measured autocorrelation (tau_int of m2 near its peak is 1.5-20
        # sweeps for n = 26-103, docs/sources.md): samples start far from the all-equal start
        "thin": (INT, 10, ("int", 1)),
        "burn_in": (INT, 1000, ("int", 0)),
        "count": (INT, REQUIRED, ("int", 0)),
    },
    set_name=lambda p: f"snooker_n{p['rows']}",
    table=lambda p: "snooker",
    size=lambda p: p["rows"],
    cost=lambda p: float(p["rows"]) ** 2 * (p["burn_in"] + p["samples"] * p["thin"]),
    shape=_snooker_shape,  # open, the rack's RACK_ASPECT
    needs=(("forcechains.sources.snooker", "iter_snooker_chain"),),
    networks=_snooker_networks,
    tiny={"rows": 5, "samples": 1, "thin": 1, "burn_in": 0},
)


# ------------------------------------------------------------------------------------ q-model
def _qmodel_networks(p, seed):
    # `transient` is no spec key: only `forcechains qmodel --transient` sets it (default: width)
    return QMODEL.function()(p["width"], p["height"], p["samples"], seed, variant=p["variant"],
                             transient=p.get("transient"))


QMODEL = Kind(
    name="qmodel",  # one task = `samples` independent q-model networks
    fields={
        "name": (STR, None, None),
        "width": (INT, REQUIRED, ("int", 2)),
        "height": (INT, REQUIRED, ("int", 2)),
        "samples": (INT, REQUIRED, ("int", 1)),
        "variant": (STR, "weightless", ("choice", ("weightless", "weighted"))),
        "count": (INT, REQUIRED, ("int", 0)),
    },
    set_name=lambda p: f"qmodel_{p['variant']}_w{p['width']}_h{p['height']}",
    # a finite-size family needs a fixed aspect ratio (docs/science.md, q-model)
    table=lambda p: f"qmodel_{p['variant']}_aspect{p['height'] / p['width']:g}",
    size=lambda p: (p["width"], p["height"]),
    cost=lambda p: float(p["width"]) * p["height"] * p["samples"],
    shape=lambda p, level: (box_aspect((p["width"], p["height"])), False),  # open (lateral wrap only)
    needs=(("forcechains.sources.qmodel", "run_qmodel"),),
    networks=_qmodel_networks,
    tiny={"width": 4, "height": 4, "samples": 1, "variant": "weightless"},
    independent=True,  # every network a fresh draw of the q's
)

#: Every task kind, in the order of specs, task lists and canonical spec JSON.
KINDS = {k.name: k for k in (PACKINGS, PERCOLATION, SNOOKER, QMODEL)}
