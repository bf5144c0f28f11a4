"""The job's writer process alone (no mpiexec): what it says when rank 0 is gone."""
import subprocess
import sys

WRITER = ["-m", "forcechains.batch.writer"]  # as the job's rank 0 starts it


def test_writer_says_in_one_line_that_rank_0_is_gone_and_exits_non_zero(tmp_path):
    out = tmp_path / "job.h5"
    proc = subprocess.Popen([sys.executable, *WRITER, str(out)], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    proc.stdout.close()  # rank 0 died: nobody reads the statistics line...
    proc.stdin.close()  # ...and its end of the pipe closed
    err = proc.stderr.read()
    assert proc.wait(timeout=60) == 1
    assert err.splitlines() == [
        f"ensemble writer: rank 0 ended before the job did (a rank was killed?); the 0 tasks it had sent are saved "
        f"in {out}; rerun the same command to resume"]


def test_writer_prints_its_statistics_when_rank_0_reads_them(tmp_path):
    proc = subprocess.run([sys.executable, *WRITER, str(tmp_path / "job.h5")], input="", capture_output=True,
                          text=True, timeout=60)
    assert proc.returncode == 0 and proc.stderr == ""
    assert '"tasks": 0' in proc.stdout
