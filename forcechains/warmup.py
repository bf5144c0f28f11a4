"""Compile the numba cache once, before many processes race on it.

``python -m forcechains.warmup [SPEC.toml]`` runs one tiny task of every task kind of the spec
(of every available kind without a spec) through the same code as a job, so every kernel is
compiled and written to numba's on-disk cache (``cache=True``, forcechains._numba). Ranks that
start afterwards load the cache instead of each compiling the same kernels at once (seconds to
tens of seconds per process, and concurrent writers of one cache file). The ensemble job
(mpi_jobs/ensemble.py) does this on rank 0 while the other ranks wait; on a cluster, run it once
on a login node after installing or updating forcechains. Units: none (timings in seconds).
"""
from __future__ import annotations

import argparse
import sys
import time

from .errors import ForceChainsError
from .spec import KIND_FIELDS, JobSpec, load_spec
from .tasks import TaskSpec, check_kinds_available, run_task

# Tiny tasks with the same argument types as real ones: numba compiles per type signature.
_TINY = {
    "packings": {"law": "hertz", "pressure": 1e-2, "polydispersity": 0.2, "n_particles": 32,
                 "levels": 2, "residual_tol": None, "pressure_tol": None, "max_steps": None, "time_limit": None,
                 "friction": None},
    "percolation": {"lattice": "triangular", "size": 4, "samples": 1},
    "snooker": {"rows": 5, "samples": 1, "thin": 1, "burn_in": 0},
    "qmodel": {"width": 4, "height": 4, "samples": 1, "variant": "weightless"},
}


def _tiny_tasks(spec: JobSpec | None):
    if spec is None:
        out = []
        for kind, params in _TINY.items():
            try:
                check_kinds_available(_one_kind_spec(kind))
            except ForceChainsError:
                continue
            out.append((kind, dict(params, name="warmup")))
        return out
    out, seen = [], set()
    for s in spec.sets:
        params = dict(_TINY[s.kind], name="warmup")
        if s.kind == "packings":
            # one per force law: the laws have different kernels
            key = (s.kind, s.params["law"])
            params["law"] = s.params["law"]
        elif s.kind == "percolation":
            key = (s.kind, s.params["lattice"])
            params["lattice"] = s.params["lattice"]
        else:
            key = (s.kind,)
        if key not in seen:
            seen.add(key)
            out.append((s.kind, params))
    return out


def _one_kind_spec(kind):
    from .spec import ParameterSet

    return JobSpec(seed=0, f_max=4.0, n_f=401, sets=(ParameterSet(kind, "warmup", dict(_TINY[kind], count=1)),))


def warm_up(spec: JobSpec | None = None) -> list:
    """Run one tiny task per kind (and force law) of `spec`; return [(label, seconds, ok, error)].

    A tiny task that fails (a 32-grain packing may not converge) has still compiled what it
    reached; its error is returned, not raised.
    """
    out = []
    for kind, params in _tiny_tasks(spec):
        t0 = time.perf_counter()
        result = run_task(TaskSpec(kind, "warmup", 0, params, root_seed=0, f_max=4.0, n_f=401))
        label = kind + (f"[{params['law']}]" if kind == "packings" else "")
        out.append((label, time.perf_counter() - t0, result.ok, result.error))
    return out


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m forcechains.warmup", description=__doc__.split("\n\n")[0])
    parser.add_argument("spec", nargs="?", help="a job spec (TOML); default: every available task kind")
    args = parser.parse_args(argv)
    try:
        spec = load_spec(args.spec) if args.spec else None
        if spec is not None:
            check_kinds_available(spec)
    except ForceChainsError as exc:
        print(f"warmup: error: {exc}", file=sys.stderr)
        return 2
    t0 = time.perf_counter()
    for label, seconds, ok, error in warm_up(spec):
        print(f"warmup: {label:24s} {seconds:7.2f} s" + ("" if ok else f"  (tiny task failed: {error})"))
    print(f"warmup: total {time.perf_counter() - t0:.2f} s; kinds known: {', '.join(KIND_FIELDS)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
