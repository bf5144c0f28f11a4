"""`forcechains bench TOPIC`: speed against error. Each topic is forcechains/bench/<topic>.py."""
from __future__ import annotations

import importlib

# One line per benchmark module; each defines register(subparsers) like a CLI command.
BENCHES = (
    "packing",
    "friction",
    "collapse",
    "snooker",
    "sweep",
    "app",
    "page",
    "lammps",
)


def register(sub):
    p = sub.add_parser("bench", help="speed-against-error benchmarks", description=__doc__)
    topics = p.add_subparsers(dest="topic", metavar="TOPIC", parser_class=type(p))
    topics.required = True
    for name in BENCHES:
        importlib.import_module(f"forcechains.bench.{name}").register(topics)
