"""`forcechains qmodel`: m2(f, N) tables of the scalar q-model (docs/science.md, q-model).

width x height bond layers (height = aspect * width) of a laterally periodic triangular lattice,
q ~ U(0, 1) per site, uniform top load; --variant weightless (default) or weighted ("+1" grain
weight); --transient top layers discarded (default: width). N = 2 width height bonds. Every
sample is independent.

Seeds: the run is the ensemble job with one [[qmodel]] set per width (width W, height H =
round(aspect W), samples = 1, count = --samples), run here: sample s is task
'qmodel/qmodel_<model>_w<W>_h<H>/<s:06d>', seeded by forcechains.tasks.task_seed(--seed, task id)
as in mpi_jobs/ensemble.py, so that job with the same seed gives the same samples (its spec is
in the output's provenance, job_spec; a --transient other than the default has no spec key).
"""
from __future__ import annotations

import sys
import time

from ..errors import InvalidInputError
from .sweep import add_table_options, check_outputs, grid_from_args, print_summary, write_outputs


def run(args):
    from .. import __version__
    from ..sources.qmodel import qmodel_spec, qmodel_table

    if args.samples < 1:
        raise InvalidInputError(f"samples: expected an integer >= 1, got {args.samples}")
    for name in ("seed",) + (("transient",) if args.transient is not None else ()):
        if getattr(args, name) < 0:
            raise InvalidInputError(f"{name}: expected an integer >= 0, got {getattr(args, name)}")
    if min(args.widths) < 2:
        raise InvalidInputError(f"widths: expected integers >= 2, got {min(args.widths)}")
    if not args.aspect > 0:
        raise InvalidInputError(f"aspect: expected a number > 0, got {args.aspect}")
    f_grid = grid_from_args(args)
    check_outputs(args)
    t0 = time.perf_counter()

    def progress(w, n):
        print(f"# width {w}: {n} samples, {time.perf_counter() - t0:.1f} s", file=sys.stderr)

    table = qmodel_table(args.widths, args.samples, args.seed, aspect=args.aspect, variant=args.model,
                         transient=args.transient, f_grid=f_grid, sweep_variant=args.variant, progress=progress)
    provenance = {"command": "qmodel", "widths": sorted(args.widths), "aspect": args.aspect, "model": args.model,
                  "transient": args.transient if args.transient is not None else "width", "samples": args.samples,
                  "seed": args.seed, "force_units": "top load per site", "package_version": __version__}
    if args.transient is None:
        provenance["job_spec"] = qmodel_spec(args.widths, args.samples, args.seed, args.aspect, args.model).to_dict()
    write_outputs(args, [table], provenance)
    print_summary([table])
    print(f"# {time.perf_counter() - t0:.2f} s", file=sys.stderr)
    return 0


def register(sub):
    p = sub.add_parser("qmodel", help="m2 tables of the scalar q-model", description=__doc__)
    p.add_argument("--widths", type=int, nargs="+", default=[16, 23, 32, 45, 64], metavar="W",
                   help="lattice widths (default 16 23 32 45 64: N doubling)")
    p.add_argument("--aspect", type=float, default=1.0, help="height / width in layers (default 1)")
    p.add_argument("--model", default="weightless", choices=("weightless", "weighted"),
                   help="weightless grains (default) or the '+1' grain weight")
    p.add_argument("--transient", type=int, default=None, help="top layers discarded (default: width)")
    p.add_argument("--samples", type=int, default=1000, help="samples per width (default 1000)")
    p.add_argument("--seed", type=int, default=0, help="root seed of the job (default 0; see Seeds above)")
    add_table_options(p)
    p.set_defaults(run=run)
