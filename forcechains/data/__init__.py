"""The default ensemble the explorer opens when no file is given, built with the library itself.

`build_ensemble` makes packings (forcechains.packing), their contact networks, the subsystem
pieces by halving and the m2 tables (forcechains.network), and writes them into one store
(/packings/<set>/<index> and the m2 tables). `default_ensemble` builds a small one once into the
user cache directory (``$XDG_CACHE_HOME/forcechains`` or ``~/.cache/forcechains``) with a
progress bar, and reuses it afterwards. Units: those of the packings (docs/science.md, Packings).
"""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from .. import _check
from ..errors import ForceChainsError, InvalidInputError

DEFAULT_SETS = (
    {"law": "hertz", "pressure": 1e-3, "polydispersity": 0.2},
    {"law": "hertz", "pressure": 1e-2, "polydispersity": 0.2},
)
DEFAULT_RECIPE = {"n_particles": 2000, "count": 12, "levels": 4, "seed": 2006}
_VERSION = 1  # bump when the recipe changes: a new cache file is built


def cache_dir() -> Path:
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "forcechains"


def _progress(total, enabled, desc):
    if not enabled:
        return None
    from tqdm import tqdm

    return tqdm(total=total, desc=desc, unit="packing", leave=True)


def build_ensemble(path, *, sets=DEFAULT_SETS, n_particles=2000, count=12, levels=4, seed=0, f_grid=None,
                   progress=False, desc="building the ensemble"):
    """Write `count` packings per parameter set and their m2 tables into a new store at `path`.

    Parameters
    ----------
    path : output file (must not exist)
    sets : dicts with law, pressure, polydispersity (units of docs/science.md, Packings)
    n_particles, count : grains per packing, packings per set
    levels : subsystem sizes by halving (1 = the periodic cell only)
    seed : packing k of set q uses seed + 1000 q + k
    f_grid : common threshold grid in units of <F> (default the library's)
    progress : show a tqdm bar on stderr (labelled `desc`)

    Returns the path. The packings' contact networks are swept per piece; pieces of one packing
    share a bootstrap group.
    """
    from ..contacts import find_contacts
    from ..io import open_store, set_name, write_packing
    from ..io.sweeps import write_table
    from ..network import DEFAULT_F_GRID, ensemble_table, sweep
    from ..packing import make_packing
    from ..subsystems import halve, level_shapes

    path = os.fspath(path)
    n_particles = _check.integer("n_particles", n_particles, minimum=2)
    count = _check.integer("count", count, minimum=1)
    levels = _check.integer("levels", levels, minimum=1, maximum=8)
    grid = DEFAULT_F_GRID if f_grid is None else _check.array("f_grid", f_grid, np.float64, (None,))
    if os.path.exists(path):
        raise InvalidInputError(f"path: expected a new file, got existing {path!r}")
    bar = _progress(len(sets) * count, progress, desc)
    with open_store(path, "a") as f:
        for q, spec in enumerate(sets):
            name = set_name(spec["law"], spec["pressure"], spec["polydispersity"], n_particles)
            per_size = [[] for _ in range(levels)]
            groups = [[] for _ in range(levels)]
            shapes = None
            for k in range(count):
                packing = make_packing(n_particles, spec["pressure"], spec["polydispersity"], law=spec["law"],
                                       seed=seed + 1000 * q + k)
                write_packing(f, name, k, packing)
                network = find_contacts(packing)
                if shapes is None:  # periodic square cells: one shape per level
                    shapes = level_shapes(network.box, network.periodic, levels)
                pieces = halve(network, levels=levels) if levels > 1 else [[network]]
                for level, level_pieces in enumerate(pieces):
                    size = levels - 1 - level  # sizes increase: the smallest pieces first
                    per_size[size].extend(sweep(p) for p in level_pieces)
                    groups[size].extend([k] * len(level_pieces))
                if bar is not None:
                    bar.update(1)
            table = ensemble_table(per_size, grid, groups=[np.asarray(g) for g in groups], set_name=name,
                                   aspect=shapes[0][::-1], periodic=shapes[1][::-1])
            write_table(f, table)
    if bar is not None:
        bar.close()
    return path


SHIPPED = Path(__file__).with_name("default_ensemble.h5")  # built by default_ensemble() with this recipe


def default_ensemble(progress=True) -> str:
    """Path of the default ensemble: the copy shipped with the package, else built once and cached.

    The build takes about a minute on one core (DEFAULT_SETS x DEFAULT_RECIPE).
    """
    if SHIPPED.exists():
        return str(SHIPPED)
    target = cache_dir() / f"default_ensemble_v{_VERSION}.h5"
    if target.exists():
        return str(target)
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = target.with_suffix(f".tmp{os.getpid()}.h5")
    if tmp.exists():
        tmp.unlink()
    try:
        build_ensemble(tmp, sets=DEFAULT_SETS, progress=progress, desc=f"building the default ensemble ({target})",
                       **DEFAULT_RECIPE)
        os.replace(tmp, target)  # a crash leaves no half file under the final name
    finally:
        if tmp.exists():
            tmp.unlink()
    return str(target)


ESTIMATE_BOOTSTRAP = 20  # the explorer's default auto-fit: pressing it reproduces the stored estimate


SAMPLE_BITS = 12  # mantissa bits kept of the per-sample m2 in the default file: relative error <= 2^-12


def round_samples(table, bits=SAMPLE_BITS):
    """The table with its per-sample m2 rounded to `bits` mantissa bits (float32), which makes the
    stored file compress to about two thirds; a relative change <= 2^-bits, far below the
    sample-to-sample scatter of m2."""
    from dataclasses import replace

    if table.samples is None:
        return table
    mask = np.uint32((0xFFFFFFFF << (23 - bits)) & 0xFFFFFFFF)
    half = np.uint32(1 << (22 - bits))  # round to nearest, not towards zero

    def rounded(a):
        u = np.asarray(a, np.float32).view(np.uint32)
        return ((u + half) & mask).view(np.float32).astype(np.float64)

    return replace(table, samples=tuple(rounded(a) for a in table.samples))


def crop_thresholds(table, f_min, f_max):
    """The table on the thresholds f_min <= f <= f_max only (per-sample spanning thresholds kept)."""
    from dataclasses import replace

    keep = (table.f >= f_min - 1e-12) & (table.f <= f_max + 1e-12)
    if keep.sum() < 2:
        raise InvalidInputError(f"f_range: expected at least 2 thresholds of {table.set_name!r} in "
                                f"[{f_min}, {f_max}], got {int(keep.sum())}")
    samples = None if table.samples is None else tuple(a[:, keep] for a in table.samples)
    return replace(table, f=table.f[keep], m2=table.m2[:, keep], m2_err=table.m2_err[:, keep], samples=samples)


def build_default(source, path, *, packings_per_set=1, f_range=(0.5, 2.5), bootstrap=ESTIMATE_BOOTSTRAP,
                  progress=False):
    """Write the explorer's default file from a study: every m2 table, a few packings, the estimates.

    source : an HDF5 file with m2 tables (a `forcechains reproduce` tables.h5, a sweep or a batch
        job file), and packings for the sets that have them
    path : output file (must not exist); written under a temporary name and renamed at the end
    packings_per_set : the first packings of each set with packings, for the packing view
    f_range : (f_min, f_max), the thresholds kept (the transition and its tails; outside, m2
        holds nothing the collapse or the estimators use), or None for all
    bootstrap : replicas of the stored estimates (fss.analyse, rng 0, the library's window)

    Tables are stored on f_range in float32 (m2, errors, per-sample m2, f_span and s_span; about 7 significant
    digits; the per-sample m2 rounded to SAMPLE_BITS mantissa bits), so the file stays small; the estimates under /estimates/<table> (attributes phi, nu,
    f_c, x_max, S, converged, source) are computed from the stored float32 tables themselves, so
    the explorer's auto-fit with `bootstrap` replicas gives the same numbers.
    Returns the path.
    """
    from .. import fss, scaling
    from ..io import open_store, read_packing, write_packing
    from ..io.store import group_names, write_group
    from ..io.sweeps import read_tables, write_table

    path = os.fspath(path)
    packings_per_set = _check.integer("packings_per_set", packings_per_set, minimum=0)
    bootstrap = _check.integer("bootstrap", bootstrap, minimum=2)
    if os.path.exists(path):
        raise InvalidInputError(f"path: expected a new file, got existing {path!r}")
    with open_store(os.fspath(source)) as f:
        tables = read_tables(f) if "tables" in f else {}
        if not tables:
            raise InvalidInputError(f"source: expected m2 tables in {os.fspath(source)!r}, got none")
        packings = {}
        if "packings" in f:
            for s in group_names(f, "packings"):
                keys = group_names(f, f"packings/{s}")[:packings_per_set]
                packings[s] = [read_packing(f, f"packings/{s}/{k}") for k in keys]
    tmp = f"{path}.tmp{os.getpid()}"
    try:
        with open_store(tmp, "a") as f:
            for name in sorted(tables):
                table = round_samples(tables[name] if f_range is None else crop_thresholds(tables[name], *f_range))
                write_table(f, table, provenance={"source": os.path.abspath(os.fspath(source)),
                                                  "f_range": None if f_range is None else list(f_range)},
                            dtype=np.float32)
            for s, packs in sorted(packings.items()):
                for k, p in enumerate(packs):
                    write_packing(f, s, k, p)
            stored = read_tables(f)
            bar = _progress(len(stored), progress, "estimates")
            for name, table in stored.items():
                try:
                    a = fss.analyse(table, bootstrap=bootstrap, rng=0, x_max=scaling.DEFAULT_X_MAX)
                except ForceChainsError:
                    a = None  # a table the analysis refuses gets no stored estimate
                if a is not None and all(np.isfinite(v) for v in (a.phi, a.nu, a.fc)):
                    quality = a.collapse.quality if a.collapse is not None else float("nan")
                    write_group(f, f"estimates/{name}", {}, {
                        "phi": float(a.phi), "nu": float(a.nu), "f_c": float(a.fc),
                        "x_max": float(scaling.DEFAULT_X_MAX), "S": float(quality), "converged": bool(a.converged),
                        "source": f"forcechains.fss.analyse of this table, {bootstrap} bootstrap replicas, seed 0"})
                if bar is not None:
                    bar.update(1)
            if bar is not None:
                bar.close()
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    return path
