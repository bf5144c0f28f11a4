"""Fixtures of the MPI tests: small real job specs."""
import pytest

from mpi_helpers import SLOW_TASKS, write_spec


@pytest.fixture
def tiny_spec(tmp_path):
    """A cheap real job with every task kind: flat-ensemble chains, percolation and q-model
    batches, and tiny packings."""
    text = """
    seed = 4242
    [grid]
    f_max = 4.0
    n_f = 81
    [[snooker]]
    rows = 9
    samples = 6
    thin = 3
    count = 3
    [[percolation]]
    lattice = "triangular"
    size = 8
    samples = 4
    count = 3
    [[qmodel]]
    width = 8
    height = 8
    samples = 2
    count = 2
    [[packings]]
    law = "hertz"
    pressure = 1e-2
    n_particles = 64
    count = 2
    levels = 2
    """
    return write_spec(tmp_path / "tiny.toml", text)


@pytest.fixture(scope="module")
def slow_job(tmp_path_factory):
    """Tasks of ~0.2 s each, so a job can be killed after some finished and before the end;
    with the output of one uninterrupted 1-rank run to compare against."""
    from mpi_helpers import run_job

    tmp = tmp_path_factory.mktemp("slow")
    spec = write_spec(tmp / "slow.toml", f"""
    seed = 99
    [grid]
    n_f = 81
    [[snooker]]
    rows = 30
    samples = 100
    thin = 60
    count = {SLOW_TASKS}
    """)
    reference = tmp / "reference.h5"
    proc = run_job(spec, reference, 1, "--no-warmup")
    assert proc.returncode == 0, proc.stderr
    return spec, reference
