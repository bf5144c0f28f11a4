"""Ensemble jobs in the store: the recorded job spec, one group per task, resume bookkeeping.

Layout (docs/cluster.md):

- ``/job`` (attrs ``kind = "forcechains-ensemble"``, ``spec`` canonical JSON, ``created``;
  dataset ``f_grid``) and ``/runs/<n>`` (one group per invocation: ranks, times, counts);
- ``/tasks/<kind>/<set>/<index>``: attrs ``task`` (JSON: kind, set, index, params, seeds),
  ``ok``, ``error`` (one line), ``traceback``, ``summary`` (JSON), ``wall_s``, ``cpu_s``, ``rank``; datasets
  (ok tasks) ``level, piece, n_bonds, mean_force, f_span, s_span`` (rows,) and ``m2, m2_clusters``
  (rows, n_f), one row per sample on the job's common grid ``/job/f_grid``; frictional packings
  also ``mean_force_magnitude, f_span_magnitude, s_span_magnitude, m2_magnitude,
  m2_clusters_magnitude`` (|F| thresholds); older files may lack ``s_span``
  (read as nan);
- ``/packings/<set>/<index>`` for packing tasks, written by forcechains.io.write_packing;
- ``/tables/<name>``: the m2 tables (forcechains.io.sweeps layout) rebuilt from all task groups
  at the end of every run, so `forcechains collapse` and the app read a job file directly.

A task group at its final name is the commit mark of a task: it is written last, atomically
(forcechains.io.store.write_group), so a task counts as done only when everything it produced is
in the file; a packing without its task group (a crash between the two writes) is replaced when
the task is rerun. tables_from_store turns the packings of a store (a job file's, with their
tasks' parameters, or a plain packings file's) into tables the way the job's tasks do. Units:
forcechains.records and forcechains.tasks.
"""
from __future__ import annotations

import datetime
import json
import os
from contextlib import nullcontext
from dataclasses import replace

import numpy as np

from ..errors import InvalidInputError, SchemaError
from ..tasks import (
    COLUMNS,
    CONTROLS,
    MAGNITUDE_ARRAYS,
    ROW_ARRAYS,
    TaskResult,
    control_forces,
    control_rng,
    rows_from_levels,
    tables_from_rows,
    task_seed,
)
from .packings import read_packing, write_packing
from .store import group_names, open_store, read_group, write_group

JOB_KIND = "forcechains-ensemble"


def _now():
    return datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds")


def read_job(path):
    """The recorded job of an output file: None for a missing file, else a dict with 'spec'
    (canonical dict), 'f_grid', 'done' {task id: ok} and 'runs' (list of dicts).

    Raises SchemaError for a forcechains file that holds something else than an ensemble job.
    """
    path = os.fspath(path)
    if not os.path.exists(path):
        return None
    with open_store(path, "r") as f:
        if "job" not in f:
            content = ", ".join(sorted(k for k in f.keys() if not k.startswith("_"))) or "nothing"
            if content == "nothing":
                return None
            raise SchemaError(f"{path}: expected an ensemble job file (with /job), got a forcechains file holding {content}")
        arrays, attrs = read_group(f, "job")
        if attrs.get("kind") != JOB_KIND:
            raise SchemaError(f"{path}: expected /job of kind {JOB_KIND!r}, got {attrs.get('kind')!r}")
        runs = [read_group(f, f"runs/{r}")[1] for r in group_names(f, "runs")]
        return {"spec": json.loads(attrs["spec"]) if isinstance(attrs["spec"], str) else attrs["spec"],
                "f_grid": arrays["f_grid"], "done": _done(f), "runs": runs}


def _done(f):
    done = {}
    for kind in group_names(f, "tasks"):
        for set_ in group_names(f, f"tasks/{kind}"):
            g = f[f"tasks/{kind}/{set_}"]
            for index in group_names(f, f"tasks/{kind}/{set_}"):
                done[f"{kind}/{set_}/{index}"] = bool(g[index].attrs["ok"])
    return done


def record_job(f, spec_json: str, f_grid) -> None:
    """Write (or, when a spec is extended, rewrite) the job record /job."""
    created = read_group(f, "job")[1].get("created", _now()) if "job" in f else _now()
    write_group(f, "job", {"f_grid": np.asarray(f_grid, np.float64)},
                {"kind": JOB_KIND, "spec": spec_json, "created": created}, replace=True)


def write_run(f, run: dict, name=None) -> str:
    """Write (or replace) one invocation's record under /runs; returns its name."""
    if name is None:
        name = f"{len(group_names(f, 'runs')):06d}"
    write_group(f, f"runs/{name}", {}, run, replace=True)
    return name


def write_task(f, result: TaskResult, rank: int = 0, host: str = "") -> None:
    """Write one task's result: its packing (packing tasks) and then its task group."""
    task = result.task
    path = f"tasks/{task.task_id}"
    attrs = {
        "task": task.to_dict(),
        "ok": bool(result.ok),
        "error": result.error,
        "traceback": result.traceback,
        "summary": result.summary,
        "wall_s": float(result.wall_s),
        "cpu_s": float(result.cpu_s),
        "rank": int(rank),
        "host": host,
        "finished": _now(),
    }
    if result.ok and result.packing is not None:
        packing_path = f"packings/{task.set_name}/{task.index:06d}"
        if packing_path in f:  # left by a crash between the packing and its task group
            del f[packing_path]
            f.flush()
        write_packing(f, task.set_name, task.index, result.packing)
        attrs["packing"] = "/" + packing_path
    arrays = {k: result.arrays[k] for k in ROW_ARRAYS + MAGNITUDE_ARRAYS if k in result.arrays} if result.ok else {}
    write_group(f, path, arrays, attrs, replace=True)


def read_task(f, task_id):
    """(arrays, attrs) of one task group."""
    path = f"tasks/{task_id}"
    if path not in f:
        raise InvalidInputError(f"task: expected a task recorded in the file, got {task_id!r}")
    return read_group(f, path)


def tables_from_tasks(f, variant="sum_excl_largest_over_N", force="normal") -> dict:
    """The M2Tables of the ok tasks in an open job file: {table name: M2Table}.

    forcechains.tasks.tables_from_rows of every task group (names, sizes, units and shapes are
    explained there). force='magnitude' gives the |F| threshold tables of the frictional sets only.
    """
    if variant not in COLUMNS:
        raise InvalidInputError(f"variant: expected 'sum_excl_largest_over_N' or 'mean_s2_over_clusters', got {variant!r}")
    if force not in ("normal", "magnitude"):
        raise InvalidInputError(f"force: expected 'normal' or 'magnitude', got {force!r}")
    if "job" not in f:
        raise SchemaError(f"{f.filename}: expected an ensemble job file (with /job), got none")

    suffix = "_magnitude" if force == "magnitude" else ""
    keep = ("level", "n_bonds", COLUMNS[variant] + suffix, "f_span" + suffix, "s_span" + suffix)  # all a table needs

    def entries():
        for kind in group_names(f, "tasks"):
            for set_ in group_names(f, f"tasks/{kind}"):
                for index in group_names(f, f"tasks/{kind}/{set_}"):
                    arrays, attrs = read_group(f, f"tasks/{kind}/{set_}/{index}")
                    if attrs["ok"]:
                        yield kind, set_, int(index), attrs["task"]["params"], {k: arrays[k] for k in keep if k in arrays}

    return tables_from_rows(f["job/f_grid"][()], entries(), variant, suffix)


def _packing_tasks(f):
    """(root seed, {(set, index): params}) of the ok packing tasks of an open job file; None for
    a plain packings file (no /job)."""
    if "job" not in f or "spec" not in f["job"].attrs:
        return None
    spec = f["job"].attrs["spec"]
    seed = int((json.loads(spec) if isinstance(spec, str) else spec)["seed"])
    tasks = {}
    for set_ in group_names(f, "tasks/packings"):
        for index in group_names(f, f"tasks/packings/{set_}"):
            attrs = f[f"tasks/packings/{set_}/{index}"].attrs
            if bool(attrs["ok"]):
                task = attrs["task"]
                tasks[(set_, int(index))] = (json.loads(task) if isinstance(task, str) else task)["params"]
    return seed, tasks


def tables_from_store(store, f_grid, *, sets=None, control=None, repeat=1, levels=None, force="normal",
                      square_only=False, variant="sum_excl_largest_over_N", seed=None):
    """m2 tables of the packings in an HDF5 store: ({name: M2Table}, root seed used).

    The one way from stored packings to tables (`forcechains sweep`, reproduce's shuffled
    control): each packing's contact network becomes the rows of a packing task
    (forcechains.tasks.rows_from_levels on `f_grid`), pooled by tables_from_rows. In a batch job
    file only packings with an ok task group count, each with its task's parameters (table,
    levels, grains), so the result on the job's grid is the job's /tables; a plain packings
    file's set is its own table with 5 levels.

    store : path or open store; sets : names of packing sets to use (default all);
    levels : halving levels instead of the task's; force : 'normal' or 'magnitude';
    square_only : keep only the open square pieces (levels 2, 4, ...);
    control : None, or one of CONTROLS: the forces of packing (set, index) are replaced `repeat`
        times, drawn in order from control_rng(task_seed(seed, 'packings/<set>/<index:06d>')),
        the stream of that job task's control, so a draw depends on (seed, set, index) only; the
        draws of one packing share its bootstrap unit; tables are named '<table>_<control>'.
    seed : root seed of the control, default the job's own (0 for a plain packings file).
    """
    if control is not None and control not in CONTROLS:
        raise InvalidInputError(f"control: expected None or one of {CONTROLS}, got {control!r}")
    if repeat != 1 and (control is None or repeat < 1):
        raise InvalidInputError(f"repeat: expected 1, or >= 1 with a control, got {repeat}")
    if variant not in COLUMNS:  # before any work
        raise InvalidInputError(f"variant: expected 'sum_excl_largest_over_N' or 'mean_s2_over_clusters', got {variant!r}")
    try:
        from ..contacts import find_contacts
    except ImportError as exc:
        raise InvalidInputError(f"store: expected forcechains.contacts to build contact networks, got {exc}") from None
    f_grid = np.asarray(f_grid, np.float64)
    keep = ("level", "n_bonds", "f_span", "s_span", "m2", "m2_clusters")  # all tables_from_rows reads
    entries = []
    is_path = isinstance(store, (str, os.PathLike))
    with open_store(store) if is_path else nullcontext(store) as f:
        job = _packing_tasks(f)
        root = seed if seed is not None else job[0] if job is not None else 0
        names = group_names(f, "packings")
        if sets is None:
            if not names:
                where = os.fspath(store) if is_path else f.filename
                raise InvalidInputError(f"store: expected packings in {where!r}, got none")
            sets = names
        for set_ in sets:
            if set_ not in names:
                raise InvalidInputError(f"set: expected one of {names}, got {set_!r}")
        for set_ in sets:
            for name in group_names(f, f"packings/{set_}"):
                index = int(name)
                if job is not None and (set_, index) not in job[1]:
                    continue  # no ok task group (an interrupted task): the job's tables leave it out too
                packing = read_packing(f, f"packings/{set_}/{name}")
                params = dict(job[1][(set_, index)]) if job is not None else {
                    "name": set_, "table": None, "n_particles": packing.n_particles, "levels": 5}
                n_levels = levels or params.get("levels", 5)
                network = find_contacts(packing)
                if control is None:
                    draws = [rows_from_levels(network, n_levels, f_grid, force=force)]
                else:
                    rng = control_rng(task_seed(root, f"packings/{set_}/{index:06d}"))
                    draws = [rows_from_levels(control_forces(network, control, rng), n_levels, f_grid, force=force)
                             for _ in range(repeat)]
                rows = {k: np.concatenate([d[k] for d in draws]) for k in keep}
                if square_only:  # open square pieces only: not the periodic cell, not the 2:1 halves
                    even = (rows["level"] > 0) & (rows["level"] % 2 == 0)
                    rows = {k: v[even] for k, v in rows.items()}
                entries.append(("packings", set_, index, dict(params, levels=n_levels), rows))
    suffix = "" if control is None else f"_{control}"
    tables = tables_from_rows(f_grid, entries, variant)
    return {key + suffix: replace(t, set_name=key + suffix) for key, t in tables.items()}, root


def read_tables(path, variant="sum_excl_largest_over_N", force="normal") -> dict:
    """tables_from_tasks of the job file at `path`."""
    with open_store(path, "r") as f:
        return tables_from_tasks(f, variant, force)


def write_tables(f, provenance=None) -> list:
    """Rewrite /tables/<name> (forcechains.io.sweeps layout) from the task groups, so that
    `forcechains collapse` and the app read a job file directly; returns the table names."""
    from .sweeps import write_table

    tables = tables_from_tasks(f)
    for table in tables.values():
        write_table(f, table, provenance=dict(provenance or {}, source="mpi_jobs/ensemble.py task groups"), replace=True)
    return list(tables)
