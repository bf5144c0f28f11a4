"""`forcechains bench packing`: wall time against force-balance residual, and what it buys.

For each N, pressure and seed, one packing is made from the same random start at each residual
tolerance (the pressure tolerance fixed at 1e-8); the table gives the median wall time over
seeds, and how far the bond forces still are from those of the tightest run of the same seed:
max |F - F_tight| / <F> over bonds present in both, max |F - F_tight| / F_tight over bonds with
F_tight > 1e-3 <F>, and the number of bonds present in only one of the two networks. A run that
cannot reach its tolerance (float64 positions resolve the residual only to about
1.5 eps L / <n>, see make_packing) is reported with the residual it reached, not dropped.

Baseline measured in the same process: the time of one force evaluation on the final packing
(the minimiser's inner loop), so `cost` = wall time / force evaluation is a figure of the work
done that depends less on the machine. On a shared machine the CPU time of the process
(`cpu_s`, one thread) is the single-core time; wall time includes waiting for a core.
Units: seconds.
"""
from __future__ import annotations

import argparse
import cProfile
import io as _io
import math
import pstats
import sys
import time

import numpy as np

from . import print_table, write_json

DEFAULT_N = (1000, 10000)
DEFAULT_PRESSURES = (1e-4, 1e-3, 1e-2, 1e-1)
DEFAULT_TOLS = (1e-6, 1e-8, 1e-10, 1e-12)


def register(sub):
    p = sub.add_parser("packing", help="packing wall time against residual", description=__doc__,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--n", type=int, nargs="+", default=None, help=f"sizes (default {DEFAULT_N})")
    p.add_argument("--pressures", type=float, nargs="+", default=None, help=f"default {DEFAULT_PRESSURES}")
    p.add_argument("--tols", type=float, nargs="+", default=None, help=f"residual tolerances (default {DEFAULT_TOLS})")
    p.add_argument("--seeds", type=int, default=3, help="seeds per point (medians over them)")
    p.add_argument("--law", default="hertz", help="hertz, harmonic or hertz-mindlin")
    p.add_argument("--polydispersity", type=float, default=0.2)
    p.add_argument("--quick", action="store_true", help="small version: N=300, 2 pressures, 2 seeds, 3 tolerances")
    p.add_argument("--profile", action="store_true",
                   help="profile one packing (the first N, pressure and tightest tolerance) instead")
    p.add_argument("--json-out", default=None, help="write the table as JSON here")
    p.set_defaults(run=run)


def _bond_forces(packing):
    from ..contacts import find_contacts

    net = find_contacts(packing)
    n = packing.n_particles
    key = (net.i * n + net.j) * 25 + (net.image[:, 0] + 2) * 5 + (net.image[:, 1] + 2)
    return dict(zip(key.tolist(), net.force.tolist())), float(net.force.mean()) if net.n_contacts else 0.0


def _force_change(a, b):
    fa, _ = a
    fb, mean = b
    common = fa.keys() & fb.keys()
    if not common or mean <= 0:
        return math.nan, math.nan, len(fa.keys() ^ fb.keys())
    x = np.array([fa[k] for k in common])
    y = np.array([fb[k] for k in common])
    d = np.abs(x - y)
    big = y > 1e-3 * mean
    rel = float((d[big] / y[big]).max()) if big.any() else math.nan
    return float(d.max() / mean), rel, len(fa.keys() ^ fb.keys())


def _one(n, pressure, d, law, seed, tol):
    from ..errors import ConvergenceError
    from ..packing import make_packing

    t0 = time.perf_counter()
    c0 = time.process_time()
    try:
        # the DEM code keeps its own (looser) pressure tolerance
        ptol = None if law == "hertz-mindlin" else 1e-8
        p = make_packing(n, pressure, d, law, seed, residual_tol=tol, pressure_tol=ptol)
        ok = True
    except ConvergenceError as exc:
        p = exc.state
        ok = False
    return p, ok, time.perf_counter() - t0, time.process_time() - c0


def _force_eval_time(packing):
    """One evaluation of the minimiser's force loop on this packing (median of 21)."""
    from ..packing import _fire_kernels as k
    from ..packing.potentials import LAW_CODES

    code = LAW_CODES.get(packing.law, 1)
    s = np.array(packing.positions / packing.box_length)
    lst = k._build_list_kernel(s, np.ascontiguousarray(packing.radii), packing.box_length, 0.3, code)
    force = np.zeros_like(s)
    times = []
    for _ in range(21):
        t0 = time.perf_counter()
        k._forces_kernel(s, packing.box_length, *lst, code, force)
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


def run(args):
    from .. import _check
    from ..errors import InvalidInputError
    from ..records import FORCE_LAWS

    _check.choice("law", args.law, FORCE_LAWS)
    sizes = args.n or ((300,) if args.quick else DEFAULT_N)
    pressures = args.pressures or ((1e-3, 1e-2) if args.quick else DEFAULT_PRESSURES)
    tols = sorted(args.tols or ((1e-6, 1e-8, 1e-10) if args.quick else DEFAULT_TOLS), reverse=True)
    seeds = 2 if args.quick and args.seeds == 3 else args.seeds
    for v in sizes:
        _check.integer("n", v, minimum=2)
    for v in pressures:
        _check.real("pressures", v, 0.0, 1.0, low_open=True)
    for v in tols:
        _check.real("tols", v, 0.0, 1.0, low_open=True)
    _check.integer("seeds", seeds, minimum=1)
    if args.json_out is not None:
        import os

        parent = os.path.dirname(os.path.abspath(args.json_out))
        if os.path.isdir(args.json_out) or not os.path.isdir(parent) or not os.access(parent, os.W_OK):
            raise InvalidInputError(f"json-out: expected a writable file path, got {args.json_out!r}")
    if args.profile:
        return _profile(sizes[0], pressures[0], args.polydispersity, args.law, tols[-1])

    from ..packing import make_packing

    make_packing(20, 1e-2, 0.2, args.law if args.law != "hertz-mindlin" else "hertz", 0)  # compile outside timings
    rows = []
    for n in sizes:
        for pressure in pressures:
            per_tol = {t: [] for t in tols}
            base = []
            for seed in range(seeds):
                runs = {t: _one(n, pressure, args.polydispersity, args.law, seed, t) for t in tols}
                tight = runs[tols[-1]][0]
                ref = _bond_forces(tight) if tight is not None else None
                if tight is not None:
                    base.append(_force_eval_time(tight))
                for t in tols:
                    p, ok, wall, cpu = runs[t]
                    change = _force_change(_bond_forces(p), ref) if (p is not None and ref is not None) else (math.nan,) * 3
                    per_tol[t].append(dict(ok=ok, wall=wall, cpu=cpu, residual=p.info.get("residual") if p else math.nan,
                                           iterations=p.info.get("iterations") if p else None,
                                           newton=p.info.get("newton_iterations") if p else None,
                                           dF=change[0], dF_rel=change[1], bonds_diff=change[2]))
                print(f"# N={n} p={pressure:g} seed={seed}: " + ", ".join(
                    f"{t:g}: {runs[t][2]:.2f}s ({runs[t][3]:.2f}s CPU){'' if runs[t][1] else ' (not reached)'}"
                    for t in tols),
                    file=sys.stderr, flush=True)
            feval = float(np.median(base)) if base else math.nan
            for t in tols:
                r = per_tol[t]
                wall = float(np.median([x["wall"] for x in r]))
                rows.append({
                    "n": n, "pressure": pressure, "residual_tol": t,
                    "reached": f"{sum(x['ok'] for x in r)}/{len(r)}",
                    "wall_s": wall,
                    "wall_min_s": float(min(x["wall"] for x in r)),
                    "cpu_s": float(np.median([x["cpu"] for x in r])),
                    "cost_force_evals": wall / feval if feval > 0 else math.nan,
                    "steps": float(np.median([x["iterations"] for x in r if x["iterations"] is not None] or [math.nan])),
                    "newton": float(np.median([x["newton"] for x in r if x["newton"] is not None] or [math.nan])),
                    "residual_max": float(np.nanmax([x["residual"] for x in r])),
                    "dF_max": float(np.nanmax([x["dF"] for x in r])) if any(np.isfinite(x["dF"]) for x in r) else math.nan,
                    "dF_rel_max": float(np.nanmax([x["dF_rel"] for x in r])) if any(np.isfinite(x["dF_rel"]) for x in r) else math.nan,
                    "bonds_diff_max": int(max(x["bonds_diff"] for x in r)),
                    "force_eval_ms": 1e3 * feval,
                    "walls_s": [x["wall"] for x in r],
                    "cpus_s": [x["cpu"] for x in r],
                })
    columns = ["n", "pressure", "residual_tol", "reached", "wall_s", "wall_min_s", "cpu_s", "cost_force_evals", "steps",
               "newton", "residual_max", "dF_max", "dF_rel_max", "bonds_diff_max", "force_eval_ms"]
    print(f"packing bench: law {args.law}, d {args.polydispersity}, {seeds} seeds, medians; "
          f"dF against the tightest tolerance of the same seed")
    print_table(rows, columns)
    if args.json_out:
        write_json(args.json_out, {"bench": "packing", "law": args.law, "polydispersity": args.polydispersity,
                                   "seeds": seeds, "columns": columns, "rows": rows})
    return 0


def _profile(n, pressure, d, law, tol):
    """Where the time of one packing goes: phases from info, then the top functions."""
    from ..packing import make_packing

    make_packing(20, 1e-2, 0.2, law if law != "hertz-mindlin" else "hertz", 0)
    prof = cProfile.Profile()
    t0 = time.perf_counter()
    prof.enable()
    p, ok, wall, cpu = _one(n, pressure, d, law, 0, tol)
    prof.disable()
    total = time.perf_counter() - t0
    info = p.info if p is not None else {}
    feval = _force_eval_time(p) if p is not None else math.nan
    steps = info.get("iterations", 0) or 0
    print(f"profile: N={n} p={pressure:g} d={d} law={law} residual_tol={tol:g} converged={ok}")
    print(f"  total {total:.3f} s wall, {cpu:.3f} s CPU; minimiser {info.get('wall_s', math.nan):.3f} s")
    print(f"  FIRE kernel {info.get('fire_s', math.nan):.3f} s for {steps} steps "
          f"({1e3 * info.get('fire_s', math.nan) / max(steps, 1):.3f} ms/step), "
          f"{info.get('neighbor_rebuilds')} neighbour-list rebuilds")
    print(f"  of which force loops ~{steps * feval:.3f} s ({1e3 * feval:.3f} ms per evaluation)")
    print(f"  CPU: FIRE {info.get('fire_cpu_s', math.nan):.3f} s, Newton {info.get('newton_cpu_s', math.nan):.3f} s, "
          f"rest (start, checks, statistics) {cpu - info.get('fire_cpu_s', 0) - info.get('newton_cpu_s', 0):.3f} s")
    print(f"  Newton {info.get('newton_s', math.nan):.3f} s, {info.get('newton_iterations')} iterations in "
          f"{info.get('newton_attempts')} attempts")
    print(f"  reached residual {info.get('residual', math.nan):.2e}, pressure error "
          f"{info.get('pressure_error', math.nan):.2e}")
    buf = _io.StringIO()
    pstats.Stats(prof, stream=buf).sort_stats("tottime").print_stats(12)
    print(buf.getvalue())
    return 0
