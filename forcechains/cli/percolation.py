"""`forcechains percolation`: m2(f, N) tables of random bond percolation, the exact control.

Periodic triangular (p_c = 2 sin(pi/18), f_c = 2 (1 - p_c) = 1.3054 <F>) or square (f_c = 1)
lattices of L x L sites with i.i.d. U(0,1) bond forces; N = number of bonds (3 L^2 or 2 L^2).

Seeds: the run is the ensemble job with one [[percolation]] set per size (size = L, samples = 1,
count = --samples), run here: sample s of size L is task 'percolation/<lattice>_L<L>/<s:06d>',
seeded by forcechains.tasks.task_seed(--seed, task id) as in mpi_jobs/ensemble.py, so that job
with the same seed gives the same samples (its spec is in the output's provenance, job_spec).
"""
from __future__ import annotations

import sys
import time

from ..errors import InvalidInputError
from .sweep import add_table_options, check_outputs, grid_from_args, print_summary, write_outputs


def run(args):
    from .. import __version__
    from ..sources.percolation import f_c_uniform, percolation_spec, percolation_table

    if args.samples < 1:
        raise InvalidInputError(f"samples: expected an integer >= 1, got {args.samples}")
    if args.seed < 0:
        raise InvalidInputError(f"seed: expected an integer >= 0, got {args.seed}")
    if len(set(args.sizes)) != len(args.sizes):
        raise InvalidInputError(f"sizes: expected distinct sizes, got {args.sizes}")
    f_grid = grid_from_args(args)
    check_outputs(args)
    t0 = time.perf_counter()

    def progress(L, n):
        print(f"# L = {L}: {n} samples, {time.perf_counter() - t0:.1f} s", file=sys.stderr)

    table = percolation_table(args.lattice, args.sizes, args.samples, seed=args.seed, f_grid=f_grid,
                              variant=args.variant, progress=progress)
    provenance = {"command": "percolation", "lattice": args.lattice, "sizes": sorted(args.sizes),
                  "samples": args.samples, "seed": args.seed, "f_c_exact": f_c_uniform(args.lattice),
                  "forces": "iid U(0,1)", "package_version": __version__,
                  "job_spec": percolation_spec(args.lattice, sorted(args.sizes), args.samples, args.seed).to_dict()}
    write_outputs(args, [table], provenance)
    print_summary([table])
    print(f"# exact f_c = {f_c_uniform(args.lattice):.6f}; {time.perf_counter() - t0:.2f} s", file=sys.stderr)
    return 0


def register(sub):
    p = sub.add_parser("percolation", help="m2 tables of random bond percolation (exact control)",
                       description=__doc__)
    p.add_argument("--lattice", default="triangular", choices=("triangular", "square"))
    p.add_argument("--sizes", type=int, nargs="+", default=[16, 32, 64, 128], metavar="L",
                   help="linear sizes L (sites per side; even for triangular)")
    p.add_argument("--samples", type=int, default=2000, help="samples per size")
    p.add_argument("--seed", type=int, default=0, help="root seed of the job (default 0; see Seeds above)")
    add_table_options(p)
    p.set_defaults(run=run)
