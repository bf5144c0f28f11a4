"""Ensemble batch job: the tasks of a spec farmed over MPI ranks into one HDF5 file.

    mpiexec -n R python -m forcechains.batch.ensemble SPEC.toml --out run.h5   (also -n 1, or no mpiexec)
    mpiexec -n R python mpi_jobs/ensemble.py SPEC.toml --out run.h5          (the same, from a checkout)

Rank 0 validates the spec and the output, warms the numba cache up (the other ranks wait), then
hands out tasks one at a time, longest first, to whichever rank asks; it works on tasks itself in
a background thread. Workers send finished results to rank 0, which pipes them to the writer
process (forcechains.batch.writer), the only process that touches the file. Every task's random stream
depends on (root seed, task id) only (forcechains.tasks), so the file's arrays do not depend on
the number of ranks or the order of completion.

Rerunning the same command resumes: finished tasks are skipped (failed ones too, unless
--retry-failed); a spec that differs from the recorded one is refused with what differs
(--extend lets parameter-set counts grow). Bad specs and outputs give one line from rank 0 and
exit code 2 on every rank, before any file is created. A task that raises is recorded as failed
and the job goes on; an unexpected error on any rank aborts every rank (MPI_Abort), so nothing
hangs. SIGTERM/SIGINT (scancel, Ctrl-C): rank 0 stops handing out tasks, lets the writer commit
what it has, prints the summary and aborts; only in-flight tasks are lost. Layout and cluster
use: docs/cluster.md.
"""
from __future__ import annotations

import argparse
import collections
import fcntl
import json
import os
import pickle
import queue
import signal
import socket
import subprocess
import sys
import threading
import time
import traceback

import mpi4py

mpi4py.rc.thread_level = "funneled"  # only the main thread of a rank calls MPI
from mpi4py import MPI  # noqa: E402

from ..errors import ForceChainsError, InvalidInputError  # noqa: E402
from ..io.store import check_output  # noqa: E402
from ..io.tasks import read_job  # noqa: E402
from ..spec import KIND_FIELDS, differences, load_spec, only_counts_grew, spec_from_dict  # noqa: E402
from ..tasks import check_kinds_available, expand_tasks, run_task  # noqa: E402
from ..warmup import warm_up  # noqa: E402
from . import writer as _writer  # noqa: E402

TAG_CONTROL, TAG_TASK, TAG_RESULT = 11, 12, 13
_POLL_S = 0.002  # idle ranks poll instead of blocking: MPICH busy-waits in blocking receives
_CRASH_ENV = "FORCECHAINS_ENSEMBLE_CRASH_RANK"  # fault injection for the tests: see docs/cluster.md


class _Usage(Exception):
    pass


class _Parser(argparse.ArgumentParser):
    quiet = False  # ranks other than 0 do not print --help

    def error(self, message):
        raise _Usage(message)

    def _print_message(self, message, file=None):
        if not self.quiet:
            super()._print_message(message, file)


def _parser():
    p = _Parser(prog="ensemble.py", description=__doc__.split("\n\n")[0])
    p.add_argument("spec", help="job spec (TOML), see mpi_jobs/demo.toml")
    p.add_argument("--out", required=True, help="output HDF5 file (created, or resumed)")
    p.add_argument("--retry-failed", action="store_true", help="rerun tasks recorded as failed")
    p.add_argument("--extend", action="store_true", help="accept a spec whose parameter-set counts grew")
    p.add_argument("--no-warmup", action="store_true", help="skip the numba warm-up on rank 0")
    p.add_argument("--no-root-work", action="store_true", help="rank 0 only coordinates (needs >= 2 ranks)")
    p.add_argument("--count", type=int, default=None,
                   help="replace every parameter set's count by this (a trial run; grow it later with --extend)")
    p.add_argument("--max-tasks", type=int, default=None, help="stop after this many tasks (run in chunks)")
    p.add_argument("--progress-interval", type=float, default=10.0, help="seconds between progress lines (0: every task)")
    p.add_argument("--lock-timeout", type=float, default=60.0,
                   help="seconds to wait for another job (or its writer) holding OUT.lock (default 60)")
    p.add_argument("--summary-json", default=None, help="also write the end summary as JSON to this path")
    return p


def _wait_message(comm, source, tag):
    status = MPI.Status()
    while not comm.Iprobe(source=source, tag=tag, status=status):
        time.sleep(_POLL_S)
    return comm.recv(source=status.Get_source(), tag=status.Get_tag())


def _fmt_s(seconds):
    if seconds is None or seconds != seconds:
        return "?"
    seconds = int(round(seconds))
    h, rest = divmod(seconds, 3600)
    m, s = divmod(rest, 60)
    return f"{h}h{m:02d}m{s:02d}s" if h else (f"{m}m{s:02d}s" if m else f"{s}s")


def _say(*parts, file=sys.stderr):
    print("ensemble:", *parts, file=file, flush=True)


def _maybe_crash(rank, where):
    if os.environ.get(_CRASH_ENV) == f"{rank}:{where}":
        raise RuntimeError(f"injected fault on rank {rank} ({_CRASH_ENV})")


# ----------------------------------------------------------------------------------- setup
def _job_lock(out, timeout=60.0):
    """Hold `<out>.lock` (flock) for the whole job, so two jobs never fill one file at once.

    The lock passes to the writer process too, so it is held until the last result is written;
    a new job waits up to `timeout` seconds for a writer that is still finishing.
    """
    path = os.fspath(out) + ".lock"
    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    t0 = time.monotonic()
    while True:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            return fd
        except BlockingIOError:
            if time.monotonic() - t0 > timeout:
                os.close(fd)
                raise InvalidInputError(
                    f"out: expected no other job writing {os.fspath(out)!r}, got one holding {path!r} for {timeout:.0f} s"
                ) from None
            time.sleep(0.2)


def _setup(args):
    """Everything that can be wrong before work starts; raises ForceChainsError (one line)."""
    if args.max_tasks is not None and args.max_tasks < 0:
        raise InvalidInputError(f"max-tasks: expected an integer >= 0, got {args.max_tasks}")
    if args.progress_interval < 0:
        raise InvalidInputError(f"progress-interval: expected a number >= 0, got {args.progress_interval}")
    spec = load_spec(args.spec)
    if args.count is not None:
        if args.count < 0:
            raise InvalidInputError(f"count: expected an integer >= 0, got {args.count}")
        data = spec.to_dict()
        for kind in KIND_FIELDS:
            for entry in data.get(kind, []):
                entry["count"] = args.count
        spec = spec_from_dict(data)
    check_kinds_available(spec)
    # The job lock first, so that a previous job's writer has finished before the file is read.
    lock_path = os.fspath(args.out) + ".lock"
    created = not os.path.exists(lock_path)
    try:
        lock = _job_lock(args.out, args.lock_timeout)
    except OSError:  # no such directory, a directory, ...: check_output says which, in one line
        check_output(args.out)
        raise
    try:
        if not _writer.wait_unlocked(args.out, timeout=args.lock_timeout):  # an h5ls or h5py reader
            raise InvalidInputError(
                f"out: expected a file no other process is writing, got {args.out!r} locked for {args.lock_timeout:g} s")
        check_output(args.out)
        job = read_job(args.out)
        record = True
        if job is not None:
            diff = differences(job["spec"], spec.to_dict())
            if diff and not (args.extend and only_counts_grew(job["spec"], spec.to_dict())):
                hint = " (counts may grow with --extend)" if all(".count:" in d or d.endswith(" entries'") for d in diff) else ""
                raise InvalidInputError(
                    f"spec: expected the spec recorded in {args.out!r}, got differences: " + "; ".join(diff) + hint
                )
            record = bool(diff)
        done = job["done"] if job else {}
        tasks = expand_tasks(spec)
        known = {t.task_id for t in tasks}
        stale = [t for t in done if t not in known]
        if stale:
            raise InvalidInputError(f"out: expected only tasks of this spec in {args.out!r}, got {len(stale)} others, e.g. {stale[0]!r}")
    except BaseException:
        if created:  # a refused output is left as it was
            os.unlink(lock_path)
        os.close(lock)
        raise
    pending = [t for t in tasks if t.task_id not in done or (args.retry_failed and not done[t.task_id])]
    pending.sort(key=lambda t: -t.cost)  # longest first: the tail of the job is then short
    if args.max_tasks is not None:
        pending = pending[: args.max_tasks]
    return spec, job, record, tasks, done, pending, lock


# --------------------------------------------------------------------------------- rank 0
class _LocalWorker:
    """Rank 0's own share of the work, in a thread: the main thread stays free for MPI."""

    def __init__(self):
        self.inbox, self.outbox = queue.Queue(), queue.Queue()
        self.thread = threading.Thread(target=self._loop, name="rank0-worker", daemon=True)
        self.thread.start()

    def _loop(self):
        while True:
            task = self.inbox.get()
            if task is None:
                return
            try:
                _maybe_crash(0, "task")
                self.outbox.put(("result", run_task(task)))
            except BaseException:  # a bug, not a task failure: the main thread aborts the job
                self.outbox.put(("crash", traceback.format_exc()))
                return


class _Writer:
    """The writer process (forcechains.batch.writer), fed through a pipe."""

    def __init__(self, out, lock_fd):
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "forcechains.batch.writer", out],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            start_new_session=True,  # out of reach of mpiexec's cleanup of the ranks
            pass_fds=(lock_fd,),  # the job lock stays held until the writer is done
        )

    def send(self, *msg):
        data = pickle.dumps(msg, protocol=pickle.HIGHEST_PROTOCOL)
        if self.proc.poll() is not None:
            raise RuntimeError(f"the writer process exited with code {self.proc.returncode}")
        self.proc.stdin.write(_writer._HEADER.pack(len(data)) + data)
        self.proc.stdin.flush()

    def close(self):
        self.proc.stdin.close()
        out = self.proc.stdout.read()
        code = self.proc.wait()
        if code != 0:
            raise RuntimeError(f"the writer process exited with code {code}")
        try:
            return json.loads(out.decode().strip().splitlines()[-1])
        except (ValueError, IndexError):
            return {}


class _Stop:
    signum = None

    @classmethod
    def handler(cls, signum, frame):
        cls.signum = signum


def _root(comm, args, t_start):
    size = comm.Get_size()
    try:
        spec, job, record, tasks, done, pending, lock = _setup(args)
        if args.no_root_work and size < 2:
            raise InvalidInputError(f"no-root-work: expected at least 2 ranks, got {size}")
    except ForceChainsError as exc:
        for r in range(1, size):
            comm.send(("error", str(exc)), dest=r, tag=TAG_CONTROL)
        _say(f"error: {exc}")
        return 2
    signal.signal(signal.SIGTERM, _Stop.handler)
    signal.signal(signal.SIGINT, _Stop.handler)
    hosts = {0: (socket.gethostname(), os.getpid())}
    n_ok_before = sum(done.values())
    n_failed_before = len(done) - n_ok_before
    _say(f"{len(tasks)} tasks in {args.spec}: {n_ok_before} done, {n_failed_before} failed before, "
         f"{len(pending)} to run on {size} rank(s) -> {args.out}")
    warm = []
    t_warm = time.perf_counter()
    if pending and not args.no_warmup:
        warm = warm_up(spec)
        _say("numba warm-up " + ", ".join(f"{lab} {s:.1f}s" + ("" if ok else f" (tiny task failed: {err})") for lab, s, ok, err in warm)
             + f" (total {time.perf_counter() - t_warm:.1f} s)")
    t_warm = time.perf_counter() - t_warm
    writer = _Writer(args.out, lock)
    if record:
        writer.send("job", spec.to_json(), spec.f_grid)
    run = {"started": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()), "ranks": size, "status": "running",
           "argv": sys.argv, "pending": len(pending)}
    writer.send("run", run)
    for r in range(1, size):
        comm.send(("go", None), dest=r, tag=TAG_CONTROL)
    for r in range(1, size):
        host = _wait_message(comm, r, TAG_CONTROL)
        hosts[r] = host
    _say("ranks: " + ", ".join(f"{r}={h}:{pid}" for r, (h, pid) in sorted(hosts.items())) + f"; writer pid {writer.proc.pid}")

    t0 = time.perf_counter()
    todo = collections.deque(pending)
    running = {}  # rank -> (task, start time)
    per_rank = {r: {"tasks": 0, "failed": 0, "busy_s": 0.0, "cpu_s": 0.0} for r in range(size)}
    failures = []
    n_done = 0
    local = None if (args.no_root_work or not todo) else _LocalWorker()

    def hand_out(r):
        task = todo.popleft() if todo and _Stop.signum is None else None
        if r == 0:
            if task is not None:
                local.inbox.put(task)
        else:
            comm.send(task, dest=r, tag=TAG_TASK)
        if task is not None:
            running[r] = (task, time.perf_counter())

    def finish(result, r):
        nonlocal n_done
        running.pop(r, None)
        hand_out(r)  # first keep the rank busy, then write
        writer.send("task", result, r, hosts[r][0])
        n_done += 1
        stats = per_rank[r]
        stats["tasks"] += 1
        stats["busy_s"] += result.wall_s
        stats["cpu_s"] += result.cpu_s
        if not result.ok:
            stats["failed"] += 1
            failures.append((result.task.task_id, r, result.error))
            _say(f"FAILED {result.task.task_id} on rank {r} after {result.wall_s:.1f} s: {result.error}")

    for r in range(1, size):
        hand_out(r)
    if local is not None:
        hand_out(0)
    last_print = time.perf_counter()
    status = MPI.Status()
    while running:
        if n_done:
            _maybe_crash(0, "loop")
        progressed = False
        while comm.Iprobe(source=MPI.ANY_SOURCE, tag=TAG_RESULT, status=status):
            r = status.Get_source()
            finish(comm.recv(source=r, tag=TAG_RESULT), r)
            progressed = True
        if local is not None:
            while True:
                try:
                    what, payload = local.outbox.get_nowait()
                except queue.Empty:
                    break
                if what == "crash":
                    raise RuntimeError("rank 0's worker thread failed:\n" + payload)
                finish(payload, 0)
                progressed = True
        now = time.perf_counter()
        if progressed and (now - last_print >= args.progress_interval or not running):
            last_print = now
            elapsed = now - t0
            rate = n_done / elapsed if elapsed > 0 else 0.0
            left = len(todo) + len(running)
            eta = left / rate if rate > 0 else float("nan")
            _say(f"{n_done}/{len(pending)} done this run ({n_ok_before + n_done}/{len(tasks)} total), "
                 f"{len(failures)} failed, {len(running)} running, {rate * 60:.3g} tasks/min, "
                 f"elapsed {_fmt_s(elapsed)}, ETA {_fmt_s(eta if _Stop.signum is None else 0)}")
        if _Stop.signum is not None:
            _say(f"signal {_Stop.signum}: handing out no more tasks; {len(running)} in flight will be lost")
            break
        if not progressed:
            time.sleep(_POLL_S)
    t_compute = time.perf_counter() - t0
    interrupted = _Stop.signum is not None
    summary = {
        "status": "interrupted" if interrupted else "complete",
        "spec": args.spec, "out": args.out, "ranks": size, "hosts": {str(r): h for r, (h, _) in hosts.items()},
        "tasks_total": len(tasks), "done_before": n_ok_before, "failed_before": n_failed_before,
        "pending": len(pending), "done": n_done, "failed": len(failures), "lost_in_flight": len(running),
        "wall_s": time.perf_counter() - t_start + 0.0, "warmup_s": t_warm, "compute_s": t_compute,
        "throughput_per_s": n_done / t_compute if t_compute > 0 else 0.0,
        "per_rank": {str(r): v for r, v in per_rank.items()},
        "failures": [{"task": t, "rank": r, "error": e} for t, r, e in failures],
    }
    writer.send("run", dict(run, **{k: summary[k] for k in ("status", "done", "failed", "lost_in_flight", "compute_s", "throughput_per_s")},
                             ended=time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())))
    summary["writer"] = writer.close()
    summary["wall_s"] = time.perf_counter() - t_start
    _print_summary(summary)
    if args.summary_json:
        with open(args.summary_json, "w") as fh:
            json.dump(summary, fh, indent=2, sort_keys=True)
    if interrupted:
        _say(f"interrupted: rerun the same command to resume ({n_ok_before + n_done - len(failures)} of {len(tasks)} tasks are in {args.out})")
        sys.stdout.flush()
        comm.Abort(128 + _Stop.signum) if size > 1 else os._exit(128 + _Stop.signum)
    if local is not None:
        local.inbox.put(None)
    return 0


def _print_summary(s):
    out = sys.stdout
    print(f"ensemble: {s['status']}: {s['done']} tasks this run ({s['failed']} failed), "
          f"{s['done_before'] + s['failed_before']} before, {s['tasks_total']} in the spec; "
          f"wall {s['wall_s']:.1f} s (warm-up {s['warmup_s']:.1f} s, computing {s['compute_s']:.1f} s), "
          f"{s['throughput_per_s'] * 3600:.4g} tasks/hour on {s['ranks']} rank(s)", file=out)
    print(f"{'rank':>6} {'host':>12} {'tasks':>6} {'failed':>6} {'busy_s':>9} {'busy%':>6} {'cpu_s':>9} {'cpu%':>5}", file=out)
    for r, v in sorted(s["per_rank"].items(), key=lambda kv: int(kv[0])):
        busy = 100.0 * v["busy_s"] / s["compute_s"] if s["compute_s"] > 0 else 0.0
        cpu = 100.0 * v["cpu_s"] / v["busy_s"] if v["busy_s"] > 0 else 0.0
        print(f"{r:>6} {s['hosts'].get(r, '?'):>12} {v['tasks']:>6} {v['failed']:>6} {v['busy_s']:>9.2f} {busy:>6.1f} "
              f"{v['cpu_s']:>9.2f} {cpu:>5.0f}", file=out)
    w = s.get("writer") or {}
    if w:
        print(f"writer: {w.get('tasks', 0)} task groups in {w.get('batches', 0)} batches, {w.get('write_s', 0.0):.2f} s writing; "
              f"m2 tables {', '.join(w.get('tables', [])) or 'unchanged'} in {w.get('tables_s', 0.0):.2f} s", file=out)
    if s["failures"]:
        print("failures:", file=out)
        for f in s["failures"]:
            print(f"  {f['task']} (rank {f['rank']}): {f['error']}", file=out)
    out.flush()


# -------------------------------------------------------------------------------- workers
def _worker(comm):
    rank = comm.Get_rank()
    # scancel / Ctrl-C reach every rank; rank 0 decides, and ends the workers with MPI_Abort
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    what, message = _wait_message(comm, 0, TAG_CONTROL)
    if what == "error":
        return 2
    comm.send((socket.gethostname(), os.getpid()), dest=0, tag=TAG_CONTROL)
    while True:
        task = _wait_message(comm, 0, TAG_TASK)
        if task is None:
            return 0
        _maybe_crash(rank, "task")
        comm.send(run_task(task), dest=0, tag=TAG_RESULT)


def main(argv=None) -> int:
    t_start = time.perf_counter()
    comm = MPI.COMM_WORLD
    rank = comm.Get_rank()
    _Parser.quiet = rank != 0
    try:
        args = _parser().parse_args(argv)
    except _Usage as exc:
        if rank == 0:
            print(f"ensemble.py: error: {exc} (see --help)", file=sys.stderr)
        return 2
    try:
        return _root(comm, args, t_start) if rank == 0 else _worker(comm)
    except Exception:
        sys.stderr.write(f"ensemble: rank {rank}: unexpected error, aborting all ranks\n{traceback.format_exc()}")
        sys.stderr.flush()
        # mpiexec forwards a rank's stderr through a pipe; an immediate abort can kill the rank
        # before the message got through, leaving the user without the reason.
        time.sleep(0.5)
        comm.Abort(1)
        return 1


if __name__ == "__main__":
    sys.exit(main())
