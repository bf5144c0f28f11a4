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
from .kinds import KINDS
from .spec import JobSpec, load_spec
from .tasks import TaskSpec, check_kind_available, check_kinds_available, run_task


def _tiny_tasks(spec: JobSpec | None):
    """(kind, params) of the tiny tasks: one per kind, and per value of the kind's `warm_by`
    keys in the spec (other kernels). Tiny tasks have the argument types of real ones (Kind.tiny):
    numba compiles per type signature."""
    out, seen = [], set()
    if spec is None:
        for kind in KINDS.values():
            try:
                check_kind_available(kind.name)
            except ForceChainsError:
                continue
            out.append((kind.name, dict(kind.tiny, name="warmup")))
    else:
        for s in spec.sets:
            kind = KINDS[s.kind]
            params = dict(kind.tiny, name="warmup", **{k: s.params[k] for k in kind.warm_by})
            key = (s.kind, *(params[k] for k in kind.warm_by))
            if key not in seen:
                seen.add(key)
                out.append((s.kind, params))
    return out


def warm_up(spec: JobSpec | None = None) -> list:
    """Run one tiny task per kind (and force law or lattice) of `spec`; return [(label, seconds, ok, error)].

    A tiny task that fails (a 32-grain packing may not converge) has still compiled what it
    reached; its error is returned, not raised.
    """
    out = []
    for kind, params in _tiny_tasks(spec):
        t0 = time.perf_counter()
        result = run_task(TaskSpec(kind, "warmup", 0, params, root_seed=0, f_max=4.0, n_f=401))
        label = kind + "".join(f"[{params[k]}]" for k in KINDS[kind].warm_by)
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
    print(f"warmup: total {time.perf_counter() - t0:.2f} s; kinds known: {', '.join(KINDS)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
