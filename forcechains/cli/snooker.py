"""`forcechains snooker`: m2(f, N) tables of the Edwards flat ensemble on snooker racks.

n rows of equal disks in a triangle, every wall contact at the same fixed force, forces uniform
on the balanced non-negative polytope (wheel-move sampler, docs/science.md, Snooker flat ensemble). N = number of
internal bonds 3n(n-1)/2. Per rack size: --chains independent chains of --burn-in sweeps, then
--samples samples --thin sweeps apart (--thin 0: from a pilot chain, 2 tau_int of m2 near its
peak). Errors: blocks of --block consecutive samples of a chain are the independent units.
--shuffle also writes 'snooker_shuffled': the same forces permuted over the bonds.

Seeds: the run is the ensemble job with one [[snooker]] set per size (rows n, samples, thin,
burn_in, count = --chains), run here: chain c of size n is task 'snooker/snooker_n<n>/<c:06d>',
seeded by forcechains.tasks.task_seed(--seed, task id) as in mpi_jobs/ensemble.py, so that job
with the same seed gives the same samples (its spec is in the output's provenance, job_spec).
The --shuffle permutations spawn from each chain's seed; the --thin 0 pilot chains are no tasks
(sources.snooker.pilot_thin): their thin enters the spec.
"""
from __future__ import annotations

import sys
import time

from ..errors import InvalidInputError
from .sweep import add_table_options, check_outputs, grid_from_args, print_summary, write_outputs


def run(args):
    from .. import __version__
    from ..sources.snooker import pilot_thin, snooker_geometry, snooker_spec, snooker_table

    for name in ("samples", "chains", "block"):
        if getattr(args, name) < 1:
            raise InvalidInputError(f"{name}: expected an integer >= 1, got {getattr(args, name)}")
    for name in ("burn_in", "thin", "seed", "pilot"):
        if getattr(args, name) < 0:
            raise InvalidInputError(f"{name.replace('_', '-')}: expected an integer >= 0, got {getattr(args, name)}")
    for n in args.rows:
        snooker_geometry(n)
    f_grid = grid_from_args(args)
    check_outputs(args)
    t0 = time.perf_counter()
    thin = args.thin
    pilot = {}
    if thin == 0:
        thin = {}
        for n in args.rows:
            thin[n], ac = pilot_thin(n, args.burn_in, args.seed, sweeps=max(args.pilot, 50), f_grid=f_grid)
            pilot[n] = {"thin": thin[n], "f_peak": ac["f_peak"], "tau_peak": ac["tau_peak"], "tau_max": ac["tau_max"]}
            print(f"# n = {n}: pilot tau_int(m2) = {ac['tau_peak']:.2f} sweeps at f_peak = {ac['f_peak']:.2f}, "
                  f"max {ac['tau_max']:.2f} within +-0.3; thin = {thin[n]}", file=sys.stderr)

    def progress(n, c, total):
        if args.progress:
            print(f"# n = {n}: chain {c}/{total}, {time.perf_counter() - t0:.1f} s", file=sys.stderr)

    tables = snooker_table(args.rows, args.samples, thin, args.burn_in, args.chains, args.seed, f_grid=f_grid,
                           variant=args.variant, shuffle=args.shuffle, block=args.block, progress=progress)
    provenance = {"command": "snooker", "rows": sorted(args.rows), "samples_per_chain": args.samples,
                  "chains": args.chains, "burn_in_sweeps": args.burn_in, "thin_sweeps": thin if args.thin else pilot,
                  "block": args.block, "seed": args.seed, "boundary": "all wall contacts at force sqrt(3) [choice]",
                  "force_units": "starting internal force c = 1 (mean internal force is exactly 1)",
                  "package_version": __version__,
                  "job_spec": snooker_spec(args.rows, args.samples, thin, args.burn_in, args.chains, args.seed).to_dict()}
    write_outputs(args, tables, provenance)
    print_summary(tables)
    print(f"# {time.perf_counter() - t0:.2f} s", file=sys.stderr)
    return 0


def register(sub):
    p = sub.add_parser("snooker", help="m2 tables of the flat force ensemble on snooker racks", description=__doc__)
    p.add_argument("--rows", type=int, nargs="+", default=[26, 37, 52, 73, 103], metavar="N",
                   help="rack sizes n (rows; >= 4; default 26 37 52 73 103)")
    p.add_argument("--samples", type=int, default=500, help="samples per chain (default 500)")
    p.add_argument("--thin", type=int, default=0, help="sweeps between samples (0: 2 tau_int from a pilot chain)")
    p.add_argument("--burn-in", type=int, default=2000, help="sweeps discarded at the start of each chain (default 2000)")
    p.add_argument("--chains", type=int, default=4, help="independent chains per size (default 4)")
    p.add_argument("--block", type=int, default=10, help="samples per independent unit of the error (default 10)")
    p.add_argument("--pilot", type=int, default=1000, help="pilot sweeps for --thin 0 (default 1000)")
    p.add_argument("--shuffle", action="store_true", help="also the table of the same forces shuffled over the bonds")
    p.add_argument("--seed", type=int, default=0, help="root seed of the job (default 0; see Seeds above)")
    p.add_argument("--progress", action="store_true", help="report every finished chain on stderr")
    add_table_options(p)
    p.set_defaults(run=run)
