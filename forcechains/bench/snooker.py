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

--equilibration instead measures, per n, tau_int of the slow observables (long-wavelength
force modes, C(r) at r = n/2, f_span, m2 at its peak) on chains from the uniform start and from
a far start (an LP vertex maximising lr_bottom pushed 1% inside), their agreement after the
burn-in, the relaxation time of the far start, the recommended burn-in (20 tau_max) and the fit
tau = A n^z per observable (sources.snooker.equilibration_analysis; docs/sources.md).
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
    e = p.add_argument_group("--equilibration")
    e.add_argument("--equilibration", action="store_true",
                   help="tau of slow observables, two-start agreement and burn-in against n (instead of the speed tables)")
    e.add_argument("--sweeps", type=int, nargs="+", default=[40000],
                   help="sweeps per chain, one per --rows value (the last repeats; default 40000)")
    e.add_argument("--every", type=int, nargs="+", default=[0],
                   help="sweeps between records, one per --rows value (0: sweeps // 20000, at least 1)")
    e.add_argument("--chains", type=int, default=2, help="chains per start (default 2)")
    e.add_argument("--jobs", type=int, default=1, help="processes running chains (default 1)")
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
    if args.equilibration:
        return run_equilibration(args)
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


STUDY_BURN_IN = 3000
"""The burn-in of the shipped study (sweeps), judged against 20 tau_max."""


def _one_chain(job):
    from ..sources.snooker import equilibration_series

    n, records, every, seed, start, chain = job
    seq = np.random.SeedSequence(seed, spawn_key=(n, 0 if start == "uniform" else 1, chain))
    out = equilibration_series(n, records, every, seq, start=start)
    return n, start, out


def _per_size(values, rows, name):
    from ..errors import InvalidInputError

    if len(values) > len(rows):
        raise InvalidInputError(f"{name}: expected at most one value per --rows value, got {len(values)}")
    return {n: values[min(k, len(values) - 1)] for k, n in enumerate(rows)}


def run_equilibration(args):
    from .. import _check
    from ..sources.snooker import equilibration_analysis, growth_exponent, snooker_geometry

    rows = [snooker_geometry(n).n_rows for n in args.rows]
    sweeps = _per_size(args.sweeps, rows, "sweeps")
    every = _per_size(args.every, rows, "every")
    chains = _check.integer("chains", args.chains, minimum=1)
    jobs_n = _check.integer("jobs", args.jobs, minimum=1)
    seed = _check.integer("seed", args.seed, minimum=0)
    jobs = []
    for n in rows:
        _check.integer("sweeps", sweeps[n], minimum=8)
        ev = every[n] or max(1, sweeps[n] // 20000)
        _check.integer("every", ev, minimum=1)
        every[n] = ev
        jobs += [(n, max(8, sweeps[n] // ev), ev, seed, start, c) for start in ("uniform", "far") for c in range(chains)]
    t0, c0 = time.perf_counter(), time.process_time()
    if jobs_n > 1:
        import multiprocessing

        with multiprocessing.get_context("spawn").Pool(jobs_n) as pool:
            results = pool.map(_one_chain, jobs, chunksize=1)
    else:
        results = [_one_chain(j) for j in jobs]
    total_wall = time.perf_counter() - t0
    table, detail = [], {}
    for n in rows:
        u = [r for m, s, r in results if m == n and s == "uniform"]
        f = [r for m, s, r in results if m == n and s == "far"]
        an = equilibration_analysis(u, f)
        obs = an["observables"]
        lr = obs["lr_bottom"]
        g = snooker_geometry(n)
        table.append({
            "n": n, "bonds": g.n_bonds, "sweeps": an["sweeps"], "every": an["every"], "chains": f"{len(u)}+{len(f)}",
            "wall_s": an["wall_s"], "cpu_s": an["cpu_s"], "tau_max": an["tau_max"], "slowest": an["slowest"],
            "all_reliable": "yes" if an["all_reliable"] else "no", "max|diff|/sigma": max(abs(v["diff_sigma"]) for v in obs.values()),
            "relax_far(lr_bottom)": lr["relax"], "far_start/sd": lr["start_sigma"], "burn_in_used": an["burn_in"],
            "burn_in_ok": "yes" if an["burn_in_ok"] else "no", "rec_burn_in": an["recommended_burn_in"],
            "study_3000_ok": _verdict(an),
        })
        detail[n] = an
    print("snooker equilibration (tau in sweeps; two starts: uniform, far = LP vertex of lr_bottom pushed 1% inside;"
          " recommended burn-in = 20 tau_max)")
    print_table(table, list(table[0]))
    for n, an in detail.items():
        print(f"\nn = {n}: per observable (burn-in {an['burn_in']:g} sweeps cut; reliable = run >= 50 tau, window and"
              f" batch-means estimates agree, spacing resolves tau; m2_peak at f = {an['f_peak']:g})")
        print_table([{"observable": k, "tau": v["tau"], "tau_err": v["tau_err"], "tau_bm": v["tau_bm"],
                      "tau_bm_err": v["tau_bm_err"], "run/tau": v["length_over_tau"],
                      "reliable": "yes" if v["reliable"] else "no", "mean_uniform": v["mean_uniform"],
                      "mean_far": v["mean_far"], "diff/sigma": v["diff_sigma"], "far_start/sd": v["start_sigma"],
                      "relax_far": v["relax"]} for k, v in an["observables"].items()],
                    ["observable", "tau", "tau_err", "tau_bm", "tau_bm_err", "run/tau", "reliable", "mean_uniform",
                     "mean_far", "diff/sigma", "far_start/sd", "relax_far"])
    fits = []
    if len(rows) >= 2:
        names = detail[rows[0]]["names"]
        for k in names:
            t = np.array([max(detail[n]["observables"][k]["tau"], detail[n]["observables"][k]["tau_bm"]) for n in rows])
            e = np.array([detail[n]["observables"][k]["tau_err"] for n in rows])
            fit = growth_exponent(rows, t, np.maximum(e, 1e-3 * t))
            rel = [n for n in rows if detail[n]["observables"][k]["reliable"]]
            fits.append({"observable": k, "z": fit["z"], "z_err": fit["z_err"], "A": fit["A"], "chi2": fit["chi2"],
                         "dof": fit["dof"], "reliable_sizes": " ".join(map(str, rel)) or "none"})
        print("\ntau = A n^z (weighted least squares in log tau, all sizes; z_err scaled by sqrt(chi2/dof) when > 1;"
              " tau at an unreliable size is a lower bound)")
        print_table(fits, ["observable", "z", "z_err", "A", "chi2", "dof", "reliable_sizes"])
    print(f"\ntotal wall {total_wall:.1f} s, CPU of this process {time.process_time() - c0:.1f} s (chains' own CPU in the table)")
    if args.json:
        write_json(args.json, {"equilibration": table, "fits": fits, "wall_s": total_wall,
                               "detail": {str(n): _plain(an) for n, an in detail.items()}})
    return 0


def _verdict(an):
    """Does the study's burn-in cover 20 tau_max? 'no' when the recommended burn-in already exceeds
    it (a tau from a short run is a lower bound), 'yes' when it does not and every tau is
    reliable, else 'unknown'."""
    if an["recommended_burn_in"] > STUDY_BURN_IN:
        return "no"
    return "yes" if an["all_reliable"] else "unknown"


def _plain(obj):
    if isinstance(obj, dict):
        return {str(k): _plain(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_plain(v) for v in obj]
    if isinstance(obj, np.generic):
        return obj.item()
    return obj
