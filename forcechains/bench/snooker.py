"""`forcechains bench snooker`: speed against error of the snooker flat-ensemble sampler.

Tables, against the number of rows n:
- moves/s of the wheel-move kernel (median of repeats);
- tau_int of m2 near its peak (the finite-size f_c), in sweeps, from one chain recorded every
  sweep (Sokal window), and the largest tau_int within +-0.3 <F> of the peak;
- effective independent samples/s = 1 / (2 tau_int t_sweep) (sampling only) and
  1 / (2 tau_int t_sweep + t_sweep_analysis) (including the cluster sweep of each sample), and
  the latter with the window's largest tau_int (the conservative figure);
- the error of the mean of m2 at the peak against run length (spread of block means, against
  the prediction sigma sqrt(2 tau_int / L)) and the wall time of such a run.
Baseline measured in the same process: the general dense hit-and-run sampler (flat.py) on a
snooker rack with about 1000 dimensions, its effective samples/s and the speed-up ratio.
"""
from __future__ import annotations

import time

import numpy as np

from . import median_time, print_table, write_json


def register(topics):
    p = topics.add_parser("snooker", help="snooker flat-ensemble sampler: moves/s, tau_int, samples/s, error vs run length",
                          description=__doc__)
    p.add_argument("--rows", type=int, nargs="+", default=[26, 52, 103], help="rack sizes n (default 26 52 103)")
    p.add_argument("--records", type=int, default=2000, help="sweeps recorded per size for tau_int (default 2000)")
    p.add_argument("--burn-in", type=int, default=1000, help="sweeps before recording (default 1000)")
    p.add_argument("--moves", type=int, default=2_000_000, help="moves per timing repeat (default 2e6)")
    p.add_argument("--baseline-rows", type=int, default=47, help="rack of the dense-sampler baseline (47: 990 dims; 0 skips)")
    p.add_argument("--baseline-records", type=int, default=300, help="sweeps recorded by the baseline (default 300)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", default=None, help="also write the figures to this JSON file")
    p.set_defaults(run=run)


def _moves_per_second(n, moves, seed):
    from ..sources.snooker import SnookerChain

    chain = SnookerChain(n, seed)
    chain.advance(1000)  # compile / load the cached kernel outside the timing
    t, _ = median_time(lambda: chain.advance(moves), repeats=5)
    return moves / t


def _series(make_chain, n_records, f_grid):
    """m2 recorded after every sweep of a chain; returns (records, s per sweep, s per analysis)."""
    from ..network import m2_on_grid, sweep

    chain = make_chain()
    m2_on_grid(sweep(chain.network()), f_grid)  # compile / load the sweep kernel outside the timing
    out = np.empty((n_records, f_grid.shape[0]))
    t_chain = t_sweep = 0.0
    for q in range(n_records):
        t0 = time.perf_counter()
        chain.sweep(1)
        t1 = time.perf_counter()
        out[q] = m2_on_grid(sweep(chain.network()), f_grid)
        t_sweep += time.perf_counter() - t1
        t_chain += t1 - t0
    return out, t_chain / n_records, t_sweep / n_records


def _error_vs_length(x, tau, t_per_sweep):
    """Spread of block means of x for block lengths L (in sweeps), against sigma sqrt(2 tau / L)."""
    rows = []
    n = x.shape[0]
    length = max(int(np.ceil(4 * tau)), 4)
    while n // length >= 8:
        blocks = x[: (n // length) * length].reshape(-1, length).mean(axis=1)
        rows.append({
            "sweeps": length,
            "wall_s": length * t_per_sweep,
            "rel_error": float(blocks.std(ddof=1) / x.mean()),
            "predicted": float(x.std() / x.mean() * np.sqrt(2 * tau / length)),
            "blocks": int(blocks.shape[0]),
        })
        length *= 2
    return rows


def run(args):
    from ..network import DEFAULT_F_GRID
    from ..sources.snooker import SnookerChain, autocorrelation_near_peak, snooker_geometry

    grid = DEFAULT_F_GRID
    rows, errors = [], {}
    for n in args.rows:
        g = snooker_geometry(n)
        mps = _moves_per_second(n, args.moves, args.seed)

        def make(n=n):
            c = SnookerChain(n, args.seed)
            c.sweep(args.burn_in)
            return c

        rec, t_chain, t_an = _series(make, args.records, grid)
        ac = autocorrelation_near_peak(rec, grid)
        t_sweep = g.n_wheels / mps
        k = int(np.argmin(np.abs(grid - ac["f_peak"])))
        x = rec[:, k]
        rows.append({
            "n": n, "bonds": g.n_bonds, "wheels": g.n_wheels, "Mmoves/s": mps / 1e6, "ms/sweep": 1e3 * t_sweep,
            "ms/analysis": 1e3 * t_an, "f_peak": ac["f_peak"], "m2_peak": ac["m2_peak"],
            "rel_spread": float(x.std() / x.mean()), "tau_peak": ac["tau_peak"], "tau_max": ac["tau_max"],
            "eff/s": 1.0 / (2 * ac["tau_peak"] * t_sweep), "eff/s+an": 1.0 / (2 * ac["tau_peak"] * t_sweep + t_an),
            "eff/s(tau_max)": 1.0 / (2 * ac["tau_max"] * t_sweep + t_an),
        })
        errors[n] = _error_vs_length(x, ac["tau_peak"], t_sweep + t_an)
    columns = ["n", "bonds", "wheels", "Mmoves/s", "ms/sweep", "ms/analysis", "f_peak", "m2_peak", "rel_spread",
               "tau_peak", "tau_max", "eff/s", "eff/s+an", "eff/s(tau_max)"]
    print("snooker wheel sampler (tau in sweeps; eff/s = 1/(2 tau t_sweep); +an includes the cluster sweep)")
    print_table(rows, columns)
    for n, table in errors.items():
        print(f"\nerror of mean m2 at f_peak vs run length, n = {n} (block means; predicted = sigma sqrt(2 tau / L))")
        print_table(table, ["sweeps", "wall_s", "rel_error", "predicted", "blocks"])
    payload = {"snooker": rows, "error_vs_length": {str(k): v for k, v in errors.items()}}
    if args.baseline_rows:
        base = _baseline(args, grid)
        payload["baseline"] = base
        print("\nbaseline: dense hit-and-run (forcechains.sources.flat) on the same kind of rack")
        print_table([base], list(base))
        best = max(rows, key=lambda r: r["n"])
        near = min(rows, key=lambda r: abs(r["wheels"] - base["dimension"]))
        print(f"speed-up in effective samples/s: wheel n={near['n']} / dense n={base['n']}: "
              f"{near['eff/s+an'] / base['eff/s+an']:.3g}x; wheel n={best['n']} / dense: {best['eff/s+an'] / base['eff/s+an']:.3g}x")
    if args.json:
        write_json(args.json, payload)
    return 0


def _baseline(args, grid):
    from ..sources.flat import FlatSampler
    from ..sources.snooker import autocorrelation_near_peak, snooker_geometry, to_network, wall_load

    n = args.baseline_rows
    g = snooker_geometry(n)
    t0 = time.perf_counter()
    holder = {}

    def make():
        s = FlatSampler(to_network(g, np.ones(g.n_bonds)), args.seed, external=wall_load(g).reshape(-1, 2))
        holder["setup"] = time.perf_counter() - t0
        s.sweep(max(args.burn_in // 10, 10))
        return s

    rec, t_chain, t_an = _series(make, args.baseline_records, grid)
    ac = autocorrelation_near_peak(rec, grid)
    return {
        "n": n, "dimension": g.n_wheels, "bonds": g.n_bonds, "setup_s": holder["setup"],
        "Mmoves/s": g.n_wheels / t_chain / 1e6, "ms/sweep": 1e3 * t_chain, "tau_peak": ac["tau_peak"],
        "eff/s": 1.0 / (2 * ac["tau_peak"] * t_chain), "eff/s+an": 1.0 / (2 * ac["tau_peak"] * t_chain + t_an),
    }
