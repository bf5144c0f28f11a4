"""Ensemble tasks: TaskSpec -> run_task -> TaskResult. No MPI, no files.

A job spec (forcechains.spec) expands into tasks; one task is one packing (with its contact
network and its sweeps at every subsystem level), one flat-ensemble chain, or one batch of
q-model or percolation samples. A task's random stream depends only on (root seed, task id):
the seed is drawn from ``np.random.SeedSequence([root_seed, *sha256(task_id)])``, so results do
not depend on how many processes run the job or in which order tasks finish.

Every task returns the same row layout: one row per sample (a subsystem piece of a packing, or a
sample of a chain or batch) with its level, piece, number of bonds N, mean force, spanning
threshold f_span and m2 on the job's common grid, for both m2 definitions (docs/science.md,
Force network and clusters).
Units: f and f_span in units of the sample's own mean normal force; mean_force in the source's
force units (forcechains.records).
"""
from __future__ import annotations

import hashlib
import importlib
import json
import time
import traceback as _traceback
from dataclasses import dataclass, field, replace

import numpy as np

from . import _check
from .errors import InvalidInputError
from .records import M2Table, box_aspect
from .spec import JobSpec, table_key  # noqa: F401  (table_key: part of this module's API)

#: Row arrays every task result carries (one row per sample). Frictional packings add
#: MAGNITUDE_ARRAYS: the same with thresholds on |F| = sqrt(F_n^2 + F_t^2), in units of mean |F|.
ROW_ARRAYS = ("level", "piece", "n_bonds", "mean_force", "f_span", "m2", "m2_clusters")
MAGNITUDE_ARRAYS = ("mean_force_magnitude", "f_span_magnitude", "m2_magnitude", "m2_clusters_magnitude")

# The function each task kind needs, imported lazily: the core must not import what a job does
# not use, and a missing piece is reported when the spec is checked, not in the middle of a job.
_KIND_FUNCTIONS = {
    "packings": ("forcechains.packing", "make_packing"),
    "percolation": ("forcechains.sources.percolation", "lattice_network"),
    "snooker": ("forcechains.sources.snooker", "iter_snooker_chain"),  # streamed: constant memory
    "qmodel": ("forcechains.sources.qmodel", "run_qmodel"),
}
_PACKING_STAGES = (("forcechains.contacts", "find_contacts"), ("forcechains.subsystems", "halve"))


def task_seed(root_seed: int, task_id: str) -> int:
    """The 63-bit seed of one task, a function of (root seed, task id) only."""
    root_seed = _check.integer("root_seed", root_seed, minimum=0)
    words = np.frombuffer(hashlib.sha256(task_id.encode()).digest(), dtype="<u4")
    state = np.random.SeedSequence([root_seed, *map(int, words)]).generate_state(1, np.uint64)[0]
    return int(state >> np.uint64(1))


@dataclass(frozen=True, slots=True)
class TaskSpec:
    """One unit of work: parameter set `set_name` of task kind `kind`, task number `index`.

    params : the parameter set's canonical parameters (forcechains.spec)
    root_seed : the job's root seed; f_max, n_f : the job's common threshold grid
    """

    kind: str
    set_name: str
    index: int
    params: dict
    root_seed: int
    f_max: float = 4.0
    n_f: int = 401

    @property
    def task_id(self) -> str:
        """'<kind>/<set>/<index:06d>', also the task's group under /tasks in the output file."""
        return f"{self.kind}/{self.set_name}/{self.index:06d}"

    @property
    def seed(self) -> int:
        return task_seed(self.root_seed, self.task_id)

    @property
    def f_grid(self) -> np.ndarray:
        return np.linspace(0.0, self.f_max, self.n_f)

    @property
    def cost(self) -> float:
        """A rough relative cost, used only to start the longest tasks first."""
        p = self.params
        if self.kind == "packings":
            return float(p["n_particles"]) ** 1.25
        if self.kind == "percolation":
            return float(p["size"]) ** 2 * p["samples"]
        if self.kind == "snooker":
            return float(p["rows"]) ** 2 * (p["burn_in"] + p["samples"] * p["thin"])
        return float(p["width"]) * p["height"] * p["samples"]

    def to_dict(self) -> dict:
        return {"kind": self.kind, "set": self.set_name, "index": self.index, "params": dict(self.params),
                "root_seed": self.root_seed, "seed": self.seed, "f_max": self.f_max, "n_f": self.n_f}


@dataclass(frozen=True, slots=True)
class TaskResult:
    """What one task produced.

    ok : False when the task raised; `error` is then one line 'ExceptionType: message' and
        `traceback` the full traceback
    arrays : ROW_ARRAYS -> (rows,) or (rows, n_f) arrays (empty when not ok)
    summary : JSON-serialisable figures (packing statistics, convergence, ...)
    packing : the forcechains.records.Packing of a packing task, else None
    wall_s : wall time of the task in seconds
    cpu_s : CPU time of the thread that ran it (wall_s / cpu_s > 1 means the core was shared)
    """

    task: TaskSpec
    ok: bool
    arrays: dict = field(default_factory=dict)
    summary: dict = field(default_factory=dict)
    packing: object = None
    error: str = ""
    traceback: str = ""
    wall_s: float = 0.0
    cpu_s: float = 0.0


def expand_tasks(spec: JobSpec) -> list:
    """All tasks of a job: kinds in the order of forcechains.spec.KIND_FIELDS, then sets in file
    order, then index. A task's params are its set's without `count` (a task does not depend on
    how many others there are, so a grown count keeps the earlier tasks)."""
    return [
        TaskSpec(s.kind, s.name, q, {k: v for k, v in s.params.items() if k != "count"}, spec.seed, spec.f_max, spec.n_f)
        for s in spec.sets
        for q in range(s.count)
    ]


def check_kinds_available(spec: JobSpec) -> None:
    """Raise InvalidInputError when a task kind of the spec cannot run in this installation."""
    for kind in sorted({s.kind for s in spec.sets}):
        needed = [_KIND_FUNCTIONS[kind]] + (list(_PACKING_STAGES) if kind == "packings" else [])
        for module, name in needed:
            try:
                fn = getattr(importlib.import_module(module), name, None)
            except ImportError as exc:
                fn, why = None, str(exc)
            else:
                why = f"{module} has no {name}"
            if fn is None:
                raise InvalidInputError(f"{kind}: expected an available task kind, got one that needs {module}.{name} ({why})")


def _function(module, name):
    return getattr(importlib.import_module(module), name)


def _rows_from_sweeps(sweeps, f_grid, level, piece):
    from .network import m2_on_grid

    return {
        "level": np.asarray(level, np.int64),
        "piece": np.asarray(piece, np.int64),
        "n_bonds": np.array([s.n_bonds for s in sweeps], np.int64),
        "mean_force": np.array([s.mean_force for s in sweeps], np.float64),
        "f_span": np.array([s.f_span for s in sweeps], np.float64),
        "m2": np.array([m2_on_grid(replace(s, variant="sum_excl_largest_over_N"), f_grid) for s in sweeps]).reshape(
            len(sweeps), f_grid.shape[0]
        ),
        "m2_clusters": np.array(
            [m2_on_grid(replace(s, variant="mean_s2_over_clusters"), f_grid) for s in sweeps]
        ).reshape(len(sweeps), f_grid.shape[0]),
    }


def _sample_rows(networks, f_grid):
    from .network import sweep

    sweeps = [sweep(net) for net in networks]
    n = len(sweeps)
    return _rows_from_sweeps(sweeps, f_grid, np.zeros(n), np.arange(n))


def _run_packings(task):
    p = task.params
    kwargs = {k: p[k] for k in ("residual_tol", "pressure_tol", "max_steps", "time_limit") if p.get(k) is not None}
    if p["law"] == "hertz-mindlin" and p["friction"] is not None:
        kwargs["friction"] = p["friction"]
    make_packing = _function(*_KIND_FUNCTIONS["packings"])
    packing = make_packing(p["n_particles"], p["pressure"], p["polydispersity"], p["law"], task.seed, **kwargs)
    network = _function("forcechains.contacts", "find_contacts")(packing)
    levels = _function("forcechains.subsystems", "halve")(network, p["levels"])
    from .network import sweep

    frictional = network.tangential is not None
    sweeps, magnitude, level, piece = [], [], [], []
    for k, pieces in enumerate(levels):
        for q, net in enumerate(pieces):
            sweeps.append(sweep(net))
            if frictional:
                magnitude.append(sweep(net, force="magnitude"))
            level.append(k)
            piece.append(q)
    rows = _rows_from_sweeps(sweeps, task.f_grid, level, piece)
    if frictional:  # the |F| = sqrt(F_n^2 + F_t^2) threshold variant (docs/science.md, Force network and clusters)
        extra = _rows_from_sweeps(magnitude, task.f_grid, level, piece)
        rows.update({f"{key}_magnitude": extra[key] for key in ("mean_force", "f_span", "m2", "m2_clusters")})
    summary = {"n_contacts": network.n_contacts, "n_rattlers": int(np.sum(network.rattler)) if network.rattler is not None else None}
    stats = getattr(importlib.import_module("forcechains.contacts"), "packing_stats", None)
    if stats is not None:
        summary.update(stats(packing))
    summary["info"] = packing.info
    return rows, summary, packing


def _run_percolation(task):
    p = task.params
    lattice_network = _function(*_KIND_FUNCTIONS["percolation"])
    rng = np.random.default_rng(task.seed)
    networks = [lattice_network(p["lattice"], p["size"], rng) for _ in range(p["samples"])]
    return _sample_rows(networks, task.f_grid), {"n_samples": p["samples"]}, None


def _run_snooker(task):
    p = task.params
    run = _function(*_KIND_FUNCTIONS["snooker"])
    networks = run(p["rows"], p["samples"], p["thin"], p["burn_in"], task.seed)
    return _sample_rows(networks, task.f_grid), {"n_samples": p["samples"]}, None


def _run_qmodel(task):
    p = task.params
    run = _function(*_KIND_FUNCTIONS["qmodel"])
    networks = run(p["width"], p["height"], p["samples"], task.seed, variant=p["variant"])
    return _sample_rows(networks, task.f_grid), {"n_samples": p["samples"]}, None


_RUNNERS = {"packings": _run_packings, "percolation": _run_percolation, "snooker": _run_snooker, "qmodel": _run_qmodel}


def _jsonable(value):
    return json.loads(json.dumps(value, default=lambda v: v.item() if isinstance(v, np.generic) else str(v)))


def run_task(task: TaskSpec) -> TaskResult:
    """Run one task; an exception inside it gives a failed TaskResult instead of propagating.

    KeyboardInterrupt and SystemExit still propagate: they stop the job, not the task.
    """
    if not isinstance(task, TaskSpec):
        raise InvalidInputError(f"task: expected a TaskSpec, got {type(task).__name__}")
    t0, c0 = time.perf_counter(), time.thread_time()
    try:
        arrays, summary, packing = _RUNNERS[task.kind](task)
    except Exception as exc:  # a task's failure is data: record it and go on
        message = str(exc).strip().splitlines()
        summary = {}
        state = getattr(exc, "state", None)
        if state is not None and hasattr(state, "info"):
            summary["state_info"] = _jsonable(state.info)
        return TaskResult(
            task=task,
            ok=False,
            summary=summary,
            error=f"{type(exc).__name__}: {message[0] if message else ''}",
            traceback=_traceback.format_exc(),
            wall_s=time.perf_counter() - t0,
            cpu_s=time.thread_time() - c0,
        )
    return TaskResult(task=task, ok=True, arrays=arrays, summary=_jsonable(summary), packing=packing,
                      wall_s=time.perf_counter() - t0, cpu_s=time.thread_time() - c0)


def sample_shape(kind: str, params: dict, level: int = 0) -> tuple[float, bool]:
    """(aspect, periodic) of a task's samples at `level`, as M2Table.aspect / .periodic.

    packings: level `level` of halving a periodic square cell (forcechains.subsystems); percolation:
    periodic, the aspect of the lattice's cell; snooker: open, the rack's RACK_ASPECT; q-model:
    open (lateral wrap only), the aspect of width x height layers.
    """
    if kind == "packings":
        from .subsystems import level_shapes

        aspect, periodic = level_shapes((1.0, 1.0), True, level + 1)
        return float(aspect[level]), bool(periodic[level])
    if kind == "percolation":
        from .sources.percolation import cell_box

        return box_aspect(cell_box(params["lattice"], params["size"])), True
    if kind == "snooker":
        from .sources.snooker import RACK_ASPECT

        return RACK_ASPECT, False
    return box_aspect((params["width"], params["height"])), False


def m2_table(f_grid, rows, set_name, variant="sum_excl_largest_over_N", aspect=None, periodic=None) -> M2Table:
    """An M2Table from per-sample rows grouped into sizes, by forcechains.network.table_from_grids.

    rows : list (one per size) of (m2 (n, k), n_bonds (n,), groups (n,), f_span (n,)); the error
        is the standard error of the mean over independent units (groups). Two sizes with the
        same mean N raise InvalidInputError (forcechains.spec rejects such specs up front).
    aspect, periodic : per size (sample_shape), or None.
    """
    from .network import table_from_grids

    return table_from_grids([r[0] for r in rows], [np.asarray(r[1], np.float64) for r in rows], f_grid,
                            groups=[np.asarray(r[2], np.int64) for r in rows], f_span=[r[3] for r in rows],
                            set_name=set_name, variant=variant, aspect=aspect, periodic=periodic)
