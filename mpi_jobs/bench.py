"""Ensemble-job benchmarks: rank scaling of a spec, and a reduced paper study extrapolated.

    python mpi_jobs/bench.py scaling [--spec mpi_jobs/demo.toml] [--ranks 1 2] [--repeats 1]
    python mpi_jobs/bench.py paper [--count 3] [--ranks 2]
    (add --json-out PATH to keep the figures)

Each run is a real `mpiexec -n R python mpi_jobs/ensemble.py` job into a fresh temporary file,
after one warm-up so that every run loads the numba cache instead of compiling. Throughput is
tasks per second of the computing phase (from the first task handed out to the last result),
taken from the job's own --summary-json; the ratio is against the 1-rank run of the same spec,
measured in the same invocation (the machine is shared and noisy: repeat and compare medians).
Where the rest of a 2x goes: each rank's busy fraction (time inside tasks / computing time),
the tail (ranks idle at the end because tasks are coarse), the writer process and rank 0's
coordination share a core with the work.
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time

HERE = os.path.dirname(os.path.abspath(__file__))
ENSEMBLE = os.path.join(HERE, "ensemble.py")


def run(spec, ranks, tmp, *extra):
    out = os.path.join(tmp, f"bench_{ranks}_{time.monotonic_ns()}.h5")
    summary = out + ".json"
    cmd = [shutil.which("mpiexec") or "mpiexec", "-n", str(ranks), sys.executable, ENSEMBLE, spec, "--out", out,
           "--no-warmup", "--summary-json", summary, "--progress-interval", "1e9", *map(str, extra)]
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        raise SystemExit(f"bench: job failed ({' '.join(cmd)}):\n{proc.stderr}")
    with open(summary) as fh:
        s = json.load(fh)
    os.remove(out)
    s["process_wall_s"] = wall
    return s


def describe(s):
    busy = [v["busy_s"] / s["compute_s"] for v in s["per_rank"].values()]
    return {
        "ranks": s["ranks"], "tasks": s["done"], "failed": s["failed"], "compute_s": s["compute_s"],
        "job_wall_s": s["wall_s"], "process_wall_s": s["process_wall_s"], "throughput_per_s": s["throughput_per_s"],
        "busy_fraction": [round(b, 4) for b in busy], "tasks_per_rank": [v["tasks"] for v in s["per_rank"].values()],
        "writer_s": s.get("writer", {}).get("write_s", 0.0) + s.get("writer", {}).get("tables_s", 0.0),
        "task_s_total": sum(v["busy_s"] for v in s["per_rank"].values()),
        "task_cpu_s_total": sum(v.get("cpu_s", 0.0) for v in s["per_rank"].values()),
    }


def warm(spec):
    subprocess.run([sys.executable, "-m", "forcechains.warmup", spec], check=True, capture_output=True)


def scaling(args):
    warm(args.spec)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for _ in range(args.repeats):
            for ranks in args.ranks:
                rows.append(describe(run(args.spec, ranks, tmp, *(["--count", args.count] if args.count else []))))
                print(json.dumps(rows[-1]), flush=True)
    by = {r: [x for x in rows if x["ranks"] == r] for r in args.ranks}
    base = statistics.median(x["throughput_per_s"] for x in by[args.ranks[0]])
    print(f"\nspec {args.spec}: median throughput (tasks/s) and ratio to {args.ranks[0]} rank(s), {args.repeats} repeat(s)")
    print(f"{'ranks':>5} {'tasks/s':>9} {'ratio':>6} {'compute_s':>9} {'sum task_s':>10} {'sum cpu_s':>9} "
          f"{'busy %':>10} {'writer_s':>8}")
    for r in args.ranks:
        med = statistics.median(x["throughput_per_s"] for x in by[r])
        last = by[r][-1]
        print(f"{r:>5} {med:>9.4g} {med / base:>6.3f} {last['compute_s']:>9.2f} {last['task_s_total']:>10.2f} "
              f"{last['task_cpu_s_total']:>9.2f} {'/'.join(f'{100 * b:.0f}' for b in last['busy_fraction']):>10} "
              f"{last['writer_s']:>8.2f}")
    print("busy % = time inside tasks / computing time per rank; sum task_s / sum cpu_s > 1 means the cores were "
          "shared with other processes (task wall time inflated)")
    return {"spec": args.spec, "runs": rows, "baseline_ranks": args.ranks[0]}


def paper(args):
    spec = os.path.join(HERE, "paper.toml")
    warm(spec)
    with tempfile.TemporaryDirectory() as tmp:
        s = describe(run(spec, args.ranks[-1], tmp, "--count", args.count))
    from forcechains.spec import load_spec

    full = sum(p.count for p in load_spec(spec).sets)
    per_task = s["compute_s"] / s["tasks"]
    estimate = full / s["throughput_per_s"]
    print(json.dumps(s))
    print(f"\npaper spec at count {args.count} per set on {s['ranks']} rank(s): {s['tasks']} tasks "
          f"({s['failed']} failed) in {s['compute_s']:.1f} s computing, {s['job_wall_s']:.1f} s job wall; "
          f"{per_task:.2f} s per task per job, mean task {s['task_s_total'] / s['tasks']:.2f} s wall, "
          f"{s['task_cpu_s_total'] / s['tasks']:.2f} s CPU")
    cpu_estimate = full * s["task_cpu_s_total"] / s["tasks"] / s["ranks"]
    print(f"extrapolated full study ({full} tasks): {estimate:.0f} s = {estimate / 3600:.2f} h on {s['ranks']} rank(s) "
          f"at this run's throughput; {cpu_estimate:.0f} s = {cpu_estimate / 3600:.2f} h from task CPU time "
          f"(unshared cores, perfect balance)")
    return {"paper": s, "full_tasks": full, "extrapolated_s": estimate, "extrapolated_cpu_bound_s": cpu_estimate}


def main(argv=None):
    p = argparse.ArgumentParser(prog="mpi_jobs/bench.py", description=__doc__.split("\n\n")[0])
    sub = p.add_subparsers(dest="what", required=True)
    a = sub.add_parser("scaling")
    a.add_argument("--spec", default=os.path.join(HERE, "demo.toml"))
    a.add_argument("--ranks", type=int, nargs="+", default=[1, 2])
    a.add_argument("--repeats", type=int, default=1)
    a.add_argument("--count", type=int, default=None, help="override every set's count")
    b = sub.add_parser("paper")
    b.add_argument("--count", type=int, default=3)
    b.add_argument("--ranks", type=int, nargs="+", default=[2])
    for q in (a, b):
        q.add_argument("--json-out", default=None)
    args = p.parse_args(argv)
    result = scaling(args) if args.what == "scaling" else paper(args)
    if args.json_out:
        with open(args.json_out, "w") as fh:
            json.dump(result, fh, indent=2, sort_keys=True)


if __name__ == "__main__":
    main()
