"""Ensemble tasks: TaskSpec -> run_task -> TaskResult. No MPI, no files.

A job spec (forcechains.spec) expands into tasks; one task is one packing (with its contact
network and its sweeps at every subsystem level), one flat-ensemble chain, or one batch of
q-model or percolation samples (each kind declared in forcechains.kinds). A task's random
stream depends only on (root seed, task id): the seed is drawn from
``np.random.SeedSequence([root_seed, *sha256(task_id)])``, so results do not depend on how many
processes run the job or in which order tasks finish. The CLIs' sources run their jobs here
(tables_of_spec), so they get the same samples as the MPI job.

Every task returns the same row layout: one row per sample (a subsystem piece of a packing, or a
sample of a chain or batch) with its level, piece, number of bonds N, mean force, spanning
threshold f_span, largest cluster at spanning s_span (bonds; nan where f_span is) and m2 on the
job's common grid, for both m2 definitions (docs/science.md, Force network and clusters).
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
from .kinds import KINDS
from .records import M2Table
from .spec import JobSpec, table_key  # noqa: F401  (table_key: part of this module's API)

#: Row arrays every task result carries (one row per sample). Frictional packings add
#: MAGNITUDE_ARRAYS: the same with thresholds on |F| = sqrt(F_n^2 + F_t^2), in units of mean |F|.
ROW_ARRAYS = ("level", "piece", "n_bonds", "mean_force", "f_span", "s_span", "m2", "m2_clusters")
MAGNITUDE_ARRAYS = ("mean_force_magnitude", "f_span_magnitude", "s_span_magnitude", "m2_magnitude",
                    "m2_clusters_magnitude")
#: Row array of each m2 definition (forcechains.network.VARIANTS).
COLUMNS = {"sum_excl_largest_over_N": "m2", "mean_s2_over_clusters": "m2_clusters"}
#: The arrays of a row that depend on the forces (the others: where the sample sits, its N).
FORCE_ARRAYS = ("mean_force", "f_span", "s_span", "m2", "m2_clusters")


def task_seed(root_seed: int, task_id: str) -> int:
    """The 63-bit seed of one task, a function of (root seed, task id) only.

    The same root seed and task id give the same seed wherever the task runs (any rank, the CLI
    or the batch job); another id gives an unrelated seed.

    >>> task_seed(7, "percolation/triangular_L16/000000") == task_seed(7, "percolation/triangular_L16/000000")
    True
    >>> task_seed(7, "percolation/triangular_L16/000000") == task_seed(7, "percolation/triangular_L16/000001")
    False
    """
    root_seed = _check.integer("root_seed", root_seed, minimum=0)
    words = np.frombuffer(hashlib.sha256(task_id.encode()).digest(), dtype="<u4")
    state = np.random.SeedSequence([root_seed, *map(int, words)]).generate_state(1, np.uint64)[0]
    return int(state >> np.uint64(1))


def control_rng(seed: int) -> np.random.Generator:
    """The generator of a task's control forces (shuffled or i.i.d. over its bonds): the task's
    seed `seed` (task_seed) spawned once, so the control never reuses the task's own stream.
    task_rows(shuffle=True) and `forcechains sweep --control` draw from it, network after network
    (or draw after draw) in order."""
    return np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(1,)))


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
        return KINDS[self.kind].cost(self.params)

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
    """All tasks of a job: kinds in the order of forcechains.kinds.KINDS, then sets in file
    order, then index. A task's params are its set's without `count` (a task does not depend on
    how many others there are, so a grown count keeps the earlier tasks)."""
    return [
        TaskSpec(s.kind, s.name, q, {k: v for k, v in s.params.items() if k != "count"}, spec.seed, spec.f_max, spec.n_f)
        for s in spec.sets
        for q in range(s.count)
    ]


def check_kind_available(kind: str) -> None:
    """Raise InvalidInputError when task kind `kind` cannot run in this installation."""
    for module, name in KINDS[kind].needs:
        try:
            fn = getattr(importlib.import_module(module), name, None)
        except ImportError as exc:
            fn, why = None, str(exc)
        else:
            why = f"{module} has no {name}"
        if fn is None:
            raise InvalidInputError(f"{kind}: expected an available task kind, got one that needs {module}.{name} ({why})")


def check_kinds_available(spec: JobSpec) -> None:
    """Raise InvalidInputError when a task kind of the spec cannot run in this installation."""
    for kind in sorted({s.kind for s in spec.sets}):
        check_kind_available(kind)


def rows_from_levels(network, levels, f_grid, force="normal") -> dict:
    """ROW_ARRAYS of one network and its halving pieces (forcechains.subsystems): level 0 the
    network, level k its 2^k pieces in halve() order; m2 on `f_grid` for both definitions.

    levels > 1 is the one-pass sweep of all levels (sweep_levels_on_grid, once per m2
    definition); levels = 1 is one sweep read for both (cheaper for one network). Both equal
    sweeping every piece of halve() on its own, bit for bit. force : 'normal' or 'magnitude'.
    """
    from .network import VARIANTS, m2_on_grid, sweep

    if levels == 1:
        s = sweep(network, force=force)
        return {"level": np.zeros(1, np.int64), "piece": np.zeros(1, np.int64),
                "n_bonds": np.array([s.n_bonds], np.int64), "mean_force": np.array([s.mean_force], np.float64),
                "f_span": np.array([s.f_span], np.float64), "s_span": np.array([s.s_span], np.float64),
                "m2": m2_on_grid(s, f_grid)[None],
                "m2_clusters": m2_on_grid(replace(s, variant=VARIANTS[1]), f_grid)[None]}
    from .subsystems import sweep_levels_on_grid

    plain, clusters = (sweep_levels_on_grid(network, levels, f_grid, variant=v, force=force) for v in VARIANTS)
    return {"level": np.concatenate([np.full(g.n_bonds.shape[0], k, np.int64) for k, g in enumerate(plain)]),
            "piece": np.concatenate([np.arange(g.n_bonds.shape[0], dtype=np.int64) for g in plain]),
            "n_bonds": np.concatenate([g.n_bonds for g in plain]),
            "mean_force": np.concatenate([g.mean_force for g in plain]),
            "f_span": np.concatenate([g.f_span for g in plain]),
            "s_span": np.concatenate([g.s_span for g in plain]),
            "m2": np.concatenate([g.m2 for g in plain]), "m2_clusters": np.concatenate([g.m2 for g in clusters])}


def rows_from_networks(networks, f_grid, shuffle_rng=None) -> dict:
    """ROW_ARRAYS of independent samples, one row each (level 0, piece = sample number).

    shuffle_rng : a numpy Generator to also give, under FORCE_ARRAYS + '_shuffled', the rows of
    each network with its forces shuffled over its bonds (percolation on the same geometry).
    """
    rows, shuffled = [], []
    for net in networks:
        rows.append(rows_from_levels(net, 1, f_grid))
        if shuffle_rng is not None:
            from .sources.percolation import shuffled_forces

            shuffled.append(rows_from_levels(shuffled_forces(net, shuffle_rng), 1, f_grid))
    out = _stacked(rows, f_grid)
    if shuffle_rng is not None:
        extra = _stacked(shuffled, f_grid)
        out.update({f"{key}_shuffled": extra[key] for key in FORCE_ARRAYS})
    return out


def _stacked(rows, f_grid):
    n = len(rows)
    if not n:
        empty = {k: np.zeros(0, np.int64 if k in ("level", "piece", "n_bonds") else np.float64) for k in ROW_ARRAYS}
        return dict(empty, m2=np.zeros((0, f_grid.shape[0])), m2_clusters=np.zeros((0, f_grid.shape[0])))
    out = {key: np.concatenate([r[key] for r in rows]) for key in ROW_ARRAYS}
    out["piece"] = np.arange(n, dtype=np.int64)
    return out


def task_rows(task: TaskSpec, f_grid=None, shuffle=False):
    """(rows, summary, packing) of one task; raises what the task raises (run_task records it).

    f_grid : the thresholds of m2, default the task's own grid (any non-decreasing grid gives
    the same samples: the seed depends on the task id only). shuffle : also the rows of the
    samples' forces shuffled over their bonds (rows_from_networks), drawn from the task's seed
    spawned once (kinds of independent samples only).
    """
    kind = KINDS[task.kind]
    f = task.f_grid if f_grid is None else np.asarray(f_grid, np.float64)
    if kind.run is not None:
        if shuffle:
            raise InvalidInputError(f"shuffle: expected a kind of independent samples, got {task.kind!r}")
        return kind.run(task, f)
    rng = control_rng(task.seed) if shuffle else None
    rows = rows_from_networks(kind.networks(task.params, task.seed), f, shuffle_rng=rng)
    return rows, {"n_samples": task.params["samples"]}, None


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
        arrays, summary, packing = task_rows(task)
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
    open (lateral wrap only), the aspect of width x height layers (forcechains.kinds).
    """
    return KINDS[kind].shape(params, level)


def m2_table(f_grid, rows, set_name, variant="sum_excl_largest_over_N", aspect=None, periodic=None) -> M2Table:
    """An M2Table from per-sample rows grouped into sizes, by forcechains.network.table_from_grids.

    rows : list (one per size) of (m2 (n, k), n_bonds (n,), groups (n,), f_span (n,)[, s_span (n,)]);
        the table has s_span when any size gives it (nan for a size without). The error
        is the standard error of the mean over independent units (groups). Two sizes with the
        same mean N raise InvalidInputError (forcechains.spec rejects such specs up front).
    aspect, periodic : per size (sample_shape), or None.
    """
    from .network import table_from_grids

    s_span = [r[4] if len(r) > 4 else None for r in rows]
    return table_from_grids([r[0] for r in rows], [np.asarray(r[1], np.float64) for r in rows], f_grid,
                            groups=[np.asarray(r[2], np.int64) for r in rows], f_span=[r[3] for r in rows],
                            set_name=set_name, variant=variant, aspect=aspect, periodic=periodic,
                            s_span=s_span if any(a is not None for a in s_span) else None)


def tables_from_rows(f_grid, entries, variant="sum_excl_largest_over_N", suffix="", name=None, block=None) -> dict:
    """{table name: M2Table} of task rows: the one way from tasks' samples to m2 tables.

    entries : iterable of (kind, set name, index, params, rows), taken in the order of (kind,
        set, index) as in a job file, so the same tasks give the same tables wherever they ran;
        rows without the column of `variant` + `suffix` are left out; rows without s_span (older
        job files) give nan there. suffix : '' (normal
        forces), '_magnitude' (thresholds on |F|) or '_shuffled' (shuffled forces, task_rows).
    Tables are named by table_key (name : one table of that name instead): a packing set gives
    one table whose sizes are its subsystem levels, packing sets that name one `table` give one
    table whose sizes are (grains per piece, shape) over all their levels; sets of other kinds
    that differ only in system size form one table. Independent units are tasks, numbered set
    after set, so no two sets share a unit while the pieces of one packing do, except for kinds
    of independent samples (Kind.independent: percolation, q-model), whose every sample is a
    unit; block : instead, blocks of `block` consecutive rows of a task's size (batch means of a
    chain). Each size's
    aspect and periodic flag come from its kind, parameters and level (sample_shape).
    """
    column = COLUMNS.get(variant)
    if column is None:
        raise InvalidInputError(f"variant: expected 'sum_excl_largest_over_N' or 'mean_s2_over_clusters', got {variant!r}")
    f_grid = np.asarray(f_grid, np.float64)
    sizes = {}  # table name -> {size key -> list of (m2, n_bonds, (set, index), f_span, s_span)}
    kinds = {}  # table name -> the task kind of its rows
    shapes = {}  # (table name, size key) -> (aspect, periodic)
    for kind, set_, index, params, arrays in sorted(entries, key=lambda e: (e[0], e[1], e[2])):
        if column + suffix not in arrays:
            continue
        key = name or KINDS[kind].table(params)
        kinds.setdefault(key, kind)
        pool = KINDS[kind].pool
        levels = arrays["level"]
        for level in np.unique(levels):
            rows = levels == level
            shape = KINDS[kind].shape(params, int(level))
            size = pool(params, int(level), shape) if pool is not None else (set_, int(level))
            shapes.setdefault((key, size), shape)
            s_span = arrays.get("s_span" + suffix)
            s_span = np.full(int(rows.sum()), np.nan) if s_span is None else np.asarray(s_span, np.float64)[rows]
            sizes.setdefault(key, {}).setdefault(size, []).append(
                (arrays[column + suffix][rows], arrays["n_bonds"][rows], (set_, int(index)), arrays["f_span" + suffix][rows],
                 s_span)
            )
    tables = {}
    for key, per_size in sorted(sizes.items()):
        # independent units: one per (set, task index), numbered set after set in order of first
        # appearance, so no two sets share a bootstrap unit; the pieces of one packing share one.
        # A kind of independent samples makes every sample a unit (block 1) unless `block` says otherwise.
        b = block if block is not None else (1 if KINDS[kinds[key]].independent else None)
        last = {}
        for parts in per_size.values():
            for part in parts:
                set_, index = part[2]
                last[set_] = max(last.get(set_, 0), index)
        offset, start = 0, {}
        for set_, top in last.items():
            start[set_] = offset
            offset += top + 1
        per_task = max(-(-len(part[1]) // b) for parts in per_size.values() for part in parts) if b else 1

        def units(part, b=b, per_task=per_task, start=start):
            task, n = start[part[2][0]] + part[2][1], len(part[1])
            return task * per_task + np.arange(n) // b if b else np.full(n, task)

        rows = []
        for parts in per_size.values():
            rows.append((np.concatenate([p[0] for p in parts]), np.concatenate([p[1] for p in parts]),
                         np.concatenate([units(p) for p in parts]), np.concatenate([p[3] for p in parts]),
                         np.concatenate([p[4] for p in parts])))
        aspect, periodic = zip(*(shapes[(key, size)] for size in per_size))
        tables[key] = m2_table(f_grid, rows, key, variant, aspect=aspect, periodic=periodic)
    return tables


def tables_of_spec(spec: JobSpec, f_grid=None, variant="sum_excl_largest_over_N", name=None, block=None,
                   shuffle=False, extra=None, progress=None):
    """Run every task of `spec` here, one after another, and return its m2 tables.

    What mpi_jobs/ensemble.py leaves in /tables for the same spec (on any grid `f_grid`, default
    the spec's): the same tasks, seeds and tables. A task that raises stops the run. name,
    block : as tables_from_rows; shuffle : also the tables of the shuffled forces (task_rows),
    named '<table>_shuffled'; extra : parameters added to every task that the spec cannot hold
    (`forcechains qmodel --transient`); progress : optional callable(task) after each task.
    Returns {name: M2Table}, and with shuffle a second dict of the shuffled tables.
    """
    f = spec.f_grid if f_grid is None else np.asarray(f_grid, np.float64)
    column = COLUMNS.get(variant)
    if column is None:  # before any work
        raise InvalidInputError(f"variant: expected 'sum_excl_largest_over_N' or 'mean_s2_over_clusters', got {variant!r}")
    keep = [column, "level", "n_bonds", "f_span", "s_span"] + ([column + "_shuffled", "f_span_shuffled", "s_span_shuffled"]
                                                              if shuffle else [])
    entries = []
    for task in expand_tasks(spec):
        if extra:
            task = replace(task, params=dict(task.params, **extra))
        rows, _, _ = task_rows(task, f, shuffle=shuffle)
        entries.append((task.kind, task.set_name, task.index, task.params, {k: rows[k] for k in keep}))
        if progress is not None:
            progress(task)
    tables = tables_from_rows(f, entries, variant, name=name, block=block)
    if not shuffle:
        return tables
    shuffled = tables_from_rows(f, entries, variant, "_shuffled", name=name, block=block)
    return tables, {f"{k}_shuffled": replace(t, set_name=f"{k}_shuffled") for k, t in shuffled.items()}


#: The control forces of `forcechains sweep --control` (forcechains.io.tasks.tables_from_store):
#: shuffled over the bonds (P(F) kept, correlations destroyed) or i.i.d. U(0,1) (percolation on
#: the real geometry).
CONTROLS = ("shuffled", "iid")


def control_forces(network, control, rng):
    """`network` with its forces replaced by control `control` (CONTROLS), drawn from `rng`."""
    from .sources.percolation import iid_forces, shuffled_forces

    if control not in CONTROLS:
        raise InvalidInputError(f"control: expected one of {CONTROLS}, got {control!r}")
    return shuffled_forces(network, rng) if control == "shuffled" else iid_forces(network, rng)
