"""`forcechains reproduce --out DIR --quick`: the paper's study, data -> analysis -> figures -> report.

--quick computes small versions of every data set (MD packings with subsystems, the snooker flat
ensemble and its shuffled control, the q-model, triangular bond percolation) in a few minutes,
analyses every table with the finite-size-scaling analysis (forcechains.fss) and writes figures
(PNG and SVG), report.md, a self-contained report.html, results.json and tables.h5 into DIR.
--from FILE.h5 reuses the tables (and packings) of an existing file instead. Without either, the
full study (forcechains/data/study.toml, or --spec) runs as the batch job mpi_jobs/ensemble.py on
--ranks ranks into DIR.job.h5, printing its progress and ETA; an interrupted run resumes from
that file when the same command is run again. DIR itself is written atomically.
"""
from __future__ import annotations


def register(sub):
    p = sub.add_parser("reproduce", help="the paper's study: data, analysis, figures, report", description=__doc__)
    p.add_argument("--out", required=True, metavar="DIR", help="output directory (new or empty; see --force)")
    p.add_argument("--quick", action="store_true", help="small sizes, a few minutes on 2 cores")
    p.add_argument("--from", dest="from_file", metavar="FILE.h5",
                   help="reuse the m2 tables (and packings) of an HDF5 file instead of computing them")
    p.add_argument("--force", action="store_true", help="replace an existing non-empty DIR")
    p.add_argument("--bootstrap", type=int, metavar="K",
                   help="bootstrap replicas per analysis (default 40 with --quick, else 200)")
    p.add_argument("--seed", type=int, default=0, help="bootstrap seed of the analyses (default 0)")
    p.add_argument("--ranks", type=int, default=1, metavar="R", help="MPI ranks of the full study's batch job, and processes of the analyses (default 1)")
    p.add_argument("--spec", metavar="SPEC.toml", help="the full study's job spec (default: the shipped study.toml)")
    p.add_argument("--quiet", action="store_true", help="no progress lines")
    p.set_defaults(run=run)


def run(args):
    from .. import reproduce

    reproduce.run(args.out, quick=args.quick, from_file=args.from_file, force=args.force,
                  bootstrap=args.bootstrap, seed=args.seed, progress=not args.quiet, ranks=args.ranks, spec=args.spec)
    return 0
