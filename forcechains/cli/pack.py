"""`forcechains pack`: make packings at a target pressure and store them.

Packings go to /packings/<set>/<index> of the output file, the set named by io.set_name
(law, pressure, polydispersity, N, friction). Every parameter is validated, and the output
checked, before any file is created; a packing is written only once it has converged, so a
failed or interrupted run never leaves a half-made or non-converged packing in the file.

Seeds: packing k of a run gets seed + k. Without --seed a run continues the set: seeds start
after the largest seed already stored in it (0 for a new set), so repeating the same command
adds new, different packings. An explicit --seed whose range meets a stored seed is refused.
Indices always continue after the largest index of the set.
"""
from __future__ import annotations

import argparse
import json
import os
import sys

from .. import io
from ..errors import ConvergenceError, InvalidInputError
from ..packing import STARTS, check_parameters, check_start, make_packing
from ..records import FORCE_LAWS


def register(sub):
    p = sub.add_parser("pack", help="make packings at a target pressure", description=__doc__,
                       formatter_class=_Formatter)
    p.add_argument("--n", type=int, default=1000, help="number of disks N (>= 2)")
    p.add_argument("--pressure", type=float, default=1e-3,
                   help="target pressure p (E' for Hertz, k for harmonic; docs/science.md, Packings)")
    p.add_argument("--polydispersity", type=float, default=0.2, help="d: radii uniform in [1-d, 1+d]")
    p.add_argument("--law", default="hertz", help="force law: " + ", ".join(FORCE_LAWS))
    p.add_argument("--seed", type=int, default=None,
                   help="seed of the first packing (default: continue after the set's largest seed)")
    p.add_argument("--count", type=int, default=2, help="number of packings")
    p.add_argument("--out", default="packings.h5", help="HDF5 store to create or append to")
    p.add_argument("--residual-tol", type=float, default=None,
                   help="max |net force| / <F> over non-rattlers (default 1e-10; DEM default for hertz-mindlin)")
    p.add_argument("--pressure-tol", type=float, default=None,
                   help="|p / p_target - 1| (default 1e-8; DEM default for hertz-mindlin)")
    p.add_argument("--max-steps", type=int, default=None, help="step budget per packing (default 1e6)")
    p.add_argument("--friction", type=float, default=0.5, help="Coulomb coefficient (hertz-mindlin only)")
    p.add_argument("--time-limit", type=float, default=None, help="wall-time budget per packing, seconds")
    p.add_argument("--start", default="random", choices=STARTS,
                   help="random centres, or a perturbed square lattice (N = k^2; set name ends in _lattice)")
    p.add_argument("--json", action="store_true", help="print one JSON object per packing on stdout")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(run=run)


class _Formatter(argparse.RawDescriptionHelpFormatter, argparse.ArgumentDefaultsHelpFormatter):
    pass


def _existing(path, set_, wanted):
    """(next index, largest stored seed or -1, stored seeds) of a set in an existing file.

    Set names round the pressure (io.set_name): a stored packing whose parameters differ from
    `wanted` (e.g. p = 2.4e-3 stored under the name of 2e-03) is refused rather than mixed in.
    """
    if not os.path.exists(path):
        return 0, -1, set()
    indices, seeds = [], set()
    with io.open_store(path) as f:
        for _, idx, packing in io.read_packings(f, set_) if f"packings/{set_}" in f else ():
            for key, value in wanted.items():
                got = packing.params.get(key, packing.n_particles if key == "n_particles" else None)
                if got is not None and got != value:
                    raise InvalidInputError(
                        f"{key}: expected the value stored in set {set_!r} ({got!r}), got {value!r} "
                        "(use another --out)")
            indices.append(idx)
            seed = packing.params.get("seed")
            if seed is not None:
                seeds.add(int(seed))
    return (max(indices) + 1 if indices else 0), (max(seeds) if seeds else -1), seeds


def run(args):
    law = args.law
    if law not in FORCE_LAWS:
        raise InvalidInputError(f"law: expected one of {', '.join(repr(x) for x in FORCE_LAWS)}, got {law!r}")
    seed0 = 0 if args.seed is None else args.seed
    n, pressure, d, law, seed0, rtol, ptol, max_steps = check_parameters(
        args.n, args.pressure, args.polydispersity, law, seed0, args.residual_tol, args.pressure_tol,
        args.max_steps)
    if args.time_limit is not None and not (0.0 < args.time_limit < float("inf")):
        raise InvalidInputError(f"time-limit: expected a finite number of seconds > 0, got {args.time_limit}")
    if args.count < 1:
        raise InvalidInputError(f"count: expected an integer >= 1, got {args.count}")
    if law == "hertz-mindlin" and not (0.0 <= args.friction < float("inf")):
        raise InvalidInputError(f"friction: expected a finite number >= 0, got {args.friction}")
    start = check_start(args.start, n, law)
    io.check_output(args.out)
    set_ = io.set_name(law, pressure, d, n, args.friction if law == "hertz-mindlin" else None, start)
    wanted = {"n_particles": n, "pressure": pressure, "polydispersity": d}
    index, top_seed, stored = _existing(args.out, set_, wanted)
    if args.seed is None:
        seed0 = top_seed + 1
    else:
        clash = sorted(stored.intersection(range(seed0, seed0 + args.count)))
        if clash:
            raise InvalidInputError(
                f"seed: expected seeds not yet in set {set_!r}, got {clash[0]} (next free: {top_seed + 1})")

    from tqdm import tqdm

    bar = tqdm(total=args.count, desc=f"pack {set_}", unit="packing", file=sys.stderr, disable=args.quiet)
    failed = 0
    try:
        for k in range(args.count):
            seed = seed0 + k

            def progress(steps, residual, perr, _bar=bar, _seed=seed):
                _bar.set_postfix_str(f"seed {_seed} step {steps} residual {residual:.1e} dp/p {perr:.1e}")

            try:
                packing = make_packing(n, pressure, d, law, seed, residual_tol=rtol, pressure_tol=ptol,
                                       max_steps=max_steps, friction=args.friction, progress=progress,
                                       time_limit=args.time_limit, start=start)
            except ConvergenceError as exc:
                failed += 1
                bar.write(f"forcechains: packing seed {seed} not converged, not written: {exc}", file=sys.stderr)
                if args.json:
                    print(json.dumps({"set": set_, "seed": seed, "converged": False, "error": str(exc)}), flush=True)
                bar.update(1)
                continue
            with io.open_store(args.out, "a") as f:
                io.write_packing(f, set_, index, packing)
            if args.json:
                print(json.dumps(_summary(packing, set_, index, args.out)), flush=True)
            index += 1
            bar.update(1)
    finally:
        bar.close()
    return 1 if failed else 0


def _summary(packing, set_, index, out):
    info, params = packing.info, packing.params
    keys = ("residual", "pressure_error", "z", "z_no_rattlers", "n_rattlers", "n_contacts", "area_fraction",
            "mean_overlap", "max_overlap", "iterations", "newton_iterations", "wall_s")
    row = {
        "n_particles": packing.n_particles,
        "pressure": params.get("pressure"),
        "polydispersity": params.get("polydispersity"),
        "law": packing.law,
        "seed": params.get("seed"),
        "set": set_,
        "index": index,
        "file": os.fspath(out),
        "converged": True,
        "virial_pressure": info.get("pressure"),
        "box_length": packing.box_length,
    }
    row.update({k: info.get(k) for k in keys})
    return row
