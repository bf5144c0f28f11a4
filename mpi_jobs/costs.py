"""The cost of a job's packings against N: `python mpi_jobs/costs.py JOB.h5 [--json]`.

Per packing set of an ensemble job file: packings done, and the medians of the task's CPU time,
FIRE iterations, FIRE CPU time per iteration, Newton CPU time and the final residual; then the
growth laws cost ∝ N^b fitted by least squares in log-log over the sets of one (law, pressure,
polydispersity). CPU times are those of the thread that ran the task (`cpu_s`), so a shared
machine inflates them less than wall times. Units: seconds.
"""
from __future__ import annotations

import argparse
import json
import sys

import numpy as np

COLUMNS = ("set", "n", "done", "cpu_s", "fire_iterations", "fire_s_per_iteration", "newton_cpu_s", "residual")
LAWS = ("cpu_s", "fire_iterations", "fire_s_per_iteration", "newton_cpu_s")


def set_costs(path) -> list[dict]:
    """One row per packing set with the medians of its finished tasks (COLUMNS)."""
    from forcechains.io.store import group_names, open_store

    rows = []
    with open_store(path) as f:
        if "tasks/packings" not in f:
            raise SystemExit(f"costs.py: error: expected packing tasks in {path!r}, got none")
        for set_ in group_names(f, "tasks/packings"):
            per = []
            for index in group_names(f, f"tasks/packings/{set_}"):
                attrs = f[f"tasks/packings/{set_}/{index}"].attrs
                if not attrs["ok"]:
                    continue
                info = json.loads(attrs["summary"])["info"]
                task = json.loads(attrs["task"])
                per.append((task["params"]["n_particles"], float(attrs["cpu_s"]), info["iterations"],
                            info["fire_cpu_s"] / max(info["iterations"], 1), info["newton_cpu_s"], info["residual"],
                            (task["params"]["law"], task["params"]["pressure"], task["params"]["polydispersity"])))
            if per:
                a = np.array([p[:6] for p in per], dtype=float)
                med = np.median(a, axis=0)
                rows.append(dict(zip(COLUMNS, [set_, int(med[0]), len(per), *map(float, med[1:])]), family=per[0][6]))
    return sorted(rows, key=lambda r: (str(r["family"]), r["n"]))


def growth_laws(rows) -> list[dict]:
    """b of median cost ∝ N^b per (law, pressure, polydispersity) with >= 2 sizes."""
    out = []
    for family in sorted({tuple(r["family"]) for r in rows}, key=str):
        sub = [r for r in rows if tuple(r["family"]) == family]
        if len(sub) < 2:
            continue
        logn = np.log([r["n"] for r in sub])
        law = {"law": family[0], "pressure": family[1], "polydispersity": family[2],
               "n_range": [sub[0]["n"], sub[-1]["n"]]}
        for key in LAWS:
            y = np.array([r[key] for r in sub], dtype=float)
            ok = y > 0
            law[key] = float(np.polyfit(logn[ok], np.log(y[ok]), 1)[0]) if ok.sum() >= 2 else None
        out.append(law)
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="costs.py", description=__doc__.split("\n\n")[0])
    p.add_argument("job", help="ensemble job file (mpi_jobs/ensemble.py --out)")
    p.add_argument("--json", action="store_true", help="print JSON instead of tables")
    args = p.parse_args(argv)
    rows = set_costs(args.job)
    laws = growth_laws(rows)
    if args.json:
        print(json.dumps({"sets": rows, "growth": laws}, indent=1))
        return 0
    from forcechains._text import print_table

    print_table([{k: r[k] for k in COLUMNS} for r in rows], list(COLUMNS))
    print()
    print("growth exponents b of median cost ~ N^b:")
    print_table(laws, ["law", "pressure", "polydispersity", "n_range", *LAWS])
    return 0


if __name__ == "__main__":
    sys.exit(main())
