"""`forcechains reproduce`: the paper's study as one pipeline, data -> analysis -> figures -> report.

Data: MD packings (Hertz, d = 0.2, two pressures) with their subsystem m2 tables, the snooker
flat ensemble and its shuffled control, the q-model and triangular bond percolation (exact
control). Analysis: every table through `forcechains.fss.analyse`. Figures (forcechains.figures):
a packing with its force network, clusters at three thresholds, the collapse, P(F/<F>). Report:
report.md, report.html (self-contained), results.json and tables.h5 (the tables and packings the
report used). The output directory is built in a temporary sibling and renamed at the end, so a
failure leaves no partial directory. Full mode runs the study spec (forcechains/data/study.toml,
or --spec) through the batch job (forcechains.batch.ensemble) into a job file next to DIR, which a rerun
resumes; --from analyses an existing file instead.
"""
from __future__ import annotations

import base64
import datetime
import json
import math
import os
import platform
import shutil
import subprocess
import sys
import time
from dataclasses import dataclass, field

import numpy as np

from .errors import ForceChainsError, InvalidInputError

COMPARE = ("4/3", "1.6")

QUICK = {
    "md": {"sets": [{"law": "hertz", "pressure": 1e-3, "polydispersity": 0.2},
                    {"law": "hertz", "pressure": 1e-2, "polydispersity": 0.2}],
           "n_particles": 2000, "count": 12, "levels": 4, "seed": 2006},
    "snooker": {"rows": [10, 14, 20, 28], "n_samples": 300, "burn_in": 200, "n_chains": 4, "pilot_sweeps": 500,
                "seed": 1},
    "qmodel": {"widths": [8, 16, 32, 64], "n_samples": 300, "seed": 1},
    "percolation": {"lattice": "triangular", "sizes": [16, 32, 64], "samples": 400, "seed": 0},
    "bootstrap": 40,
}

# Reference values (value, error); error 0 = exact. fc None: the paper gives no single value.
PAPER = {
    "md": {"phi": (0.89, 0.01), "nu": (1.6, 0.1), "fc": None,
           "source": "the paper (MD packings; f_c 1.3-1.6 depending on p and d)"},
    "snooker": {"phi": (0.89, 0.01), "nu": (1.6, 0.1), "fc": None,
                "source": "the paper (flat ensemble: same class as MD)"},
    "qmodel": {"phi": (0.69, 0.01), "nu": (3.1, 0.1), "fc": None, "source": "the paper (scalar q-model)"},
    "percolation": {"phi": (43 / 48, 0.0), "nu": (4 / 3, 0.0), "fc": None, "source": "2D percolation, exact"},
    "control": {"phi": (43 / 48, 0.0), "nu": (4 / 3, 0.0), "fc": None,
                "source": "2D percolation, exact (shuffled forces destroy correlations)"},
}
KIND_LABEL = {"md": "MD packings", "snooker": "snooker flat ensemble", "qmodel": "q-model",
              "percolation": "bond percolation", "control": "shuffled forces"}
QUANTITIES = (("phi", "φ"), ("nu", "ν"), ("fc", "f_c"))
STUDY = os.path.join(os.path.dirname(__file__), "data", "study.toml")
ENSEMBLE = "forcechains.batch.ensemble"  # the batch job, run as `python -m`


def kind_of(name: str) -> str:
    """The data-set kind of a table name (md, snooker, control, qmodel, percolation)."""
    if name.startswith("percolation"):
        return "percolation"
    if name.endswith("_shuffled"):
        return "control"
    if name.startswith("snooker"):
        return "snooker"
    if name.startswith("qmodel"):
        return "qmodel"
    return "md"


def paper_values(name: str) -> dict:
    kind = kind_of(name)
    ref = dict(PAPER[kind])
    if kind == "percolation":
        from .sources.percolation import LATTICES, f_c_uniform

        lattice = name.split("_", 1)[1] if "_" in name else ""
        if lattice in LATTICES:
            ref["fc"] = (f_c_uniform(lattice), 0.0)
    return ref


@dataclass
class Inputs:
    tables: dict  # name -> M2Table
    packings: dict = field(default_factory=dict)  # set name -> [Packing]
    origin: dict = field(default_factory=dict)  # name -> where it came from


def _say(progress, msg):
    if progress:
        print(f"reproduce: {msg}", flush=True)


# --- checks before anything is written -------------------------------------------------------

def check_out(out, force=False):
    """Refuse an output directory that exists non-empty (unless force) or whose parent is unusable."""
    out = os.path.abspath(os.fspath(out))
    parent = os.path.dirname(out)
    if not os.path.isdir(parent):
        raise InvalidInputError(f"out: expected a directory whose parent exists, got {out!r}")
    probe = os.path.join(parent, f".{os.path.basename(out)}.probe{os.getpid()}")
    try:  # by trying: os.access says yes to root, also on /proc or a read-only mount
        os.mkdir(probe)
        os.rmdir(probe)
    except OSError as exc:
        raise InvalidInputError(f"out: expected a writable parent directory, got {parent!r} ({exc.strerror})") from None
    if os.path.exists(out):
        if not os.path.isdir(out):
            raise InvalidInputError(f"out: expected a directory, got the existing file {out!r}")
        if os.listdir(out) and not force:
            raise InvalidInputError(f"out: expected a new or empty directory, got non-empty {out!r} (use --force)")
    return out


def _check_job_complete(path):
    """Refuse a batch job file whose spec has sets with tasks not yet run (an interrupted job):
    its tables would silently hold fewer samples than the spec says."""
    from .errors import SchemaError
    from .io.tasks import read_job

    try:
        job = read_job(path)
    except SchemaError:
        return  # not a job file: a tables file
    if job is None:
        return
    missing = []
    for kind, sets in job["spec"].items():
        if not isinstance(sets, list):
            continue
        for p in sets:
            if not isinstance(p, dict) or "name" not in p or "count" not in p:
                continue
            n = sum(1 for t in job["done"] if t.startswith(f"{kind}/{p['name']}/"))
            if n < int(p["count"]):
                missing.append(f"{p['name']} ({n} of {p['count']} tasks)")
    if missing:
        more = f" and {len(missing) - 3} more" if len(missing) > 3 else ""
        raise InvalidInputError(f"from: expected a finished job file, got {path!r} missing tasks of "
                                f"{', '.join(missing[:3])}{more} (resume it: python -m forcechains.batch.ensemble SPEC --out FILE)")


def read_inputs(path) -> Inputs:
    """Tables (and packings) of an existing HDF5 file: a reproduce tables.h5, a sweep or a batch job file."""
    from .io import open_store, read_packing
    from .io.store import group_names
    from .io.sweeps import HDF5_MAGIC, read_tables

    path = os.fspath(path)
    if not os.path.isfile(path):
        raise InvalidInputError(f"from: expected an existing HDF5 file, got {path!r}")
    with open(path, "rb") as fh:
        if fh.read(8) != HDF5_MAGIC:
            raise InvalidInputError(f"from: expected an HDF5 file, got {path!r} (not HDF5)")
    _check_job_complete(path)
    with open_store(path) as f:
        tables = read_tables(f) if "tables" in f else {}
        if not tables and "job" in f:
            from .io.tasks import tables_from_tasks

            tables = tables_from_tasks(f)
        if not tables:
            raise InvalidInputError(f"from: expected m2 tables in {path!r}, got none")
        packings = {}
        if "packings" in f:
            for s in group_names(f, "packings"):
                if s in tables:
                    keys = group_names(f, f"packings/{s}")[:FIGURE_PACKINGS]  # all the figures and tables.h5 use
                    packings[s] = [read_packing(f, f"packings/{s}/{k}") for k in keys]
    return Inputs(tables, packings, {name: path for name in tables})


CONTROL_SET = "hertz_p1e-02_d0.20"  # the MD set (by name prefix) whose shuffled control the full study adds


def control_tables(job, progress=True) -> dict:
    """The shuffled-force controls of a finished study job, which its task groups do not hold.

    The snooker chains are run again from the job's spec (tasks.tables_of_spec with shuffle: the
    same seeds, so the unshuffled tables equal the job's, and the forces of every sample
    shuffled over its bonds); the packings of the MD sets named CONTROL_SET... get their forces
    shuffled over their bonds by io.tasks.tables_from_store on the job's grid: the path and seeds
    of `forcechains sweep JOB --control shuffled`. Returns {name: M2Table}.
    """
    from .io import open_store
    from .io.store import group_names
    from .io.tasks import read_job, tables_from_store
    from .spec import spec_from_dict
    from .tasks import tables_of_spec

    t0 = time.perf_counter()
    recorded = read_job(job)["spec"]
    spec = spec_from_dict(recorded)
    out = {}
    if recorded.get("snooker"):
        only = spec_from_dict({k: v for k, v in recorded.items() if k not in ("packings", "qmodel", "percolation")})
        _, shuffled = tables_of_spec(only, shuffle=True)
        out.update(shuffled)
    with open_store(job) as f:
        sets = [s for s in group_names(f, "packings") if s.startswith(CONTROL_SET)]
        if sets:
            out.update(tables_from_store(f, spec.f_grid, sets=sets, control="shuffled", seed=spec.seed)[0])
    _say(progress, f"[data] shuffled-force controls {', '.join(sorted(out)) or 'none'} "
                   f"({time.perf_counter() - t0:.1f} s)")
    return out


# --- data ------------------------------------------------------------------------------------

def _md_names(cfg):
    from .io import set_name

    return [set_name(s["law"], s["pressure"], s["polydispersity"], cfg["n_particles"]) for s in cfg["sets"]]


def md_recipe_matches(path, cfg) -> bool:
    """True when the store at `path` holds exactly the MD sets of `cfg` (law, p, d, N, count, levels, seeds)."""
    from .io import open_store
    from .io.store import group_names, read_group

    try:
        with open_store(path) as f:
            for q, (name, spec) in enumerate(zip(_md_names(cfg), cfg["sets"])):
                if f"packings/{name}" not in f or f"tables/{name}" not in f:
                    return False
                idx = group_names(f, f"packings/{name}")
                if len(idx) != cfg["count"]:
                    return False
                if int(f[f"tables/{name}"].attrs["n_sizes"]) != cfg["levels"]:
                    return False
                for k, i in enumerate(idx):
                    params = read_group(f, f"packings/{name}/{i}")[1].get("params", {})
                    want = {"law": spec["law"], "n_particles": cfg["n_particles"], "seed": cfg["seed"] + 1000 * q + k}
                    if any(params.get(key) != v for key, v in want.items()):
                        return False
                    if not (math.isclose(params.get("pressure", -1), spec["pressure"], rel_tol=1e-12)
                            and math.isclose(params.get("polydispersity", -1), spec["polydispersity"], rel_tol=1e-12)):
                        return False
    except (ForceChainsError, OSError, KeyError):
        return False
    return True


def _with_shapes(table, packings, levels):
    """The table with the shape of every halving level (periodic 1:1, open 2:1, open 1:1, ...) when it has none.

    Tables of stores written before shapes were recorded mix the families silently; the shapes
    follow from the recipe alone (square periodic cells, sizes = levels in increasing order).
    """
    from dataclasses import replace

    from .subsystems import level_shapes

    if table.aspect is not None or not packings or table.sizes.shape[0] != levels:
        return table
    L = float(packings[0].box_length)
    aspect, periodic = level_shapes(np.array([L, L]), True, levels)
    return replace(table, aspect=aspect[::-1].copy(), periodic=periodic[::-1].copy())


def build_quick(workdir, cfg=QUICK, progress=True) -> Inputs:
    """Compute every data set of the quick study; MD reuses the shipped ensemble when its recipe matches."""
    from .data import SHIPPED, build_ensemble
    from .sources.percolation import percolation_table
    from .sources.qmodel import qmodel_table
    from .sources.snooker import pilot_thin, snooker_table

    md = cfg["md"]
    if SHIPPED.exists() and md_recipe_matches(SHIPPED, md):
        source = str(SHIPPED)
        _say(progress, f"[data] MD: reusing the shipped ensemble {SHIPPED.name} (recipe matches)")
    else:
        source = os.path.join(workdir, "md_ensemble.h5")
        _say(progress, f"[data] MD: building {len(md['sets'])} sets x {md['count']} packings x "
                       f"{md['n_particles']} grains, {md['levels']} halving levels")
        build_ensemble(source, sets=md["sets"], n_particles=md["n_particles"], count=md["count"],
                       levels=md["levels"], seed=md["seed"], progress=progress)
    got = read_inputs(source)
    names = _md_names(md)
    inputs = Inputs({n: _with_shapes(got.tables[n], got.packings.get(n, []), md["levels"]) for n in names},
                    {n: got.packings.get(n, []) for n in names}, {n: source for n in names})

    sn = cfg["snooker"]
    thin = {}
    for n in sn["rows"]:
        thin[n], _ = pilot_thin(n, sn["burn_in"], sn["seed"], sweeps=sn["pilot_sweeps"])
    _say(progress, f"[data] snooker: rows {sn['rows']}, {sn['n_chains']} chains x {sn['n_samples']} samples, "
                   f"thin from a pilot chain {thin} sweeps, with the shuffled control")
    for t in snooker_table(sn["rows"], sn["n_samples"], thin, sn["burn_in"], sn["n_chains"], sn["seed"], shuffle=True):
        inputs.tables[t.set_name] = t
        inputs.origin[t.set_name] = "computed"
    qm = cfg["qmodel"]
    _say(progress, f"[data] q-model: widths {qm['widths']}, {qm['n_samples']} samples each")
    t = qmodel_table(qm["widths"], qm["n_samples"], qm["seed"])
    inputs.tables[t.set_name], inputs.origin[t.set_name] = t, "computed"
    pc = cfg["percolation"]
    _say(progress, f"[data] percolation: {pc['lattice']} L = {pc['sizes']}, {pc['samples']} samples each")
    t = percolation_table(pc["lattice"], pc["sizes"], pc["samples"], seed=pc["seed"])
    inputs.tables[t.set_name], inputs.origin[t.set_name] = t, "computed"
    return inputs


def write_inputs(path, inputs: Inputs, provenance: dict):
    """tables.h5: every table the report used, and the MD packings its figures used (FIGURE_PACKINGS per set)."""
    from .io import open_store, write_packing
    from .io.sweeps import write_table

    with open_store(path, "a") as f:
        for name in sorted(inputs.tables):
            write_table(f, inputs.tables[name], provenance=dict(provenance, origin=inputs.origin.get(name, "")))
        for s, packs in sorted(inputs.packings.items()):
            for k, p in enumerate(packs):
                write_packing(f, s, k, p)


# --- analysis --------------------------------------------------------------------------------

def _analyse_one(name, table, bootstrap, seed):
    """fss.analyse of one table: (name, to_dict or {'error': ...}, the Analysis or None, seconds)."""
    from . import fss

    t0 = time.perf_counter()
    try:
        a = fss.analyse(table, bootstrap=bootstrap, rng=seed, compare=list(COMPARE))
    except ForceChainsError as exc:
        return name, {"error": str(exc)}, None, time.perf_counter() - t0
    return name, a.to_dict(), a, time.perf_counter() - t0


def analyse_all(tables, bootstrap, seed, progress=True, workers=1):
    """Every table through fss.analyse (rng=seed, COMPARE), on `workers` processes.

    Each analysis has its own seed, so the results do not depend on `workers`.
    Returns ({name: Analysis.to_dict() or {'error': ...}}, {name: Analysis} of those that ran).
    """
    out, objects = {}, {}

    def record(name, d, a, seconds):
        out[name] = d
        if a is not None:
            objects[name] = a
        msg = d.get("error") or (f"phi {_fmt(d['phi'])}, nu {_fmt(d['nu'])}, f_c {_fmt(d['fc'])}, "
                                 f"converged {d['converged']}")
        _say(progress, f"[analysis] {name}: {msg} ({seconds:.1f} s)")

    names = sorted(tables)
    if workers <= 1 or len(names) <= 1:
        for name in names:
            record(*_analyse_one(name, tables[name], bootstrap, seed))
    else:
        import concurrent.futures
        import multiprocessing

        # fork: the workers inherit the loaded package and need no re-import of the caller's script
        method = "fork" if "fork" in multiprocessing.get_all_start_methods() else "spawn"
        with concurrent.futures.ProcessPoolExecutor(min(workers, len(names)),
                                                    mp_context=multiprocessing.get_context(method)) as pool:
            jobs = [pool.submit(_analyse_one, n, tables[n], bootstrap, seed) for n in names]
            for job in concurrent.futures.as_completed(jobs):
                record(*job.result())
    return {n: out[n] for n in names}, {n: objects[n] for n in names if n in objects}


def universal_names(results) -> list[str]:
    """The tables of the universal collapse (paper Fig. 3): the MD sets, then the snooker ensemble,
    each where its own analysis ran and found a collapse window (the joint collapse starts from
    each set's own); a set without a finite estimate still joins the joint collapse, and the
    combination of exponents leaves it out."""
    ok = [n for n in sorted(results) if "error" not in results[n] and results[n].get("collapse") is not None]
    return [n for n in ok if kind_of(n) == "md"] + [n for n in ok if kind_of(n) == "snooker"]


def analyse_universal(tables, objects, results, bootstrap, seed, progress=True):
    """fss.analyse_universal of universal_names (reusing the per-set analyses): (to_dict, the object),
    or ({'error': ...}, None) when fewer than two sets qualify or the joint fit fails."""
    from . import fss

    names = universal_names(results)
    left = [n for n in sorted(results) if kind_of(n) in ("md", "snooker") and n not in names]
    if len(names) < 2:
        return {"error": f"expected at least 2 analysed MD or snooker tables with a collapse, got {len(names)}",
                "sets": names, "left_out": left}, None
    t0 = time.perf_counter()
    try:
        u = fss.analyse_universal([tables[n] for n in names], bootstrap=bootstrap, rng=seed, compare=list(COMPARE),
                                  analyses=[objects[n] for n in names])
    except ForceChainsError as exc:
        return {"error": str(exc), "sets": names}, None
    d = u.to_dict()
    d["left_out"] = left  # MD or snooker tables without a collapse window of their own
    _say(progress, f"[analysis] universal ({len(names)} sets): phi {_fmt(d['phi'])}, nu {_fmt(d['nu'])}, "
                   f"joint S {_fmt(d.get('quality'), 2)}, converged {d['converged']} ({time.perf_counter() - t0:.1f} s)")
    return d, u


def _finite(v):
    return v is not None and isinstance(v, (int, float)) and math.isfinite(v)


def table_rows(tables, results) -> list[dict]:
    """One row per quantity and data set: paper value, ours (value, stat, sys, total), sigma, sizes, converged."""
    rows = []
    for name in sorted(tables):
        t, d = tables[name], results[name]
        ref = paper_values(name)
        n_units = [len(np.unique(g)) for g in t.groups] if t.groups is not None else None
        n_samples = [a.shape[0] for a in t.samples] if t.samples is not None else None
        sizes = f"N = {t.sizes[0]:.0f} … {t.sizes[-1]:.0f} ({t.sizes.shape[0]} sizes)"
        if n_samples:
            sizes += f"; {min(n_samples)}–{max(n_samples)} samples"
        if n_units:
            sizes += f", {min(n_units)}–{max(n_units)} units per size"
        for q, _ in QUANTITIES:
            row = {"set": name, "kind": kind_of(name), "quantity": q, "paper": None, "paper_err": None,
                   "paper_source": ref["source"], "sizes": sizes, "n_samples": n_samples, "n_units": n_units}
            if ref.get(q) is not None:
                row["paper"], row["paper_err"] = ref[q]
            if "error" in d:
                row.update(value=None, stat=None, sys=None, total=None, sigma=None, converged=False, error=d["error"])
            else:
                row.update(value=d[q], stat=d[f"{q}_err"], sys=d[f"{q}_sys"], total=d[f"{q}_total_err"],
                           converged=bool(d["converged"]))
                row["sigma"] = None
                if row["paper"] is not None and _finite(row["value"]) and _finite(row["total"]):
                    scale = math.hypot(row["total"], row["paper_err"])
                    row["sigma"] = (row["value"] - row["paper"]) / scale if scale > 0 else None
            rows.append(row)
    return rows


def universal_rows(universal) -> list[dict]:
    """The report rows of the universal analysis (phi, nu), against the paper's MD values."""
    if not universal or "error" in universal:
        return []
    ref = PAPER["md"]
    names = [row["set"] for row in universal.get("sets", [])]
    rows = []
    for q in ("phi", "nu"):
        row = {"set": f"universal: {len(names)} sets (MD + snooker)", "kind": "universal", "quantity": q,
               "paper": ref[q][0], "paper_err": ref[q][1], "paper_source": ref["source"],
               "sizes": ", ".join(names), "n_samples": None, "n_units": None,
               "value": universal[q], "stat": universal[f"{q}_err"], "sys": universal[f"{q}_sys"],
               "total": universal[f"{q}_total_err"], "converged": bool(universal["converged"]), "sigma": None}
        if _finite(row["value"]) and _finite(row["total"]):
            scale = math.hypot(row["total"], row["paper_err"])
            row["sigma"] = (row["value"] - row["paper"]) / scale if scale > 0 else None
        rows.append(row)
    return rows


# --- figures ---------------------------------------------------------------------------------

FIGURE_PACKINGS = 20  # packings per set whose networks the figures use (Fig. 1, 2 and P(F))


def _md_networks(inputs):
    from .contacts import find_contacts

    return {s: [find_contacts(p) for p in packs] for s, packs in inputs.packings.items() if packs}


def _set_title(name):
    parts = name.split("_")
    if len(parts) >= 4 and parts[1].startswith("p") and parts[2].startswith("d") and parts[3].startswith("n"):
        p = float(parts[1][1:])
        return f"{parts[0].capitalize()}, p = {p:.0e}, d = {parts[2][1:]}"
    return name


def _drift_rows(d):
    """{quantity: [(estimator, n_min, value, stat)]} of one analysis dict (phi, nu): each estimator's
    and the collapse's refits with the smallest sizes dropped (largest size kept)."""
    out = {}

    def add(name, quantity, rows, value_key="value", stat_key="stat"):
        rows = [r for r in rows if _finite(r.get("n_min")) and _finite(r.get(value_key))]
        if not rows:
            return
        n_max = max(r.get("n_max") or 0 for r in rows)
        for r in rows:
            if (r.get("n_max") or 0) == n_max:
                out.setdefault(quantity, []).append((name, r["n_min"], r[value_key], r.get(stat_key)))

    for e in d.get("estimators", []):
        if e.get("available") and e["quantity"] in ("phi", "nu"):
            add(e["name"], e["quantity"], e.get("drift", []))
    for q in ("phi", "nu"):
        add("collapse", q, d.get("drift", []), q, f"{q}_err")
    return out


def make_figures(directory, inputs, results, universal=None, progress=True):
    """Draw every figure into `directory`; returns ({figure key: [png, svg]}, notes) and skips those without data.

    universal : the fss.UniversalAnalysis of universal_names(results), or None (Fig. 3 then shows
        each MD set's own collapse).
    """
    from . import figures
    from .network import LabelIndex, force_histogram

    made, notes = {}, []
    nets = _md_networks(inputs)
    md_ok = [s for s in sorted(inputs.tables) if kind_of(s) == "md" and "error" not in results[s]
             and all(_finite(results[s].get(q)) for q in ("phi", "nu", "fc"))]
    if nets:
        s = max(sorted(nets), key=lambda k: len(nets[k]))
        net = nets[s][0]
        n_grains = net.n_nodes
        title = f"{_set_title(s)}, {n_grains} grains: bond width ∝ F/⟨F⟩"
        made["fig1_packing"] = figures.save(figures.packing_figure(net, title), directory, "fig1_packing")
        _say(progress, "[figures] fig1_packing")
        fc = results[s]["fc"] if s in results and "error" not in results[s] and _finite(results[s].get("fc")) else 1.4
        fs = [round(fc - 0.5, 2), round(fc, 2), round(fc + 0.5, 2)]
        index = LabelIndex(net)
        obj = figures.clusters_figure(net, fs, [index.labels(f) for f in fs],
                                      ["below f_c", "near f_c", "above f_c"])
        made["fig2_clusters"] = figures.save(obj, directory, "fig2_clusters")
        _say(progress, "[figures] fig2_clusters")
        normal, tangential = [], []
        for s2 in sorted(nets):
            normal.append((_set_title(s2), *force_histogram(nets[s2], bins=50, f_max=6.0)))
            if all(n.tangential is not None for n in nets[s2]):
                tangential.append((_set_title(s2), *force_histogram(nets[s2], bins=50, component="tangential",
                                                                    f_max=3.0)))
        made["figS_force_distribution"] = figures.save(figures.force_distribution_figure(normal), directory,
                                                       "figS_force_distribution")
        _say(progress, "[figures] figS_force_distribution")
        if tangential:
            made["figS_tangential_distribution"] = figures.save(
                figures.force_distribution_figure(tangential, "tangential"), directory, "figS_tangential_distribution")
            _say(progress, "[figures] figS_tangential_distribution")
    else:
        notes.append("no packings in the input: Fig. 1, Fig. 2 and P(F/<F>) are not drawn")
    if universal is not None:
        names = list(universal.fit.set_names)
        curves = [(_set_title(n), inputs.tables[n], kind_of(n) == "snooker") for n in names]
        reference = next((k for k, n in enumerate(names) if n.startswith(CONTROL_SET)),
                         next((k for k, n in enumerate(names) if kind_of(n) == "md"), 0))
        made["fig3_collapse"] = figures.save(figures.universal_figure(curves, universal.fit, reference), directory,
                                             "fig3_collapse")
        _say(progress, "[figures] fig3_collapse")
    else:
        notes.append("no universal analysis (fewer than two analysed MD or snooker tables): Fig. 3 shows each MD "
                     "set's own collapse")
    if md_ok:
        md = [(_set_title(s), inputs.tables[s], results[s]["phi"], results[s]["nu"], results[s]["fc"]) for s in md_ok]
        key = "figS_collapse_sets" if universal is not None else "fig3_collapse"
        made[key] = figures.save(figures.collapse_figure(md), directory, key)
        _say(progress, f"[figures] {key}")
    elif universal is None:
        notes.append("no analysed MD table: Fig. 3 is not drawn")
    md_ran = [n for n in sorted(results) if kind_of(n) == "md" and "error" not in results[n]]
    drift_sets = sorted(md_ran, key=lambda n: not n.startswith(CONTROL_SET))[:1]  # the reference set first
    drift_sets += [n for n in sorted(results) if kind_of(n) == "percolation" and "error" not in results[n]][:1]
    rows = [(_set_title(n), _drift_rows(results[n])) for n in drift_sets]
    rows = [r for r in rows if r[1]]
    if rows:
        refs = {"nu": [("4/3", 4 / 3), ("1.6", 1.6)], "phi": [("43/48", 43 / 48)]}
        made["figS_drift"] = figures.save(figures.drift_figure(rows, refs), directory, "figS_drift")
        _say(progress, "[figures] figS_drift")
    return made, notes


CAPTIONS = {
    "fig1_packing": "Fig. 1. A packing and its force network: every bond a segment of width ∝ F/⟨F⟩.",
    "fig2_clusters": "Fig. 2. Bonds with F > f at three thresholds around the fitted f_c; the largest cluster in red.",
    "fig3_collapse": "Fig. 3. The universal collapse: B N^{−φ} m2 against A (f − f_c) N^{1/(2ν)} for every size "
                     "of every MD set (colours) and the snooker flat ensemble (black), common φ and ν, per set "
                     "f_c, A, B (fss.analyse_universal); right, m2(f, N) of one MD set uncollapsed.",
    "figS_collapse_sets": "Supplementary. Each MD set on its own: m2(f, N) (left) and N^{−φ} m2 against "
                          "(f − f_c) N^{1/(2ν)} at that set's own estimate (right).",
    "figS_force_distribution": "Supplementary. P(F_n/⟨F_n⟩) of the MD packings, log-linear.",
    "figS_tangential_distribution": "Supplementary. P(|F_t|/⟨F_n⟩) of the frictional MD packings, log-linear.",
    "figS_drift": "Supplementary. Each estimator's ν and φ against the smallest size kept (the size drift), "
                  "for the reference MD set (Hertz, p = 1e-2, d = 0.2, where present) and a percolation control; "
                  "dashed: 4/3 and 1.6 (ν), 43/48 (φ).",
}


# --- report ----------------------------------------------------------------------------------

def _fmt(v, digits=3):
    return "—" if not _finite(v) else f"{v:.{digits}f}"


def _ours(r):
    if r.get("error"):
        return f"failed: {r['error']}"
    return f"{_fmt(r['value'])} (stat {_fmt(r['stat'])}, sys {_fmt(r['sys'])}, total {_fmt(r['total'])})"


def _paper(r):
    if r["paper"] is None:
        return "—"
    return f"{r['paper']:.4g}" + (" (exact)" if r["paper_err"] == 0 else f" ± {r['paper_err']:g}")


def _cells(r):
    sigma = "—" if r.get("sigma") is None else f"{r['sigma']:+.1f}"
    return [f"{dict(QUANTITIES)[r['quantity']]}", r["set"], _paper(r), _ours(r), sigma, r["sizes"],
            "yes" if r["converged"] else "no"]


HEADER = ["quantity", "data set", "paper value", "ours (stat, sys, total)", "distance (σ)", "sizes and samples",
          "converged"]


def _intro(provenance) -> str:
    """The report's opening paragraph (plain text)."""
    text = (f"Mode: {provenance['mode']}. Every table analysed by forcechains.fss.analyse "
            f"({provenance['bootstrap']} bootstrap replicas, seed {provenance['seed']}); the universal rows "
            "combine the MD and snooker sets (fss.analyse_universal). Distance = (ours − paper) / "
            "√(total² + paper error²).")
    if provenance["mode"] == "quick":
        text += " Quick sizes are far below the paper's: the numbers test the pipeline, not the physics."
    return text


def _why(results, universal) -> list[str]:
    """'name: reason' for every analysis that failed or did not converge."""
    out = []
    for name, d in sorted(results.items()):
        if d.get("error"):
            out.append(f"{name}: {d['error']}")
        elif not d["converged"]:
            out.append(f"{name}: " + "; ".join(d["diagnostics"]))
    if universal and universal.get("error"):
        out.append(f"universal: {universal['error']}")
    elif universal and not universal["converged"]:
        out.append("universal: " + "; ".join(universal["diagnostics"]))
    if universal and universal.get("left_out"):
        out.append(f"universal: left out (no collapse window of their own): {', '.join(universal['left_out'])}")
    return out


def report_markdown(rows, results, made, notes, provenance, universal=None) -> str:
    lines = ["# forcechains reproduce: Ostojic, Somfai & Nienhuis, Nature 439, 828 (2006)", "",
             _intro(provenance).replace("forcechains.fss.analyse ", "`forcechains.fss.analyse` "), "",
             "| " + " | ".join(HEADER) + " |", "|" + "---|" * len(HEADER)]
    lines += ["| " + " | ".join(c.replace("|", "/") for c in _cells(r)) + " |" for r in rows]
    lines += ["", "## Why not converged", ""] + [f"- {w}" for w in _why(results, universal)]
    lines += ["", "## Distance of ν from 4/3 and 1.6 (total σ)", ""]
    for name, d in sorted(results.items()) + ([("universal", universal)] if universal and not universal.get("error")
                                               else []):
        if not d.get("error"):
            lines.append(f"- {name}: " + ", ".join(f"ν = {c['reference']:.4g}: {_fmt(c['sigma'], 1)} σ"
                                                  for c in d["compare"]))
    lines += ["", "## Figures", ""]
    for key, paths in made.items():
        lines += [f"![{key}]({os.path.basename(paths[0])})", "", CAPTIONS[key] + f" ([SVG]({os.path.basename(paths[1])}))", ""]
    lines += [f"- {n}" for n in notes]
    lines += ["", "## Provenance", "", "```json", json.dumps(provenance, indent=2, sort_keys=True), "```", ""]
    return "\n".join(lines)


def report_html(rows, results, made, notes, provenance, universal=None) -> str:
    from html import escape

    head = "".join(f"<th>{escape(h)}</th>" for h in HEADER)
    body = "".join("<tr>" + "".join(f"<td>{escape(c)}</td>" for c in _cells(r)) + "</tr>" for r in rows)
    figs = []
    for key, paths in made.items():
        with open(paths[0], "rb") as fh:
            data = base64.b64encode(fh.read()).decode("ascii")
        figs.append(f'<figure><img alt="{key}" src="data:image/png;base64,{data}">'
                    f"<figcaption>{escape(CAPTIONS[key])}</figcaption></figure>")
    why = "".join(f"<li>{escape(w)}</li>" for w in _why(results, universal))
    style = ("body{font-family:sans-serif;max-width:1200px;margin:2em auto;padding:0 1em}"
             "table{border-collapse:collapse;font-size:0.9em}td,th{border:1px solid #bbb;padding:3px 6px;"
             "text-align:left}th{background:#eee}img{max-width:100%}figure{margin:2em 0}pre{background:#f6f6f6;"
             "padding:1em;overflow:auto}")
    return (f"<!DOCTYPE html><html><head><meta charset='utf-8'><title>forcechains reproduce</title>"
            f"<style>{style}</style></head><body>"
            f"<h1>forcechains reproduce: Ostojic, Somfai &amp; Nienhuis, Nature 439, 828 (2006)</h1>"
            f"<p>{escape(_intro(provenance))}</p><table><tr>{head}</tr>{body}</table>"
            f"<h2>Why not converged</h2><ul>{why}</ul><h2>Figures</h2>{''.join(figs)}"
            f"<ul>{''.join(f'<li>{escape(n)}</li>' for n in notes)}</ul>"
            f"<h2>Provenance</h2><pre>{escape(json.dumps(provenance, indent=2, sort_keys=True))}</pre>"
            f"</body></html>")


def _provenance(mode, options, cfg, wall):
    from . import __version__

    return {
        "package": "forcechains", "version": __version__, "mode": mode, "options": options,
        "recipe": cfg, "bootstrap": options["bootstrap"], "seed": options["seed"], "compare": list(COMPARE),
        "wall_time_s": wall, "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        "machine": {"platform": platform.platform(), "python": platform.python_version(),
                    "processor": platform.processor() or platform.machine(), "cpus": os.cpu_count(),
                    "node": platform.node()},
    }


# --- full mode: the study through the batch job -----------------------------------------------

def job_path(out) -> str:
    """The study's job file for output directory `out`: a sibling `<out>.job.h5`, kept for resuming."""
    return os.path.abspath(os.fspath(out)).rstrip(os.sep) + ".job.h5"


def job_command(spec, job, ranks) -> list:
    """The batch-job command line (python -m ENSEMBLE), under mpiexec for ranks > 1."""
    cmd = [sys.executable, "-m", ENSEMBLE, spec, "--out", job, "--extend"]
    if ranks == 1:
        return cmd
    mpiexec = shutil.which("mpiexec") or shutil.which("mpirun")
    if mpiexec is None:
        raise InvalidInputError(f"ranks: expected mpiexec on PATH for {ranks} ranks, got none (pip install mpi4py mpich, or --ranks 1)")
    return [mpiexec, "-n", str(ranks), *cmd]


def run_study(spec, job, ranks, progress=True) -> dict:
    """Run (or resume) the study's batch job into `job`; its progress lines (done, ETA) are passed on.

    Returns the job's end summary (tasks done, failed, wall time). A job that exits non-zero
    raises ForceChainsError with its last line; rerunning resumes it.
    """
    summary_path = job + ".summary.json"
    cmd = job_command(spec, job, ranks) + ["--summary-json", summary_path, "--progress-interval", "30"]
    _say(progress, f"[job] {' '.join(cmd)}")
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    last = ""
    for line in proc.stdout:
        last = line.rstrip() or last
        _say(progress, f"[job] {line.rstrip()}")
    if proc.wait() != 0:
        raise ForceChainsError(f"batch job: expected exit code 0, got {proc.returncode} ({last}); rerun to resume")
    with open(summary_path) as fh:
        summary = json.load(fh)
    os.remove(summary_path)
    return summary


# --- the pipeline ----------------------------------------------------------------------------

def run(out, *, quick=False, from_file=None, force=False, bootstrap=None, seed=0, progress=True,
        ranks=1, spec=None) -> dict:
    """Run the pipeline into the directory `out`; returns the results.json object.

    quick : compute the QUICK data sets in process
    from_file : HDF5 file with m2 tables (and optionally packings) to reuse instead of computing
    otherwise (full mode): run `spec` (default STUDY) through the batch job on `ranks` ranks into
        job_path(out), resuming what an earlier run left, then analyse that file
    force : replace an existing non-empty `out`
    bootstrap : replicas per analysis (default QUICK['bootstrap'] in quick mode, 200 otherwise)
    """
    from . import _check
    from .spec import load_spec

    t0 = time.perf_counter()
    ranks = _check.integer("ranks", ranks, minimum=1)
    if spec is not None and (quick or from_file is not None):
        raise InvalidInputError(f"spec: expected --spec only in full mode (no --quick, no --from), got {spec!r}")
    out = check_out(out, force)
    if bootstrap is None:
        bootstrap = QUICK["bootstrap"] if quick else 200
    if int(bootstrap) < 1:
        raise InvalidInputError(f"bootstrap: expected at least 1 replica, got {bootstrap}")
    inputs = read_inputs(from_file) if from_file is not None else None  # bad input fails before any write
    job = None
    if not quick and from_file is None:
        spec = os.path.abspath(os.fspath(spec or STUDY))
        load_spec(spec)  # a bad spec fails here, in one line, before the job starts
        job = job_path(out)
        summary = run_study(spec, job, ranks, progress)
        _say(progress, f"[job] {summary.get('done', 0)} tasks done this run, {summary.get('failed', 0)} failed, "
                       f"{summary.get('done_before', 0)} done before; job file {job}")
        inputs = read_inputs(job)
        inputs.tables.update(control_tables(job, progress))
    parent, name = os.path.split(out)
    tmp = os.path.join(parent, f".{name}.tmp{os.getpid()}")
    if os.path.exists(tmp):
        shutil.rmtree(tmp)
    os.mkdir(tmp)
    try:
        mode = "quick" if quick else "full"
        if quick and from_file is None:
            cfg = QUICK
        elif job is not None:
            cfg = {"spec": spec, "job": job, "ranks": ranks, "job_summary": summary}
        else:
            cfg = {"from": os.path.abspath(from_file)}
        if inputs is None:
            inputs = build_quick(tmp, QUICK, progress)
            md_tmp = os.path.join(tmp, "md_ensemble.h5")
            if os.path.exists(md_tmp):
                os.remove(md_tmp)  # its tables and packings go into tables.h5
        else:
            _say(progress, f"[data] {len(inputs.tables)} tables from {job or from_file}")
        options = {"quick": bool(quick), "from": None if from_file is None else os.path.abspath(from_file),
                   "force": bool(force), "bootstrap": int(bootstrap), "seed": int(seed)}
        results, analyses = analyse_all(inputs.tables, int(bootstrap), int(seed), progress, workers=ranks)
        universal, u_obj = analyse_universal(inputs.tables, analyses, results, int(bootstrap), int(seed), progress)
        rows = table_rows(inputs.tables, results) + universal_rows(universal)
        made, notes = make_figures(tmp, inputs, results, u_obj, progress)
        if job is not None and (summary.get("failed") or summary.get("failed_before")):
            notes.append(f"the batch job has failed tasks ({summary.get('failed', 0)} this run, "
                         f"{summary.get('failed_before', 0)} before); the tables leave them out")
        provenance = _provenance(mode, options, cfg, round(time.perf_counter() - t0, 2))
        write_inputs(os.path.join(tmp, "tables.h5"), inputs, {"reproduce": mode, "version": provenance["version"]})
        doc = {"provenance": provenance, "rows": rows, "sets": results, "universal": universal,
               "figures": {k: [os.path.basename(p) for p in v] for k, v in made.items()}, "notes": notes}
        with open(os.path.join(tmp, "results.json"), "w") as fh:
            json.dump(doc, fh, indent=1, sort_keys=True)
        with open(os.path.join(tmp, "report.md"), "w") as fh:
            fh.write(report_markdown(rows, results, made, notes, provenance, universal))
        with open(os.path.join(tmp, "report.html"), "w") as fh:
            fh.write(report_html(rows, results, made, notes, provenance, universal))
        if os.path.exists(out):
            shutil.rmtree(out)  # empty, or --force
        os.rename(tmp, out)
    finally:
        if os.path.exists(tmp):
            shutil.rmtree(tmp, ignore_errors=True)
    wall = time.perf_counter() - t0
    _say(progress, f"wrote {out} ({', '.join(sorted(os.listdir(out)))}) in {wall:.1f} s")
    if progress:
        sys.stdout.flush()
    return doc
