"""Helpers for the MPI tests (imported by conftest.py and the tests): real `mpiexec` runs of mpi_jobs/ensemble.py, bounded by timeouts."""
import os
import shutil
import subprocess
import sys
import textwrap

import h5py
import numpy as np
import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
ENSEMBLE = os.path.join(ROOT, "mpi_jobs", "ensemble.py")
MPIEXEC = shutil.which("mpiexec")
SLOW_TASKS = 12  # tasks of the slow job (conftest.slow_job)
TIMEOUT = 120  # seconds for one job; a hang fails the test instead of blocking the suite

requires_mpiexec = pytest.mark.skipif(MPIEXEC is None, reason="mpiexec not on PATH (pip install mpich)")


def command(spec, out, ranks=2, *extra):
    """The job command line; ranks=None runs plain python without mpiexec."""
    job = [sys.executable, ENSEMBLE, str(spec), "--out", str(out), *map(str, extra)]
    return job if ranks is None else [MPIEXEC, "-n", str(ranks), *job]


def run_job(spec, out, ranks=2, *extra, env=None, timeout=TIMEOUT):
    """Run a job to the end; returns the CompletedProcess (text stdout/stderr)."""
    return subprocess.run(command(spec, out, ranks, *extra), capture_output=True, text=True, timeout=timeout,
                          env=None if env is None else {**os.environ, **env})


def write_spec(path, text):
    path.write_text(textwrap.dedent(text))
    return path


def datasets(path):
    """{dataset path: array} of a whole HDF5 file (the job's arrays)."""
    out = {}
    with h5py.File(path, "r") as f:
        f.visititems(lambda name, obj: out.__setitem__(name, obj[()]) if isinstance(obj, h5py.Dataset) else None)
    return out


def task_states(path):
    """{task id: ok} of a job file."""
    out = {}
    with h5py.File(path, "r") as f:
        if "tasks" not in f:
            return out

        def visit(name, obj):
            if isinstance(obj, h5py.Group) and "ok" in obj.attrs:
                out[name] = bool(obj.attrs["ok"])

        f["tasks"].visititems(visit)
    return out


def assert_same_arrays(a, b):
    da, db = datasets(a), datasets(b)
    assert da.keys() == db.keys()
    for key in da:
        assert da[key].dtype == db[key].dtype, key
        assert np.array_equal(da[key], db[key], equal_nan=da[key].dtype.kind == "f"), (
            f"{key}: {da[key].shape} {da[key].ravel()[:8]} vs {db[key].shape} {db[key].ravel()[:8]}")


