"""The output writer of an ensemble job: a plain process that owns the HDF5 file.

Rank 0 of the ensemble job (forcechains.batch.ensemble) starts it in its own session and pipes it every finished task;
it writes each into the store (forcechains.io.tasks) and flushes; at the end it rewrites the
m2 tables (/tables) from all task groups. Because it is not an MPI rank,
the cleanup of a failed job (mpiexec kills every rank with SIGKILL when one dies) never stops it
in the middle of a write: when rank 0 disappears the pipe closes, the writer commits what it has
received, closes the file and exits. SIGTERM and SIGINT are ignored for the same reason (the
end of the pipe is the only stop signal). A message cut short by the death of rank 0 is dropped:
that task was in flight and is redone by the next run. When rank 0 is gone (killed, or killed by
mpiexec with a failed rank), the writer says so in one line on stderr, with what it saved and
that rerunning the same command resumes, and exits with code 1.

Protocol on stdin: messages of 8-byte little-endian length + pickle of a tuple,
('job', spec_json, f_grid) | ('run', dict) | ('task', TaskResult, rank, host).
At the end, one JSON line of statistics on stdout.
"""
from __future__ import annotations

import contextlib
import fcntl
import json
import os
import pickle
import select
import signal
import struct
import sys
import time

from ..io.store import open_store
from ..io.tasks import record_job, write_run, write_tables, write_task

_HEADER = struct.Struct("<Q")
_LOCK_WAIT_S = 120.0


class _Reader:
    """Length-prefixed messages from a file descriptor, with a look at what is already there."""

    def __init__(self, fd):
        self.fd = fd
        self.buf = bytearray()
        self.eof = False

    def _fill(self, block):
        if self.eof:
            return
        if not block and not select.select([self.fd], [], [], 0)[0]:
            return
        chunk = os.read(self.fd, 1 << 20)
        if not chunk:
            self.eof = True
        self.buf += chunk

    def _take(self):
        if len(self.buf) < _HEADER.size:
            return None
        (n,) = _HEADER.unpack_from(self.buf)
        if len(self.buf) < _HEADER.size + n:
            return None
        data = bytes(self.buf[_HEADER.size:_HEADER.size + n])
        del self.buf[:_HEADER.size + n]
        return pickle.loads(data)

    def batch(self, limit=64):
        """Block for one message, then take whatever else has fully arrived (at most `limit`)."""
        out = []
        while not out:
            msg = self._take()
            if msg is not None:
                out.append(msg)
                break
            if self.eof:
                return out
            self._fill(block=True)
        while len(out) < limit:
            self._fill(block=False)
            msg = self._take()
            if msg is None:
                break
            out.append(msg)
        return out


def wait_unlocked(path, timeout=_LOCK_WAIT_S) -> bool:
    """Wait until no process holds an HDF5 write lock on `path` (HDF5 locks with flock).

    Returns False if the lock is still held after `timeout` seconds (or True at once if the file
    does not exist).
    """
    t0, delay = time.monotonic(), 0.02
    while True:
        try:
            fh = open(path, "rb")
        except OSError:  # missing, a directory, unreadable: check_output says what is wrong
            return True
        with fh:
            try:
                fcntl.flock(fh, fcntl.LOCK_SH | fcntl.LOCK_NB)
                fcntl.flock(fh, fcntl.LOCK_UN)
                return True
            except BlockingIOError:
                pass
        if time.monotonic() - t0 > timeout:
            return False
        time.sleep(delay)
        delay = min(2 * delay, 0.5)


@contextlib.contextmanager
def _store(path):
    """open_store(path, 'a'), waiting while another process (a reader, an older writer) holds
    the file lock."""
    t0, delay = time.monotonic(), 0.05
    while True:
        wait_unlocked(path)
        stack = contextlib.ExitStack()
        try:
            f = stack.enter_context(open_store(path, "a"))
            break
        except (OSError, BlockingIOError) as exc:
            stack.close()
            if "lock" not in str(exc).lower() or time.monotonic() - t0 > _LOCK_WAIT_S:
                raise
            time.sleep(delay)
            delay = min(2 * delay, 1.0)
    with stack:
        yield f


def main(argv) -> int:
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    out = argv[1]
    reader = _Reader(sys.stdin.fileno())
    stats = {"tasks": 0, "batches": 0, "write_s": 0.0, "dropped_partial": 0}
    run_name = None
    while True:
        batch = reader.batch()
        if not batch:  # end of the pipe, nothing complete left
            break
        t0 = time.perf_counter()
        with _store(out) as f:
            for msg in batch:
                if msg[0] == "job":
                    record_job(f, msg[1], msg[2])
                elif msg[0] == "run":
                    run_name = write_run(f, msg[1], run_name)
                else:
                    write_task(f, msg[1], rank=msg[2], host=msg[3])
                    stats["tasks"] += 1
        stats["write_s"] += time.perf_counter() - t0
        stats["batches"] += 1
    if stats["tasks"]:
        t0 = time.perf_counter()
        with _store(out) as f:
            stats["tables"] = write_tables(f, {"tasks_written_by_this_run": stats["tasks"]})
        stats["tables_s"] = time.perf_counter() - t0
    stats["dropped_partial"] = int(bool(reader.buf))
    try:
        print(json.dumps(stats), flush=True)
    except BrokenPipeError:  # rank 0 is gone: it was killed, or mpiexec killed it with the job
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())  # no second error at exit
        _say(f"rank 0 ended before the job did (a rank was killed?); the {stats['tasks']} tasks it had sent are "
             f"saved in {out}{', a task in flight was dropped' if reader.buf else ''}; "
             "rerun the same command to resume")
        return 1
    if reader.buf:
        _say("dropped a partially received task (rank 0 stopped while sending it)")
    return 0


def _say(message):
    """One line on stderr (which may be gone too: then nothing is said)."""
    try:
        print(f"ensemble writer: {message}", file=sys.stderr, flush=True)
    except OSError:
        pass


if __name__ == "__main__":
    sys.exit(main(sys.argv))
