"""`forcechains bench friction`: wall time of a frictional Hertz-Mindlin packing against the
static tolerance, and where the time goes.

Per seed it records the first wall time at which the state is static at tolerance t, for
t = 1e-2 ... 1e-6: max residual force and torque / <F_n> < t, |p / p_target - 1| < 100 t, and
kinetic energy per grain < 1e-12 (t / 1e-6)^2 (so t = 1e-6 is the default criterion of
docs/science.md, Packings). The baseline, measured in the same process, is the time of one DEM step on the
final packing (1000 steps at fixed cell, same kernel): total wall / baseline = steps-equivalent,
a figure the machine's load does not move much. Time is split into the overlap relaxation,
the compression up to 1 % of the target pressure and the final settling; the step cost into the
pair (contact) loop and the per-grain updates (the same kernel run with an empty pair list).
cpu_s (process time) is reported beside wall_s: on a shared machine it is the figure that does not
grow with other users' load.
"""
from __future__ import annotations

import math
import statistics
import time

import numpy as np

from . import print_table, write_json

LEVELS = (1e-2, 1e-3, 1e-4, 1e-5, 1e-6)


def register(topics):
    p = topics.add_parser("friction", help="frictional DEM packing: time against static tolerance")
    p.add_argument("--n", type=int, default=10000, help="grains (default 10000)")
    p.add_argument("--pressure", type=float, default=1e-3, help="target pressure in E' (default 1e-3)")
    p.add_argument("--friction", type=float, default=0.5, help="Coulomb mu (default 0.5)")
    p.add_argument("--polydispersity", type=float, default=0.2)
    p.add_argument("--seeds", type=int, default=3, help="number of seeds 0..k-1 (default 3)")
    p.add_argument("--json", default=None, help="also write the results to this JSON file")
    p.set_defaults(run=run)


def _static_at(rec, t):
    return (
        rec["force_residual"] < t
        and rec["torque_residual"] < t
        and rec["pressure_error"] < 100 * t
        and rec["ke_per_grain"] < 1e-12 * (t / 1e-6) ** 2
    )


def _step_cost(packing, mu, n_steps=1000):
    """Seconds per DEM step on `packing` at fixed cell: with its pairs, and with none."""
    from ..packing import dem
    from ..packing._dem_kernels import DemCoefficients, _dem_steps_kernel

    st = dem._State(packing.positions, packing.radii, packing.box_length, packing.params["skin"])
    coef = DemCoefficients(dt=float(packing.info["dt_final"]), mu=float(mu),
                           kt_factor=dem.shear_stiffness_factor(packing.params["poisson"]), tau_n=1.0, tau_t=1.0,
                           drag=0.0, p_target=float(packing.params["pressure"]), rate_max=0.0, err_width=0.1,
                           skin=float(packing.params["skin"]), r_max=float(packing.radii.max()),
                           r_min=float(packing.radii.min()))
    out = {}
    for label, pi, pj in (("full", st.pi, st.pj), ("grains_only", st.pi[:0], st.pj[:0])):
        ft = np.zeros(pi.shape[0])
        ap = np.zeros(pi.shape[0])
        args = (st.pos.copy(), st.vel.copy(), st.omg.copy(), st.frc.copy(), st.trq.copy(), st.disp.copy(),
                st.box.copy(), st.radii, st.mass, st.inertia, pi, pj, ft, ap, coef)
        t0 = time.perf_counter()
        done = _dem_steps_kernel(*args, n_steps, True)[0]
        out[label] = (time.perf_counter() - t0) / max(done, 1)
    return out


def run(args):
    from ..errors import ConvergenceError
    from ..packing.dem import make_frictional_packing

    make_frictional_packing(32, args.pressure, args.polydispersity, 0, args.friction)  # compile
    rows, level_rows, results = [], [], []
    for seed in range(args.seeds):
        history = []
        try:
            pk = make_frictional_packing(args.n, args.pressure, args.polydispersity, seed, args.friction,
                                         monitor=history.append)
        except ConvergenceError as exc:
            pk = exc.state
        info = pk.info
        cost = _step_cost(pk, args.friction)
        reach = {}
        for t in LEVELS:
            hit = next((r for r in history if _static_at(r, t)), None)
            reach[t] = hit["wall_s"] if hit else math.nan
        wall = info["wall_s"]
        compress = info["wall_to_pressure_1pct"] - info["relax_wall_s"]
        row = dict(
            seed=seed, converged=info["converged"], wall_s=wall, cpu_s=info["cpu_s"], steps=info["iterations"],
            ms_per_step=1e3 * info["kernel_s"] / info["iterations"],
            baseline_ms_step=1e3 * cost["full"], steps_equiv=wall / cost["full"],
            kernel_pct=100 * info["kernel_s"] / wall, rebuild_pct=100 * info["rebuild_s"] / wall,
            relax_pct=100 * info["relax_wall_s"] / wall, compress_pct=100 * compress / wall,
            settle_pct=100 * (wall - info["wall_to_pressure_1pct"]) / wall,
            pair_loop_pct=100 * (1 - cost["grains_only"] / cost["full"]),
            z=info["z"], z_nr=info["z_no_rattlers"],
            ft_max=info["max_ft_over_mean_fn"], ft_mean=info["mean_ft_over_mean_fn"],
        )
        rows.append(row)
        results.append(dict(row, reach=reach, info=info))
        level_rows.append(reach)
    print(f"frictional Hertz-Mindlin DEM: n={args.n}, p={args.pressure:g}, mu={args.friction:g}, "
          f"d={args.polydispersity:g}")
    cols = ["seed", "converged", "wall_s", "cpu_s", "steps", "ms_per_step", "baseline_ms_step", "steps_equiv",
            "kernel_pct", "rebuild_pct", "relax_pct", "compress_pct", "settle_pct", "pair_loop_pct",
            "z", "z_nr", "ft_max", "ft_mean"]
    print_table(rows, cols)
    print()
    table = []
    for t in LEVELS:
        times = [r[t] for r in level_rows]
        finite = [x for x in times if math.isfinite(x)]
        table.append(dict(tolerance=t, median_wall_s=statistics.median(finite) if finite else math.nan,
                          reached=f"{len(finite)}/{len(times)}"))
    print_table(table, ["tolerance", "median_wall_s", "reached"])
    med = statistics.median(r["wall_s"] for r in rows)
    med_cpu = statistics.median(r["cpu_s"] for r in rows)
    print(f"\nmedian time to static (default tolerances) over {len(rows)} seeds: wall {med:.1f} s, "
          f"cpu {med_cpu:.1f} s (the machine's load inflates wall, not cpu)")
    if args.json:
        write_json(args.json, dict(n=args.n, pressure=args.pressure, friction=args.friction,
                                   polydispersity=args.polydispersity, median_wall_s=med, median_cpu_s=med_cpu,
                                   levels=[dict(r) for r in table], seeds=_jsonable(results)))
    return 0


def _jsonable(obj):
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, (np.floating, float)):
        return None if not math.isfinite(float(obj)) else float(obj)
    if isinstance(obj, np.integer):
        return int(obj)
    return obj
