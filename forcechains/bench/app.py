"""`forcechains bench app`: slider change -> finished browser redraw of the explorer.

A thin entry to apps/bench_redraw.py (headless Debian chromium via playwright): medians of the
time from a key press on the threshold slider (10,000-grain packing, ~23,000 bonds) and on the
phi slider of the collapse (5 sizes x 200 thresholds) to the end of the paint, split into the
server callback, the arrival of the data in the browser and the paint.
"""
from __future__ import annotations

import sys
from pathlib import Path


def register(topics):
    p = topics.add_parser("app", help="explorer redraw latency in headless chromium", description=__doc__)
    p.add_argument("--presses", type=int, default=9)
    p.add_argument("--n", type=int, default=10000, help="grains per packing")
    p.add_argument("--count", type=int, default=4, help="packings in the benchmark ensemble")
    p.add_argument("--backends", default="canvas,webgl")
    p.add_argument("--json-out", default=None)
    p.set_defaults(run=run)


def run(args):
    root = Path(__file__).resolve().parents[2]
    if str(root) not in sys.path:
        sys.path.insert(0, str(root))
    from apps.bench_redraw import main

    argv = ["--presses", str(args.presses), "--n", str(args.n), "--count", str(args.count), "--backends", args.backends]
    if args.json_out:
        argv += ["--json-out", args.json_out]
    return main(argv)
