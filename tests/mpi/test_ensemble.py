"""Real `mpiexec -n 2` runs of mpi_jobs/ensemble.py: rank-count independence, resume after
kills, failures that cannot hang the job, and one-line refusals of bad specs and outputs."""
import os
import re
import signal
import subprocess
import time

import h5py
import pytest

from forcechains.io.tasks import read_job, read_tables
from forcechains.tasks import ROW_ARRAYS

from mpi_helpers import (
    SLOW_TASKS,
    TIMEOUT,
    assert_same_arrays,
    command,
    datasets,
    requires_mpiexec,
    run_job,
    task_states,
    write_spec,
)

pytestmark = [pytest.mark.mpi, requires_mpiexec, pytest.mark.timeout(4 * TIMEOUT)]


def test_one_and_two_ranks_and_plain_python_give_identical_arrays(tiny_spec, tmp_path):
    outs = {}
    for ranks in (1, 2, None):
        out = tmp_path / f"run_{ranks}.h5"
        proc = run_job(tiny_spec, out, ranks)
        assert proc.returncode == 0, proc.stderr
        assert "complete" in proc.stdout
        outs[ranks] = out
    states = task_states(outs[1])
    assert states and all(states.values())
    assert_same_arrays(outs[1], outs[2])
    assert_same_arrays(outs[1], outs[None])
    tables = read_tables(outs[2])
    assert tables["snooker"].samples[0].shape == (3 * 6, 81)
    assert tables["qmodel_weightless_aspect1"].samples[0].shape == (2 * 2, 81)
    assert tables["percolation_triangular"].samples[0].shape == (3 * 4, 81)
    packings = tables["hertz_p1e-02_d0.20_n64"]  # 2 periodic cells and their 2 x 2 halves
    assert sorted(s.shape for s in packings.samples) == [(2, 81), (4, 81)]


def _start(spec, out, ranks=2):
    return subprocess.Popen(command(spec, out, ranks, "--progress-interval", "0", "--no-warmup"),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _wait_for(proc, predicate, timeout=TIMEOUT):
    """Read the job's stderr until a line satisfies `predicate`; return (line, lines so far)."""
    lines, t0 = [], time.monotonic()
    while time.monotonic() - t0 < timeout:
        line = proc.stderr.readline()
        if not line:
            break
        lines.append(line)
        if predicate(line):
            return line, lines
    raise AssertionError("the job ended or stalled before the expected line:\n" + "".join(lines))


def _done(line):
    return line.startswith("ensemble: ") and " done this run " in line and int(line.split()[1].split("/")[0]) >= 3


def _pids(lines):
    """{rank: pid} and the writer's pid from the job's 'ranks:' line."""
    line = next(x for x in lines if x.startswith("ensemble: ranks: "))
    ranks, writer = line[len("ensemble: ranks: "):].strip().split("; writer pid ")
    out = {}
    for item in ranks.split(", "):
        rank, rest = item.split("=")
        out[int(rank)] = int(rest.rsplit(":", 1)[1])
    return out, int(writer)


def _wait_gone(pid, timeout=60):
    """The writer is not our child (it runs in its own session): poll until it has exited."""
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        try:
            with open(f"/proc/{pid}/status") as fh:
                if any(line.startswith("State:") and "Z" in line for line in fh):
                    return
        except FileNotFoundError:
            return
        time.sleep(0.05)
    raise AssertionError(f"writer process {pid} still running after {timeout} s")


def _check_complete_groups(out):
    """Every task group at its final name is complete; returns {task id: ok}."""
    states = task_states(out)
    with h5py.File(out, "r") as f:
        for task, ok in states.items():
            if ok:
                assert set(ROW_ARRAYS) <= set(f["tasks"][task].keys()), task
    return states


@pytest.mark.parametrize("how", ["sigterm", "sigkill_worker", "sigkill_root"])
def test_killed_job_resumes_to_the_uninterrupted_result(slow_job, tmp_path, how):
    slow_spec, reference = slow_job
    out = tmp_path / "killed.h5"
    proc = _start(slow_spec, out)
    try:
        _, lines = _wait_for(proc, lambda line: line.startswith("ensemble: ranks: "))
        pids, writer = _pids(lines)
        _wait_for(proc, _done)
        if how == "sigterm":
            proc.send_signal(signal.SIGTERM)  # to mpiexec, which forwards it to every rank
        else:
            os.kill(pids[1 if how == "sigkill_worker" else 0], signal.SIGKILL)
        _, err = proc.communicate(timeout=TIMEOUT)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode != 0
    _wait_gone(writer)
    states = _check_complete_groups(out)
    total = SLOW_TASKS
    assert 3 <= len(states) < total and all(states.values())
    assert "Traceback" not in err, err
    if how != "sigterm":  # rank 0 was killed: the writer, which outlives it, says what happened
        said = [line for line in err.splitlines() if line.startswith("ensemble writer: ")]
        assert len(said) == 1 and re.fullmatch(
            rf"ensemble writer: rank 0 ended before the job did \(a rank was killed\?\); the {len(states)} tasks it "
            rf"had sent are saved in {re.escape(str(out))}(, a task in flight was dropped)?; rerun the same command "
            "to resume", said[0]), err
    if how == "sigterm":
        # Rank 0 saw the signal and stopped handing out tasks. The closing "interrupted: rerun ..."
        # line comes after the writer's last commit and was seen missing under heavy load (hydra
        # may end the ranks first); completeness and resume below are what matter.
        assert f"signal {int(signal.SIGTERM)}: handing out no more tasks" in err

    resumed = run_job(slow_spec, out, 2, "--no-warmup")
    assert resumed.returncode == 0, resumed.stderr
    assert f"{len(states)} done, 0 failed before, {total - len(states)} to run" in resumed.stderr
    assert_same_arrays(out, reference)
    assert len(read_job(out)["runs"]) == 2


def test_a_failing_task_is_recorded_and_the_job_goes_on(tmp_path):
    # the spec accepts size 3, the triangular lattice does not (it needs an even size): a real
    # error raised inside the task
    spec = write_spec(tmp_path / "fail.toml", """
    seed = 1
    [[percolation]]
    size = 3
    samples = 2
    count = 2
    [[percolation]]
    size = 8
    samples = 2
    count = 2
    """)
    out = tmp_path / "fail.h5"
    proc = run_job(spec, out, 2)
    assert proc.returncode == 0, proc.stderr
    assert task_states(out) == {
        "percolation/triangular_L3/000000": False, "percolation/triangular_L3/000001": False,
        "percolation/triangular_L8/000000": True, "percolation/triangular_L8/000001": True,
    }
    assert "FAILED percolation/triangular_L3/000000" in proc.stderr
    assert "failures:" in proc.stdout and "InvalidInputError: size: expected an even L" in proc.stdout
    with h5py.File(out, "r") as f:
        g = f["tasks/percolation/triangular_L3/000001"]
        assert g.attrs["error"].startswith("InvalidInputError: ") and "\n" not in g.attrs["error"]
        assert "Traceback" in g.attrs["traceback"]
    # a rerun skips the failed tasks; --retry-failed reruns (and here fails) them again
    again = run_job(spec, out, None, "--no-warmup")
    assert "2 done, 2 failed before, 0 to run" in again.stderr
    retry = run_job(spec, out, None, "--retry-failed", "--no-warmup")
    assert "2 done, 2 failed before, 2 to run" in retry.stderr and retry.returncode == 0


@pytest.mark.parametrize("where", ["1:task", "0:task", "0:loop"])
def test_a_failing_rank_aborts_the_job_instead_of_hanging(tiny_spec, tmp_path, where):
    out = tmp_path / "crash.h5"
    t0 = time.monotonic()
    proc = run_job(tiny_spec, out, 2, "--no-warmup", env={"FORCECHAINS_ENSEMBLE_CRASH_RANK": where})
    assert proc.returncode != 0
    assert "injected fault" in proc.stderr and "aborting all ranks" in proc.stderr
    assert time.monotonic() - t0 < TIMEOUT


def _rank_exit_codes(spec, out, *extra):
    """Run 2 ranks, each wrapped in sh to report its own exit code."""
    job = " ".join(command(spec, out, None, *extra))
    wrapped = f'{job}; echo "rank $PMI_RANK exit $?" >&2; exit 0'
    proc = subprocess.run([command(spec, out)[0], "-n", "2", "sh", "-c", wrapped],
                          capture_output=True, text=True, timeout=TIMEOUT)
    codes = sorted(line for line in proc.stderr.splitlines() if line.startswith("rank "))
    errors = [line for line in proc.stderr.splitlines() if "error" in line]
    return codes, errors


BAD_SPECS = {
    "unknown key": ("seed = 1\n[[snooker]]\nrows = 8\nsampels = 3\ncount = 1\n", "snooker[0].sampels: expected one of the keys"),
    "wrong type": ("seed = 1\n[[snooker]]\nrows = 8.5\nsamples = 3\ncount = 1\n", "snooker[0].rows: expected an integer, got 8.5"),
    "negative count": ("seed = 1\n[[percolation]]\nsize = 8\nsamples = 3\ncount = -4\n", "percolation[0].count: expected an integer >= 0, got -4"),
    "unknown force law": ("seed = 1\n[[packings]]\nlaw = 'hooke'\npressure = 1e-3\nn_particles = 64\ncount = 1\nlevels = 1\n",
                          "packings[0].law: expected one of 'hertz', 'harmonic', 'hertz-mindlin', got 'hooke'"),
    "bad TOML": ("seed = = 1\n", "spec: expected valid TOML"),
}
GOOD = "seed = 1\n[[percolation]]\nsize = 8\nsamples = 2\ncount = 1\n"


@pytest.mark.parametrize("case", sorted(BAD_SPECS))
def test_bad_spec_one_line_exit_2_everywhere_no_file(tmp_path, case):
    text, message = BAD_SPECS[case]
    spec = tmp_path / "bad.toml"
    spec.write_text(text)
    out = tmp_path / "out.h5"
    codes, errors = _rank_exit_codes(spec, out)
    assert codes == ["rank 0 exit 2", "rank 1 exit 2"]
    assert len(errors) == 1 and errors[0].startswith("ensemble: error: ") and message in errors[0], errors
    assert not out.exists()


def _foreign_outputs(tmp_path):
    text = tmp_path / "notes.txt"
    text.write_text("not hdf5")
    foreign = tmp_path / "foreign.h5"
    with h5py.File(foreign, "w") as f:
        f.attrs["schema"] = "hoomd"
    packings = tmp_path / "packings.h5"
    from forcechains.io.store import open_store, write_group
    with open_store(packings, "a") as f:
        write_group(f, "packings/x/000000", {"radii": [1.0]})
    return {
        "missing directory": (tmp_path / "nowhere" / "out.h5", "out: expected an existing directory"),
        "a directory": (tmp_path, "out: expected a file path, got directory"),
        "not HDF5": (text, "expected a forcechains HDF5 file"),
        "another schema": (foreign, "expected a forcechains HDF5 file, got schema 'hoomd'"),
        "not an ensemble file": (packings, "expected an ensemble job file (with /job), got a forcechains file holding packings"),
    }


@pytest.mark.parametrize("case", ["missing directory", "a directory", "not HDF5", "another schema", "not an ensemble file"])
def test_bad_output_one_line_exit_2_everywhere_untouched(tmp_path, case):
    spec = tmp_path / "good.toml"
    spec.write_text(GOOD)
    out, message = _foreign_outputs(tmp_path)[case]
    before = out.read_bytes() if out.is_file() else None
    codes, errors = _rank_exit_codes(spec, out)
    assert codes == ["rank 0 exit 2", "rank 1 exit 2"]
    assert len(errors) == 1 and errors[0].startswith("ensemble: error: ") and message in errors[0], errors
    assert (out.read_bytes() if out.is_file() else None) == before
    assert not (out.parent / "nowhere").exists()


def test_changed_spec_is_refused_saying_what_differs_and_counts_can_grow(tmp_path):
    spec = tmp_path / "job.toml"
    spec.write_text(GOOD)
    out = tmp_path / "job.h5"
    assert run_job(spec, out, None, "--no-warmup").returncode == 0
    before = datasets(out)
    spec.write_text(GOOD.replace("seed = 1", "seed = 2").replace("samples = 2", "samples = 3"))
    proc = run_job(spec, out, 2)
    assert proc.returncode == 2
    line = proc.stderr.strip()
    assert "\n" not in line and "percolation[0].samples: recorded 2, got 3" in line and "seed: recorded 1, got 2" in line
    assert datasets(out).keys() == before.keys()
    spec.write_text(GOOD.replace("count = 1", "count = 3"))
    assert "(counts may grow with --extend)" in run_job(spec, out, None).stderr
    grown = run_job(spec, out, 2, "--extend", "--no-warmup")
    assert grown.returncode == 0, grown.stderr
    assert "1 done, 0 failed before, 2 to run" in grown.stderr
    after = datasets(out)
    assert all((after[k] == v).all() for k, v in before.items() if k.startswith("tasks/"))
    fresh = tmp_path / "fresh.h5"
    assert run_job(spec, fresh, None, "--no-warmup").returncode == 0
    assert_same_arrays(out, fresh)


def test_a_second_job_on_the_same_output_is_refused(tmp_path):
    import fcntl

    spec = tmp_path / "job.toml"
    spec.write_text(GOOD)
    out = tmp_path / "job.h5"
    with open(str(out) + ".lock", "w") as held:  # what a running job (or its writer) holds
        fcntl.flock(held, fcntl.LOCK_EX)
        proc = run_job(spec, out, None, "--lock-timeout", "0.5")
    assert proc.returncode == 2 and not out.exists()
    assert proc.stderr.startswith("ensemble: error: out: expected no other job writing") and proc.stderr.count("\n") == 1
    assert run_job(spec, out, None, "--no-warmup").returncode == 0


def test_no_root_work_leaves_the_tasks_to_the_workers(tmp_path):
    import json

    spec = tmp_path / "job.toml"
    spec.write_text(GOOD.replace("count = 1", "count = 3"))
    out, summary = tmp_path / "job.h5", tmp_path / "summary.json"
    proc = run_job(spec, out, 2, "--no-root-work", "--no-warmup", "--summary-json", summary)
    assert proc.returncode == 0, proc.stderr
    s = json.loads(summary.read_text())
    assert s["status"] == "complete" and s["done"] == 3 and s["failed"] == 0
    assert s["per_rank"]["0"]["tasks"] == 0 and s["per_rank"]["1"]["tasks"] == 3
    assert 0 < s["per_rank"]["1"]["busy_s"] <= s["compute_s"]
    assert run_job(spec, tmp_path / "x.h5", 1, "--no-root-work").returncode == 2


def test_max_tasks_runs_a_job_in_chunks(tmp_path):
    spec = tmp_path / "chunks.toml"
    spec.write_text(GOOD.replace("count = 1", "count = 3"))
    out = tmp_path / "chunks.h5"
    first = run_job(spec, out, 1, "--max-tasks", "2", "--no-warmup")
    assert first.returncode == 0 and len(task_states(out)) == 2
    second = run_job(spec, out, 1, "--no-warmup")
    assert "2 done, 0 failed before, 1 to run" in second.stderr and len(task_states(out)) == 3


def test_usage_error_is_one_line_exit_2(tmp_path):
    proc = subprocess.run(command(tmp_path / "x.toml", tmp_path / "x.h5", 2)[:-2], capture_output=True, text=True, timeout=TIMEOUT)
    assert proc.returncode == 2
    assert proc.stderr.count("error") == 1 and "--out" in proc.stderr


def test_the_percolation_cli_and_a_two_rank_job_give_the_same_table(tmp_path):
    """One seed derivation and one table function: `forcechains percolation` and the job of the
    same seed and sets on 2 ranks give the same samples, units and table, bit for bit."""
    import numpy as np

    from forcechains.cli import main
    from forcechains.io.sweeps import read_m2_tables

    cli = tmp_path / "cli.h5"
    assert main(["percolation", "--sizes", "8", "12", "--samples", "6", "--seed", "5", "--out", str(cli)]) == 0
    (expected,) = read_m2_tables(cli)
    spec = write_spec(tmp_path / "percolation.toml", """
    seed = 5
    [[percolation]]
    size = 8
    samples = 1
    count = 6
    [[percolation]]
    size = 12
    samples = 1
    count = 6
    """)
    out = tmp_path / "job.h5"
    proc = run_job(spec, out, 2)
    assert proc.returncode == 0, proc.stderr
    for table in (read_tables(out)["percolation_triangular"], read_m2_tables(out)[0]):  # recomputed, and as written
        for name in ("sizes", "m2", "m2_err", "aspect", "periodic"):
            assert np.array_equal(getattr(table, name), getattr(expected, name)), name
        for name in ("samples", "groups", "f_span"):
            for a, b in zip(getattr(table, name), getattr(expected, name), strict=True):
                assert np.array_equal(a, b, equal_nan=True), name
