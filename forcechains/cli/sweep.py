"""`forcechains sweep INPUT...`: m2(f, N) tables from packings or bond lists.

INPUT is a forcechains packings HDF5 file or one or more bond-list CSV files with header
`i,j,force`. Packings (forcechains.io.tasks.tables_from_store, as reproduce's shuffled control):
each becomes the rows of a job's packing task (contact network by forcechains.contacts, cut
into --levels halving levels, forcechains.tasks.rows_from_levels), and the rows are pooled into
tables by forcechains.tasks.tables_from_rows, the job's own rule: a set is its own table unless
a job's spec names a `table`; within a table a size is (grains per piece, shape). For a batch
job file the sets' levels, tables and grain counts are those of its tasks, and only packings
with an ok task group count, so the sweep on the job's grid gives the job's /tables. Bond
lists: one sample per file; files whose bond counts are within a factor 1.25 of the smallest of
a group form one size. Thresholds f are in units of each sample's own mean force. --control
draws packing (set, index)'s forces from
forcechains.tasks.control_rng(task_seed(seed, 'packings/<set>/<index>')), draw after draw.
"""
from __future__ import annotations

import os
import sys
import time

import numpy as np

from ..errors import InvalidInputError
from ..io.sweeps import HDF5_MAGIC

SIZE_GAP = 1.25


def add_table_options(p):
    """--out, --csv, --grid, --variant: shared with `forcechains percolation`."""
    p.add_argument("--out", metavar="OUT.h5", help="write the tables into this forcechains HDF5 file (/tables/<set>)")
    p.add_argument("--csv", metavar="PATH", help="also write a CSV table N,f,m2,m2_err[,set][,variant][,aspect,periodic]")
    p.add_argument("--grid", nargs=3, type=float, metavar=("FMIN", "FMAX", "NPOINTS"),
                   help="common threshold grid in units of <F> (default 0 4 401)")
    p.add_argument("--variant", default="sum_excl_largest_over_N",
                   choices=("sum_excl_largest_over_N", "mean_s2_over_clusters"), help="m2 definition")


def grid_from_args(args):
    from ..network import DEFAULT_F_GRID

    if args.grid is None:
        return DEFAULT_F_GRID
    lo, hi, n = args.grid
    if not (np.isfinite(lo) and np.isfinite(hi) and lo < hi):
        raise InvalidInputError(f"grid: expected FMIN < FMAX, got {lo:g} {hi:g}")
    if n != int(n) or n < 2:
        raise InvalidInputError(f"grid: expected an integer NPOINTS >= 2, got {n:g}")
    return np.linspace(lo, hi, int(n))


def check_outputs(args):
    from ..io.store import check_output

    if args.out:
        check_output(args.out)
    if args.csv:
        parent = os.path.dirname(os.path.abspath(args.csv))
        if os.path.isdir(args.csv) or not os.path.isdir(parent) or not os.access(parent, os.W_OK):
            raise InvalidInputError(f"csv: expected a writable file path, got {args.csv!r}")


def write_outputs(args, tables, provenance):
    from ..io.sweeps import write_m2_tables, write_tables_csv

    if args.out:
        write_m2_tables(args.out, tables, provenance=provenance)
    if args.csv:
        write_tables_csv(args.csv, tables)


def print_summary(tables, file=None):
    """Per size: N, samples, the peak of m2 and where it is, the mean spanning threshold."""
    from .._text import print_table

    rows = []
    for t in tables:
        for q, n in enumerate(t.sizes):
            k = int(np.argmax(t.m2[q]))
            row = {"set": t.set_name, "N": round(float(n), 1),
                   "samples": None if t.samples is None else t.samples[q].shape[0],
                   "f_peak": float(t.f[k]), "m2_peak": float(t.m2[q, k]), "m2_peak_err": float(t.m2_err[q, k])}
            if t.f_span is not None and np.isfinite(t.f_span[q]).any():
                s = t.f_span[q][np.isfinite(t.f_span[q])]
                row["f_span"] = float(s.mean())
                row["f_span_err"] = float(s.std(ddof=1) / np.sqrt(s.size)) if s.size > 1 else None
            rows.append(row)
    print_table(rows, ["set", "N", "samples", "f_peak", "m2_peak", "m2_peak_err", "f_span", "f_span_err"], file=file)


def _is_hdf5(path):
    try:
        with open(path, "rb") as fh:
            return fh.read(8) == HDF5_MAGIC
    except OSError as exc:
        raise InvalidInputError(f"INPUT: expected a readable file, got {path!r} ({exc.strerror})") from None


def _control_rng(args, root, task_id):
    """The generator of one sample's control forces: forcechains.tasks.control_rng of
    task_seed(root seed, task id), as for the shuffled rows of a job's tasks (None without --control)."""
    from ..tasks import control_rng, task_seed

    return None if args.control == "none" else control_rng(task_seed(root, task_id))


def _tables_from_packings(path, args, f_grid):
    """(tables, root seed): forcechains.io.tasks.tables_from_store with the command's options."""
    from ..io.tasks import tables_from_store

    tables, root = tables_from_store(path, f_grid, sets=None if args.set is None else [args.set],
                                     control=None if args.control == "none" else args.control, repeat=args.repeat,
                                     levels=args.levels, force=args.force, square_only=args.square_only,
                                     variant=args.variant, seed=args.seed)
    return list(tables.values()), root


def _tables_from_csv(paths, args, f_grid):
    from ..io.sweeps import read_bonds_csv
    from ..network import ensemble_table, sweep
    from ..tasks import control_forces

    if args.levels not in (None, 1) or args.square_only:
        raise InvalidInputError(f"levels: expected 1 for bond-list CSV input (no grain positions), got {args.levels}")
    if args.force != "normal":
        raise InvalidInputError(f"force: expected 'normal' for bond-list CSV input (one force per bond), got {args.force!r}")
    name = args.set or os.path.splitext(os.path.basename(paths[0]))[0]
    root = 0 if args.seed is None else args.seed
    samples = []
    for q, path in enumerate(paths):
        network = read_bonds_csv(path)
        rng = _control_rng(args, root, f"csv/{name}/{q:06d}")
        for _ in range(args.repeat):
            net = network if rng is None else control_forces(network, args.control, rng)
            samples.append(sweep(net, variant=args.variant, force="normal"))
    samples.sort(key=lambda s: s.n_bonds)
    sizes = []
    for s in samples:
        if sizes and s.n_bonds <= SIZE_GAP * sizes[-1][0].n_bonds:
            sizes[-1].append(s)
        else:
            sizes.append([s])
    if args.control != "none":
        name += f"_{args.control}"
    return [ensemble_table(sizes, f_grid, set_name=name, variant=args.variant)], root


def run(args):
    t0 = time.perf_counter()
    f_grid = grid_from_args(args)
    check_outputs(args)
    kinds = {_is_hdf5(p) for p in args.input}
    if len(kinds) > 1:
        raise InvalidInputError("INPUT: expected either one packings HDF5 file or bond-list CSV files, got both")
    if kinds == {True}:
        if len(args.input) > 1:
            raise InvalidInputError(f"INPUT: expected one packings HDF5 file, got {len(args.input)}")
        tables, root = _tables_from_packings(args.input[0], args, f_grid)
    else:
        tables, root = _tables_from_csv(args.input, args, f_grid)
    if not tables:
        raise InvalidInputError("INPUT: expected at least one packing, got none")
    from .. import __version__

    provenance = {"command": "forcechains sweep " + " ".join(sys.argv[2:]) if sys.argv[1:2] == ["sweep"] else "sweep",
                  "inputs": [os.path.abspath(p) for p in args.input], "levels": args.levels, "force": args.force,
                  "control": args.control, "square_only": args.square_only, "seed": root, "repeat": args.repeat, "package_version": __version__}
    write_outputs(args, tables, provenance)
    print_summary(tables)
    print(f"# {sum(int(sum(s.shape[0] for s in t.samples)) for t in tables)} samples in {time.perf_counter() - t0:.2f} s",
          file=sys.stderr)
    return 0


def register(sub):
    p = sub.add_parser("sweep", help="m2(f, N) tables from packings or bond-list CSV files", description=__doc__)
    p.add_argument("input", nargs="+", metavar="INPUT", help="packings HDF5 file, or bond-list CSV file(s)")
    p.add_argument("--levels", type=int, default=None,
                   help="subsystem sizes by halving (packings; default: a job task's levels, else 5 = 1, 2, 4, 8, 16 pieces)")
    p.add_argument("--square-only", action="store_true",
                   help="keep only the open square pieces (levels 2, 4, ...: aspect ratio 1:1; the periodic "
                        "full cell, level 0, is left out too)")
    p.add_argument("--set", default=None, help="only this parameter set (packings) / the table's set name (CSV)")
    p.add_argument("--force", default="normal", choices=("normal", "magnitude"),
                   help="normal force (default) or |F| with the tangential part (frictional packings)")
    p.add_argument("--control", default="none", choices=("none", "shuffled", "iid"),
                   help="replace the forces: shuffled among the bonds, or i.i.d. U(0,1) (percolation control)")
    p.add_argument("--seed", type=int, default=None,
                   help="root seed of --control (default: a job file's own seed, else 0); each packing draws from "
                        "forcechains.tasks.task_seed(seed, 'packings/<set>/<index>'), as a job's task")
    p.add_argument("--repeat", type=int, default=1,
                   help="with --control: force draws per network (they share the packing's bootstrap unit)")
    add_table_options(p)
    p.set_defaults(run=_validated(run))


def _validated(fn):
    def wrapper(args):
        if args.levels is not None and not 1 <= args.levels <= 12:
            raise InvalidInputError(f"levels: expected an integer in [1, 12], got {args.levels}")
        if args.seed is not None and args.seed < 0:
            raise InvalidInputError(f"seed: expected an integer >= 0, got {args.seed}")
        if args.repeat < 1 or (args.repeat > 1 and args.control == "none"):
            raise InvalidInputError(f"repeat: expected 1, or >= 1 with --control shuffled/iid, got {args.repeat}")
        return fn(args)
    return wrapper
