"""`forcechains bench lammps`: the frictionless Hertz packing generator against LAMMPS, whole process.

Both codes run as child processes from the same random start (forcechains.packing.initial_state:
radii uniform in [1 - d, 1 + d], centres uniform at area fraction 0.6), alternating per seed; for
each the wall time, CPU time (user + system) and peak RSS come from os.wait4 on the child.
Both final states are judged by the same function, contacts.packing_stats (area fraction,
virial pressure in forcechains units, residual = max |net force| over non-rattlers / <F>).

forcechains: `python -m forcechains pack --n N --pressure p --polydispersity d --seed s --count 1
--residual-tol rtol --pressure-tol ptol` (start-up, numba cache load, minimisation and the HDF5
write). The numba cache is warmed by one small run before the timings.

LAMMPS: the venv's python runs a driver (DRIVER below) that loads liblammps, reads the start
(read_data) and loops: min_style fire at fixed box (min_modify norm max: stops when every
grain's |F_i| <= ftol), then change_box x/y scale toward the target pressure (secant on p^(2/3)
against the area fraction, Hertz's p ~ (phi - phi_c)^(3/2)), until the state meets the same
two tolerances as forcechains: |p / p_target - 1| <= ptol after a minimisation with
ftol = rtol * <F>, <F> = 2 A p_2D / N_contacts (distance of a contact taken as one mean
diameter). Intermediate minimisations stop at ftol = max(rtol, min(1e-3, 1e-2 |p / p_target - 1|
of the previous one)) <F> (rtol <F> once the pressure is within ptol). Pair style gran/hertz/history with Kn = 1 and Kt = gamma_n = gamma_t
= xmu = 0 (or pair granular: hertz 1 0, tangential linear_nohistory 0 0): F = Kn sqrt(R_eff)
delta^(3/2), no damping, no tangential force. Unit masses (like forcechains' FIRE), time step
dt = dt_max / tmax with dt_max = 0.45 / sqrt(<dF/d delta>) at the target (forcechains' dt_factor).

Units. forcechains: lengths in the mean radius R, F = (2/3) E' sqrt(R*) n^(3/2), p = p_2D / (2R)
in E'. LAMMPS input: lengths in the mean diameter D = 2R, F = K sqrt(R_eff) n^(3/2) with K = 1,
p_2D in K D. The same law needs K = (2/3) E'; p_2D = p_L K D = p_fc E' 2R, so
p_fc = p_L K D / (E' 2R) = (2/3) p_L (lammps_pressure below).
"""
from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import tempfile
import threading
import time

import numpy as np

from . import print_table, write_json

ENV_PYTHON = "FORCECHAINS_LAMMPS_PYTHON"
PAIR_STYLES = ("gran/hertz/history", "granular")

# pressure: forcechains p = p_2D / (2R) in E' -> LAMMPS p_2D in K D (K = 2E'/3, D = 2R)
LAMMPS_PER_FORCECHAINS_PRESSURE = 1.5


def lammps_pressure(p_forcechains):
    """LAMMPS target p_2D in K<D> for a forcechains pressure p = p_2D / (2R) in E' (module doc)."""
    return LAMMPS_PER_FORCECHAINS_PRESSURE * p_forcechains


def register(topics):
    p = topics.add_parser("lammps", help="packing generator against LAMMPS (whole process, wall/CPU/RSS)",
                          description=__doc__)
    p.add_argument("--n", type=int, nargs="+", default=[10000, 40000], help="grain numbers (default 10000 40000)")
    p.add_argument("--pressure", type=float, default=1e-3 / LAMMPS_PER_FORCECHAINS_PRESSURE,
                   help="target p in forcechains units, E' (default 6.667e-4 = LAMMPS 1e-3)")
    p.add_argument("--polydispersity", type=float, default=0.1)
    p.add_argument("--seeds", type=int, default=2, help="seeds 0..K-1 (default 2)")
    p.add_argument("--residual-tol", type=float, default=1e-10,
                   help="both codes: max |net force| / <F> (default 1e-10, forcechains' default)")
    p.add_argument("--pressure-tol", type=float, default=1e-8,
                   help="both codes: |p / p_target - 1| (default 1e-8, forcechains' default)")
    p.add_argument("--lammps-python", default=None,
                   help=f"python of a venv with the lammps module (default ${ENV_PYTHON})")
    p.add_argument("--pair", choices=PAIR_STYLES, default=PAIR_STYLES[0], help="LAMMPS pair style")
    p.add_argument("--time-limit", type=float, default=3600.0, help="seconds per run before it is killed")
    p.add_argument("--workdir", default=None, help="keep the inputs, logs and outputs here (default: temporary)")
    p.add_argument("--json", default=None, help="also write the results to this JSON file")
    p.set_defaults(run=run)


# ---------------------------------------------------------------------------------------------
# LAMMPS side


def find_lammps_python(path=None):
    """The python of a LAMMPS venv: `path`, else $FORCECHAINS_LAMMPS_PYTHON; None if neither is set.

    Raises InvalidInputError if the path is given but is not an executable file.
    """
    from ..errors import InvalidInputError

    path = path or os.environ.get(ENV_PYTHON)
    if not path:
        return None
    if not (os.path.isfile(path) and os.access(path, os.X_OK)):
        raise InvalidInputError(f"lammps-python: expected an executable python, got {path!r}")
    return os.path.abspath(path)


def lammps_env(python):
    """Environment for the LAMMPS child: the venv's lib/ (pip's libmpi.so) on LD_LIBRARY_PATH."""
    env = dict(os.environ)
    lib = os.path.join(os.path.dirname(os.path.dirname(python)), "lib")
    if os.path.isdir(lib):
        env["LD_LIBRARY_PATH"] = lib + (":" + env["LD_LIBRARY_PATH"] if env.get("LD_LIBRARY_PATH") else "")
    env["OMP_NUM_THREADS"] = "1"
    return env


def write_data(path, positions, radii, box_length):
    """LAMMPS data file (atom_style sphere, 2d) of a forcechains state, lengths in the mean diameter.

    forcechains lengths are in the mean radius R, so positions and box are halved and the
    diameter 2 r / (2R) is numerically r. Density 1 (masses are set to 1 in the input).
    """
    pos = np.asarray(positions, dtype=np.float64) / 2.0
    half = float(box_length) / 2.0
    with open(path, "w") as fh:
        fh.write(f"forcechains initial_state\n\n{len(radii)} atoms\n1 atom types\n\n"
                 f"0 {half!r} xlo xhi\n0 {half!r} ylo yhi\n-0.5 0.5 zlo zhi\n\nAtoms # sphere\n\n")
        for k in range(len(radii)):
            fh.write(f"{k + 1} 1 {float(radii[k])!r} 1.0 {float(pos[k, 0])!r} {float(pos[k, 1])!r} 0.0\n")


def read_dump(path):
    """(positions in forcechains units wrapped into [0, L), radii, L) from the driver's final dump."""
    with open(path) as fh:
        lines = fh.read().splitlines()
    k = lines.index("ITEM: BOX BOUNDS pp pp pp")
    xlo, xhi = (float(v) for v in lines[k + 1].split()[:2])
    ylo, yhi = (float(v) for v in lines[k + 2].split()[:2])
    start = next(i for i, s in enumerate(lines) if s.startswith("ITEM: ATOMS")) + 1
    data = np.array([[float(v) for v in s.split()] for s in lines[start:] if s.strip()])
    data = data[np.argsort(data[:, 0])]
    lx = xhi - xlo
    if not math.isclose(lx, yhi - ylo, rel_tol=1e-12):
        raise ValueError(f"expected a square LAMMPS box, got {lx} x {yhi - ylo}")
    x = np.mod(data[:, 1:3] - [xlo, ylo], lx)
    x[x >= lx] = 0.0
    return 2.0 * x, data[:, 3].copy(), 2.0 * lx


def mean_stiffness_lammps(p_forcechains):
    """<dF/d delta> at the target in LAMMPS units (K D): forcechains' k_guess (fire.py) times 3/4."""
    k_fc = math.sqrt(0.5 * (2.0 * p_forcechains / 0.471) ** (2.0 / 3.0))
    # dF/dn: forces in E'R^2 -> K D^2 is (3/2) / 4, lengths R -> D is 1 / 2: k_L = k_fc (3/8) * 2
    return 0.75 * k_fc


DRIVER = r'''
import json, math, sys, time
cfg = json.load(open(sys.argv[1]))
from lammps import lammps
lmp = lammps(cmdargs=["-log", cfg["log"], "-screen", "none", "-nocite"])
if cfg["pair"] == "granular":
    pair = ["pair_style granular", "pair_coeff * * hertz 1.0 0.0 tangential linear_nohistory 0.0 0.0"]
else:
    pair = ["pair_style gran/hertz/history 1.0 0.0 0.0 0.0 0.0 0", "pair_coeff * *"]
lmp.commands_list([
    "units lj", "dimension 2", "boundary p p p", "atom_style sphere", "atom_modify map array",
    "comm_modify vel yes", "read_data " + cfg["data"], "set group all mass 1.0", *pair,
    "neighbor %r bin" % cfg["skin"], "neigh_modify delay 0 every 1 check yes", "fix 2d all enforce2d",
    "compute pv all pressure NULL virial", "variable fm atom sqrt(fx*fx+fy*fy)",
    "compute fmx all reduce max v_fm", "compute nc all contact/atom", "compute ncs all reduce sum c_nc",
    "thermo_style custom step c_pv c_fmx c_ncs", "thermo 0", "timestep %r" % cfg["dt"],
    "min_style fire", "min_modify norm max",
])
n = cfg["n"]; pt = cfg["p_target"]; rtol = cfg["residual_tol"]; ptol = cfg["pressure_tol"]
area_grains = cfg["area_grains"]

def box():
    lo, hi = lmp.extract_box()[:2]
    return hi[0] - lo[0]

def minimise(ftol):
    lmp.command("minimize 0.0 %r %d %d" % (ftol, cfg["max_steps"], 10 * cfg["max_steps"]))
    p = lmp.extract_compute("pv", 0, 0); fmax = lmp.extract_compute("fmx", 0, 0)
    nc = 0.5 * lmp.extract_compute("ncs", 0, 0)
    a = box() ** 2
    fmean = 2.0 * a * p / nc if nc > 0 and p > 0 else a * pt / n   # <F> ~ 2 A p_2D / (N_c <l>), <l> ~ 1
    return p, fmax, fmean

t_loop = time.perf_counter()
log = []
jammed = []          # (phi, (p / pt)^(2/3)) of jammed states
phi_low = None       # largest unjammed area fraction
err = math.inf
tol_used = None
p = fmean = 0.0
for it in range(cfg["max_box_iterations"]):
    # at the target pressure the next minimisation is the full-tolerance one
    rel = rtol if err <= ptol else max(rtol, min(1e-3, 1e-2 * err))
    # force scale: <F> of the last jammed state, else the <F> expected at the target pressure
    scale = fmean if it and p >= 1e-2 * pt else box() ** 2 * pt / n
    p, fmax, fmean = minimise(rel * scale)
    phi = area_grains / box() ** 2
    err = abs(p / pt - 1.0)
    steps = lmp.extract_global("ntimestep")
    log.append({"phi": phi, "p": p, "fmax_over_F": fmax / fmean, "tol": rel, "steps": steps})
    if err <= ptol and fmax <= rtol * fmean:
        break
    if err <= ptol:
        continue                   # pressure is there: minimise again at the full tolerance
    if p < 1e-2 * pt:
        phi_low = phi if phi_low is None else max(phi_low, phi)
        jammed = [j for j in jammed if j[0] > phi]
        new = phi * 1.05
    else:
        jammed.append((phi, (p / pt) ** (2.0 / 3.0)))
        if len(jammed) >= 2 and jammed[-1][0] != jammed[-2][0]:
            (f1, y1), (f2, y2) = jammed[-2], jammed[-1]
            slope = (y2 - y1) / (f2 - f1)
        else:
            slope = 0.0
        if not slope > 0:
            f0 = phi_low if phi_low is not None else 0.8 * phi
            slope = jammed[-1][1] / (phi - f0)
        new = phi + (1.0 - jammed[-1][1]) / slope
    new = min(max(new, phi / 1.05), phi * 1.05)
    s = math.sqrt(phi / new)
    lmp.command("change_box all x scale %r y scale %r remap" % (s, s))
lmp.command("write_dump all custom %s id x y diameter modify sort id format float %%.17g" % cfg["dump"])
loop_s = time.perf_counter() - t_loop
json.dump({"log": log, "steps": lmp.extract_global("ntimestep"), "box_iterations": len(log), "loop_s": loop_s,
           "p": p, "fmax_over_F": fmax / fmean, "converged": err <= ptol and fmax <= rtol * fmean},
          open(cfg["result"], "w"))
lmp.close()
'''


# ---------------------------------------------------------------------------------------------
# timing


_TRAMPOLINE = (
    "import json, os, sys\n"
    "pid = os.fork()\n"
    "if pid == 0:\n"
    "    os.execvp(sys.argv[2], sys.argv[2:])\n"
    "_, st, ru = os.wait4(pid, 0)\n"
    "json.dump([ru.ru_utime, ru.ru_stime, ru.ru_maxrss, os.waitstatus_to_exitcode(st)], open(sys.argv[1], 'w'))\n"
    "sys.exit(0)\n")


def timed_child(cmd, env, stdout_path, time_limit, cwd=None):
    """Run `cmd`; (return code, wall s, CPU s (user + system), peak RSS MB) of that process.

    The rusage is taken by a small parent of `cmd` (/usr/bin/time, else a python trampoline),
    not by this process: on Linux a process exec'd straight from a large parent starts its
    ru_maxrss at the parent's peak. Wall time is measured here (includes that parent's ~ms).
    The process group is killed after `time_limit` seconds (return code then -9).
    """
    usage_path = stdout_path + ".rusage"
    if os.path.exists(usage_path):
        os.remove(usage_path)
    if os.access("/usr/bin/time", os.X_OK):
        wrapper = ["/usr/bin/time", "-o", usage_path, "-f", "%U %S %M %x"]
    else:
        wrapper = [sys.executable, "-S", "-c", _TRAMPOLINE, usage_path]
    with open(stdout_path, "w") as out:
        t0 = time.perf_counter()
        proc = subprocess.Popen(wrapper + list(cmd), env=env, stdout=out, stderr=subprocess.STDOUT, cwd=cwd,
                                start_new_session=True)
        killed = []

        def kill():
            killed.append(True)
            os.killpg(proc.pid, 9)

        timer = threading.Timer(time_limit, kill)
        timer.start()
        try:
            proc.wait()
        finally:
            timer.cancel()
        wall = time.perf_counter() - t0
    if killed or not os.path.exists(usage_path):
        return -9, wall, math.nan, math.nan
    with open(usage_path) as fh:
        text = fh.read().split()
    if wrapper[0] == "/usr/bin/time":
        # on a non-zero exit GNU time writes "Command exited with non-zero status k" first
        utime, stime, maxrss, rc = float(text[-4]), float(text[-3]), float(text[-2]), int(text[-1])
    else:
        utime, stime, maxrss, rc = json.loads(" ".join(text))
    return rc, wall, utime + stime, maxrss / 1024.0


def _package_env():
    env = dict(os.environ)
    root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    env["PYTHONPATH"] = root + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    return env


def run_forcechains(n, pressure, d, seed, rtol, ptol, work, time_limit):
    """One `forcechains pack` child; the timing and the stored packing's packing_stats."""
    from .. import io

    out = os.path.join(work, f"fc_n{n}_s{seed}.h5")
    if os.path.exists(out):
        os.remove(out)
    cmd = [sys.executable, "-m", "forcechains", "pack", "--n", str(n), "--pressure", repr(pressure),
           "--polydispersity", repr(d), "--seed", str(seed), "--count", "1", "--out", out, "--json", "--quiet",
           "--residual-tol", repr(rtol), "--pressure-tol", repr(ptol)]
    rc, wall, cpu, rss = timed_child(cmd, _package_env(), out + ".stdout", time_limit)
    row = {"code": "forcechains", "returncode": rc, "wall_s": wall, "cpu_s": cpu, "rss_mb": rss}
    if rc == 0:
        with io.open_store(out) as f:
            (_, _, packing), = list(io.read_packings(f))
        row.update(_judge(packing.positions, packing.radii, packing.box_length, pressure))
        row["inner_wall_s"] = float(packing.info.get("wall_s", math.nan))  # minimize_enthalpy's wall time
        row["steps"] = int(packing.info.get("iterations", 0))
        row["newton_iterations"] = int(packing.info.get("newton_iterations", 0))
    return row


def run_lammps(python, n, pressure, d, seed, rtol, ptol, work, time_limit, pair="gran/hertz/history",
               max_steps=1_000_000, dt_factor=0.45):
    """One LAMMPS child (DRIVER) from forcechains' initial state; timing and packing_stats."""
    from ..packing import initial_state

    tag = os.path.join(work, f"lmp_n{n}_s{seed}")
    positions, radii, box = initial_state(n, d, seed)
    write_data(tag + ".data", positions, radii, box)
    driver = os.path.join(work, "lammps_driver.py")
    with open(driver, "w") as fh:
        fh.write(DRIVER)
    for suffix in (".dump", ".result.json"):
        if os.path.exists(tag + suffix):
            os.remove(tag + suffix)
    k = mean_stiffness_lammps(pressure)
    cfg = {"data": tag + ".data", "log": tag + ".log", "dump": tag + ".dump", "result": tag + ".result.json",
           "n": n, "p_target": lammps_pressure(pressure), "residual_tol": rtol, "pressure_tol": ptol,
           "pair": pair, "skin": 0.15, "dt": 0.1 * dt_factor / math.sqrt(k), "max_steps": max_steps,
           "max_box_iterations": 200, "area_grains": float(np.pi * np.sum((radii / 2.0) ** 2))}
    with open(tag + ".json", "w") as fh:
        json.dump(cfg, fh)
    rc, wall, cpu, rss = timed_child([python, driver, tag + ".json"], lammps_env(python), tag + ".stdout",
                                     time_limit)
    row = {"code": "lammps", "returncode": rc, "wall_s": wall, "cpu_s": cpu, "rss_mb": rss}
    if rc == 0:
        with open(cfg["result"]) as fh:
            res = json.load(fh)
        x, r, length = read_dump(cfg["dump"])
        row.update(_judge(x, r, length, pressure))
        row.update(steps=int(res["steps"]), box_iterations=int(res["box_iterations"]), inner_wall_s=res["loop_s"],
                   lammps_pressure=res["p"], lammps_converged=bool(res["converged"]))
    return row


def _judge(positions, radii, box, pressure):
    """packing_stats figures of a final state (forcechains units) - the same judge for both codes."""
    from ..contacts import packing_stats
    from ..records import Packing

    st = packing_stats(Packing(positions, radii, box, "hertz", {"pressure": pressure}, {}))
    return {"area_fraction": st["area_fraction"], "pressure": st["virial_pressure"],
            "pressure_error": st["pressure_error"], "residual": st["residual"], "z": st["z"],
            "n_rattlers": st["n_rattlers"]}


def numba_cache_files():
    """Number of numba cache index files of the packing kernels (0 = the cache is cold)."""
    from .. import packing

    cache = os.path.join(os.path.dirname(packing.__file__), "__pycache__")
    return sum(1 for f in os.listdir(cache) if f.endswith(".nbi")) if os.path.isdir(cache) else 0


# ---------------------------------------------------------------------------------------------


def run(args):
    from ..errors import InvalidInputError

    python = find_lammps_python(args.lammps_python)
    if python is None:
        raise InvalidInputError(f"lammps-python: expected --lammps-python or ${ENV_PYTHON} (a python with the "
                                "lammps module), got neither")
    if args.seeds < 1 or any(n < 2 for n in args.n):
        raise InvalidInputError("seeds, n: expected seeds >= 1 and every n >= 2")
    work = args.workdir or tempfile.mkdtemp(prefix="fc_bench_lammps_")
    os.makedirs(work, exist_ok=True)
    p, d, rtol, ptol = args.pressure, args.polydispersity, args.residual_tol, args.pressure_tol
    cold = numba_cache_files() == 0
    # warm-ups (not timed): numba cache of forcechains, page cache of liblammps
    warm = min(200, min(args.n))
    run_forcechains(warm, p, d, 0, rtol, ptol, work, args.time_limit)
    run_lammps(python, warm, p, d, 0, rtol, ptol, work, args.time_limit, args.pair)
    print(f"# p = {p:.6g} (forcechains, E') = {lammps_pressure(p):.6g} (LAMMPS, K<D>); d = {d}; "
          f"tolerances: residual {rtol:g}, pressure {ptol:g}; pair {args.pair}; "
          f"numba cache {'cold before the warm-up run' if cold else 'warm'}; workdir {work}", flush=True)
    rows = []
    for n in args.n:
        for seed in range(args.seeds):
            order = ("lammps", "forcechains") if seed % 2 == 0 else ("forcechains", "lammps")
            for code in order:
                if code == "lammps":
                    row = run_lammps(python, n, p, d, seed, rtol, ptol, work, args.time_limit, args.pair)
                else:
                    row = run_forcechains(n, p, d, seed, rtol, ptol, work, args.time_limit)
                row.update(n=n, seed=seed, kb_per_grain=row["rss_mb"] * 1024.0 / n)
                rows.append(row)
                print(json.dumps(row), flush=True)
    summary = summarise(rows)
    columns = ["n", "code", "runs", "wall_s", "cpu_s", "inner_wall_s", "rss_mb", "kb_per_grain",
               "kb_per_grain_marginal", "area_fraction", "pressure", "residual", "ratio_wall", "ratio_cpu",
               "growth_wall", "growth_cpu", "phi_difference"]
    print_table(summary, columns)
    print("# medians over the converged runs of each (N, code) (residual: the worst); inner_wall_s = the minimisation alone (forcechains: "
          "minimize_enthalpy; LAMMPS: the FIRE/box loop); ratio = LAMMPS / forcechains (same N); growth = "
          f"cost at this N / cost at the smallest N ({min(args.n)}) of the same code; kb_per_grain_marginal = "
          "(RSS - RSS at the smallest N) / (N - smallest N); phi_difference = phi_LAMMPS / phi_forcechains - 1")
    if args.json:
        write_json(args.json, {"bench": "lammps", "pressure": p, "lammps_pressure": lammps_pressure(p),
                               "polydispersity": d, "residual_tol": rtol, "pressure_tol": ptol,
                               "pair": args.pair, "numba_cache": "cold" if cold else "warm",
                               "lammps_python": python, "runs": rows, "summary": summary})
    return 0 if all(r["returncode"] == 0 for r in rows) else 1


def summarise(rows):
    """Median rows per (N, code), with LAMMPS / forcechains ratios and growth against the smallest N."""
    import statistics

    out = []
    ns = sorted({r["n"] for r in rows})
    for n in ns:
        for code in ("lammps", "forcechains"):
            rs = [r for r in rows if r["n"] == n and r["code"] == code and r["returncode"] == 0
                  and r.get("lammps_converged", True)]
            if not rs:
                continue
            med = {k: statistics.median(r[k] for r in rs)
                   for k in ("wall_s", "cpu_s", "inner_wall_s", "rss_mb", "kb_per_grain", "area_fraction",
                             "pressure")}
            med["residual"] = max(r["residual"] for r in rs)
            out.append({"n": n, "code": code, "runs": len(rs), **med})
    by = {(r["n"], r["code"]): r for r in out}
    for r in out:
        fc, lm = by.get((r["n"], "forcechains")), by.get((r["n"], "lammps"))
        if r["code"] == "lammps" and fc:
            r["ratio_wall"] = r["wall_s"] / fc["wall_s"]
            r["ratio_cpu"] = r["cpu_s"] / fc["cpu_s"]
        base = by.get((ns[0], r["code"]))
        if base and r["n"] != ns[0]:
            r["growth_wall"] = r["wall_s"] / base["wall_s"]
            r["growth_cpu"] = r["cpu_s"] / base["cpu_s"]
            r["kb_per_grain_marginal"] = (r["rss_mb"] - base["rss_mb"]) * 1024.0 / (r["n"] - ns[0])
        if lm and fc and r["code"] == "lammps":
            r["phi_difference"] = lm["area_fraction"] / fc["area_fraction"] - 1.0
    return out
