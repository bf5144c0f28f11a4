"""Tasks: seeds from (root seed, task id) only, results as rows, failures as data, the job file."""
import json

import numpy as np
import pytest

from forcechains.errors import InvalidInputError, SchemaError
from forcechains.io import open_store, write_group
from forcechains.io.tasks import read_job, read_tables, record_job, write_run, write_task
from forcechains.network import ensemble_table, sweep
from forcechains.kinds import KINDS
from forcechains.spec import parse_spec
from forcechains.tasks import ROW_ARRAYS, TaskSpec, check_kinds_available, expand_tasks, run_task, task_seed

SNOOKER = {"rows": 8, "samples": 3, "thin": 2, "burn_in": 20, "count": 2}
PERCOLATION = {"size": 8, "samples": 3, "count": 2}


def job(**kinds):
    return parse_spec({"seed": 11, "grid": {"n_f": 41}, **kinds})


def test_task_seed_depends_on_root_seed_and_task_id_only():
    seeds = {task_seed(r, f"packings/s/{q:06d}") for r in (0, 1) for q in range(50)}
    assert len(seeds) == 100 and all(0 <= s < 2**63 for s in seeds)
    small = expand_tasks(job(snooker=[SNOOKER]))
    big = expand_tasks(job(percolation=[PERCOLATION], snooker=[dict(SNOOKER, count=5)]))
    by_id = {t.task_id: t.seed for t in big}
    assert all(by_id[t.task_id] == t.seed for t in small)
    with pytest.raises(InvalidInputError, match="root_seed: expected an integer >= 0"):
        task_seed(-1, "x")


def test_task_seed_is_stable_across_versions():
    # changing the derivation would silently change every ensemble a resumed job adds to
    assert task_seed(20060223, "packings/hertz_p1e-03_d0.20_n10000/000000") == 8763529976510659107  # value of this derivation, pinned


def test_shuffled_rows_draw_from_the_control_rng_of_the_task_seed():
    """task_rows(shuffle=True) permutes sample after sample with control_rng(task.seed), the
    stream `forcechains sweep --control` also uses; the unshuffled rows stay those of run_task."""
    from forcechains.sources.percolation import shuffled_forces
    from forcechains.tasks import control_rng, rows_from_levels, task_rows

    task = expand_tasks(job(percolation=[PERCOLATION]))[1]
    rows, _, _ = task_rows(task, shuffle=True)
    for key in ROW_ARRAYS:
        np.testing.assert_array_equal(rows[key], run_task(task).arrays[key])
    rng = control_rng(task.seed)
    networks = KINDS["percolation"].networks(task.params, task.seed)
    want = [rows_from_levels(shuffled_forces(net, rng), 1, task.f_grid) for net in networks]
    np.testing.assert_array_equal(rows["m2_shuffled"], np.concatenate([w["m2"] for w in want]))
    np.testing.assert_array_equal(rows["f_span_shuffled"], np.concatenate([w["f_span"] for w in want]))
    assert not np.array_equal(rows["m2_shuffled"], rows["m2"])
    assert control_rng(task.seed).integers(2**62) != np.random.default_rng(task.seed).integers(2**62)


def test_snooker_and_percolation_tasks_give_deterministic_rows():
    for task in (expand_tasks(job(snooker=[SNOOKER]))[1], expand_tasks(job(percolation=[PERCOLATION]))[0]):
        a, b = run_task(task), run_task(task)
        assert a.ok and b.ok, a.error
        assert set(a.arrays) == set(ROW_ARRAYS)
        assert a.arrays["m2"].shape == (3, 41) and a.arrays["f_span"].shape == (3,)
        for key in ROW_ARRAYS:
            assert np.array_equal(a.arrays[key], b.arrays[key], equal_nan=True)
        assert np.all(a.arrays["m2"] >= 0) and np.all(a.arrays["n_bonds"] > 0)
    other = expand_tasks(job(snooker=[SNOOKER]))[0]
    assert not np.array_equal(run_task(other).arrays["m2"], run_task(expand_tasks(job(snooker=[SNOOKER]))[1]).arrays["m2"])


def test_a_failing_task_is_data_with_a_one_line_error():
    task = expand_tasks(job(percolation=[dict(PERCOLATION, size=3)]))[0]
    result = run_task(task)
    assert not result.ok and result.arrays == {}
    assert result.error.startswith("InvalidInputError: size: expected an even L") and "\n" not in result.error
    assert "Traceback" in result.traceback


def test_qmodel_task_runs_when_installed():
    spec = job(qmodel=[{"width": 8, "height": 8, "samples": 2, "count": 1}])
    check_kinds_available(spec)
    result = run_task(expand_tasks(spec)[0])
    assert result.ok, result.error
    assert result.arrays["m2"].shape == (2, 41)


def test_tables_from_rows_match_the_sweep_ensemble_table(tmp_path):
    spec = job(snooker=[dict(SNOOKER, count=3), dict(SNOOKER, rows=10, count=3)])
    tasks = expand_tasks(spec)
    results = [run_task(t) for t in tasks]
    out = tmp_path / "job.h5"
    with open_store(out, "a") as f:
        record_job(f, spec.to_json(), spec.f_grid)
        write_run(f, {"status": "test"})
        for r in results:
            write_task(f, r, rank=0)
    table = read_tables(out)["snooker"]
    # the same samples through forcechains.network.ensemble_table, one group per chain
    from forcechains.sources.snooker import run_snooker_chain

    per_size, groups = [], []
    for rows in (8, 10):
        level, g = [], []
        for t in tasks:
            if t.params["rows"] == rows:
                level += [sweep(n) for n in run_snooker_chain(rows, 3, 2, 20, t.seed)]
                g += [t.index] * 3
        per_size.append(level)
        groups.append(np.array(g))
    reference = ensemble_table(per_size, spec.f_grid, groups=groups, set_name="snooker")
    # the same numbers bit for bit: the job file's tables go through network.table_from_grids
    for name in ("sizes", "m2", "m2_err"):
        assert np.array_equal(getattr(table, name), getattr(reference, name)), name
    for a, b in zip(table.groups, reference.groups):  # one group per chain
        assert np.array_equal(np.unique(a, return_inverse=True)[1], np.unique(b, return_inverse=True)[1])
    assert not set(table.groups[0]) & set(table.groups[1])  # no group shared by two sizes
    recorded = read_job(out)
    assert recorded["spec"] == spec.to_dict() and all(recorded["done"].values()) and len(recorded["done"]) == 6
    assert recorded["runs"] == [{"status": "test"}]


def test_sets_of_one_table_have_group_ids_unique_per_set(tmp_path):
    sets = [{"width": w, "height": h, "samples": 2, "count": 2} for w, h in ((4, 4), (6, 6), (4, 8))]
    spec = job(qmodel=sets, percolation=[PERCOLATION, dict(PERCOLATION, size=10)])
    out = tmp_path / "job.h5"
    with open_store(out, "a") as f:
        record_job(f, spec.to_json(), spec.f_grid)
        for t in expand_tasks(spec):
            write_task(f, run_task(t), rank=0)
    tables = read_tables(out)
    # q-model sets of another aspect ratio are another table (docs/science.md, q-model)
    assert sorted(tables) == ["percolation_triangular", "qmodel_weightless_aspect1", "qmodel_weightless_aspect2"]
    assert tables.pop("qmodel_weightless_aspect2").sizes.shape == (1,)
    for table in tables.values():  # kinds of independent samples: every sample its own unit
        g, n = table.groups, [s.shape[0] for s in table.samples]
        assert table.sizes.shape == (2,) and n[0] >= 4 and n[1] >= 4
        assert len(set(g[0])) == n[0] and len(set(g[1])) == n[1] and not set(g[0]) & set(g[1])


def test_m2_table_refuses_two_sizes_with_the_same_mean_n():
    from forcechains.tasks import m2_table

    f = np.linspace(0.0, 4.0, 5)
    row = (np.ones((2, 5)), np.array([10, 10]), np.array([0, 1]), np.array([1.0, 1.5]))
    with pytest.raises(InvalidInputError, match="sizes: expected distinct mean N per size"):
        m2_table(f, [row, row], "x")


def test_job_file_refuses_other_forcechains_content(tmp_path):
    other = tmp_path / "packings.h5"
    with open_store(other, "a") as f:
        write_group(f, "packings/x/000000", {"radii": [1.0]})
    with pytest.raises(SchemaError, match="expected an ensemble job file"):
        read_job(other)
    assert read_job(tmp_path / "missing.h5") is None


def _have_packings():
    try:
        from forcechains.packing import make_packing  # noqa: F401
        from forcechains.contacts import find_contacts  # noqa: F401
        from forcechains.subsystems import halve  # noqa: F401
    except ImportError:
        return False
    return True


@pytest.mark.skipif(not _have_packings(), reason="forcechains.packing not installed yet")
def test_packing_task_stores_packing_and_levels(tmp_path):
    spec = job(packings=[{"law": "hertz", "pressure": 1e-2, "n_particles": 64, "count": 1, "levels": 2}])
    task = expand_tasks(spec)[0]
    result = run_task(task)
    assert result.ok, result.error
    assert result.arrays["level"].tolist() == [0, 1, 1]
    assert result.packing.n_particles == 64 and result.packing.params["seed"] == task.seed
    out = tmp_path / "p.h5"
    with open_store(out, "a") as f:
        record_job(f, spec.to_json(), spec.f_grid)
        write_task(f, result)
        write_task(f, result)  # a rerun replaces, it does not fail on the existing packing
        assert f"packings/{task.set_name}/000000" in f
    table = read_tables(out)[task.set_name]
    assert table.sizes.shape == (2,) and table.sizes[0] < table.sizes[1]
    # the stored packing alone reproduces the stored rows (what `forcechains sweep` recomputes)
    from forcechains.contacts import find_contacts
    from forcechains.io import read_packing
    from forcechains.network import m2_on_grid
    from forcechains.subsystems import halve

    with open_store(out) as f:
        packing = read_packing(f, f"packings/{task.set_name}/000000")
    pieces = [net for level in halve(find_contacts(packing), 2) for net in level]
    again = np.array([m2_on_grid(sweep(net), spec.f_grid) for net in pieces])
    assert np.array_equal(again, result.arrays["m2"])


@pytest.mark.skipif(not _have_packings(), reason="forcechains.packing not installed yet")
def test_a_packing_that_does_not_converge_is_recorded_with_the_state_reached():
    spec = job(packings=[{"law": "hertz", "pressure": 1e-2, "n_particles": 64, "count": 1, "levels": 1, "max_steps": 10}])
    result = run_task(expand_tasks(spec)[0])
    assert not result.ok and result.error.startswith("ConvergenceError: ")
    assert "state_info" in result.summary


def test_task_spec_refuses_wrong_input():
    with pytest.raises(InvalidInputError, match="task: expected a TaskSpec"):
        run_task({"kind": "snooker"})
    assert TaskSpec("snooker", "s", 3, {}, 0).task_id == "snooker/s/000003"


@pytest.mark.parametrize("argv, kind, sets", [
    (["percolation", "--sizes", "8", "12", "--samples", "6", "--seed", "5"], "percolation",
     [{"size": 8, "samples": 1, "count": 6}, {"size": 12, "samples": 1, "count": 6}]),
    (["qmodel", "--widths", "6", "9", "--samples", "3", "--seed", "5"], "qmodel",
     [{"width": 6, "height": 6, "samples": 1, "count": 3}, {"width": 9, "height": 9, "samples": 1, "count": 3}]),
    (["snooker", "--rows", "6", "8", "--samples", "4", "--chains", "2", "--burn-in", "5", "--thin", "2", "--seed", "5"],
     "snooker", [{"rows": 6, "samples": 4, "thin": 2, "burn_in": 5, "count": 2},
                 {"rows": 8, "samples": 4, "thin": 2, "burn_in": 5, "count": 2}]),
])
def test_a_cli_run_is_the_job_of_its_spec(tmp_path, argv, kind, sets):
    """One seed derivation: the CLI's samples are those of the job spec with the same seed and
    sets, each task run through run_task (task_seed(root seed, task id), as on any MPI rank)."""
    import h5py

    from forcechains.cli import main
    from forcechains.io.sweeps import read_m2_tables

    out = tmp_path / "cli.h5"
    assert main(argv + ["--out", str(out)]) == 0
    table = read_m2_tables(out)[0]
    spec = parse_spec({"seed": 5, kind: sets})  # the CLI's default grid is the spec's: 0 ... 4, 401 points
    with h5py.File(out, "r") as f:
        assert json.loads(f[f"tables/{table.set_name}"].attrs["provenance"])["job_spec"] == spec.to_dict()
    for q, s in enumerate(spec.sets):  # sizes increase with the sets here
        results = [run_task(t) for t in expand_tasks(spec) if t.set_name == s.name]
        assert all(r.ok for r in results)
        m2 = np.concatenate([r.arrays["m2"] for r in results])
        assert m2.shape == table.samples[q].shape and np.array_equal(m2, table.samples[q])
        span = np.concatenate([r.arrays["f_span"] for r in results])
        assert np.array_equal(span, table.f_span[q], equal_nan=True)
