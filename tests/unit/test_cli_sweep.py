"""`forcechains sweep` and `forcechains percolation`, and the table / bond-list files they use."""
import subprocess
import sys
from dataclasses import replace

import numpy as np
import pytest

from forcechains.cli import main
from forcechains.errors import InvalidInputError
from forcechains.io.store import open_store
from forcechains.io.sweeps import (
    read_bonds_csv,
    read_m2_tables,
    read_table,
    read_tables,
    read_tables_csv,
    write_table,
    write_tables_csv,
)
from forcechains.network import ensemble_table, m2_on_grid, sweep
from forcechains.records import M2Table
from forcechains.sources.percolation import lattice_network, percolation_table


def _bond_csv(path, i, j, force, extra=True):
    with open(path, "w") as fh:
        fh.write("i,j,force" + (",weight" if extra else "") + "\n")
        for a, b, c in zip(i, j, force):
            fh.write(f"{a},{b},{float(c)!r}" + (",x" if extra else "") + "\n")
    return path


def test_bond_csv_round_trip(tmp_path):
    net = lattice_network("square", 6, 1)
    path = _bond_csv(tmp_path / "b.csv", net.i, net.j, net.force)
    back = read_bonds_csv(path)
    np.testing.assert_array_equal(back.force, net.force)
    np.testing.assert_array_equal(back.i, net.i)
    assert back.n_nodes == 36 and back.source == "csv:b.csv"
    np.testing.assert_array_equal(sweep(back).m2, sweep(net).m2)


@pytest.mark.parametrize(
    "text, message",
    [
        ("i,force\n0,1.0\n", "missing j"),
        ("i,j,force\n0,1,abc\n", "line 2: force: expected a number, got 'abc'"),
        ("i,j,force\n0,1,1.0\n1,2,-0.5\n", "line 3: force: expected a finite number >= 0, got -0.5"),
        ("i,j,force\n0,1,nan\n", "line 2: force: expected a finite number >= 0, got nan"),
        ("i,j,force\n0,-1,1.0\n", "index out of range"),
        ("i,j,force\n0,1.5,1.0\n", "j: expected an integer grain index, got '1.5'"),
        ("i,j,force\n", "expected at least one bond"),
        ("", "empty file"),
    ],
)
def test_bond_csv_errors(tmp_path, text, message):
    path = tmp_path / "bad.csv"
    path.write_text(text)
    with pytest.raises(InvalidInputError, match=message.replace("(", r"\(").replace(")", r"\)")):
        read_bonds_csv(path)


def test_index_out_of_range_with_grain_count(tmp_path):
    path = _bond_csv(tmp_path / "b.csv", [0, 1], [1, 5], [1.0, 2.0])
    with pytest.raises(InvalidInputError, match=r"line 3: j: expected a grain index in \[0, 4\), got 5"):
        read_bonds_csv(path, n_nodes=4)


def test_tables_round_trip_hdf5_and_csv(tmp_path):
    f = np.linspace(0, 3, 31)
    t = percolation_table("square", [4, 6], 5, seed=1, f_grid=f)
    with open_store(tmp_path / "t.h5", "a") as h:
        write_table(h, t, provenance={"why": "test"})
    with open_store(tmp_path / "t.h5") as h:
        back = read_table(h, t.set_name)
        assert list(read_tables(h)) == [t.set_name]
    for name in ("f", "sizes", "m2", "m2_err", "aspect", "periodic"):
        np.testing.assert_array_equal(getattr(back, name), getattr(t, name))
    for q in range(2):
        np.testing.assert_array_equal(back.samples[q], t.samples[q])
        np.testing.assert_array_equal(back.groups[q], t.groups[q])
        np.testing.assert_array_equal(back.f_span[q], t.f_span[q])
    other = ensemble_table([[sweep(lattice_network("square", 4, 9))], [sweep(lattice_network("square", 8, 9))]],
                           f, set_name="other")
    write_tables_csv(tmp_path / "t.csv", [t, other])
    # the percolation table knows its shape, `other` does not: its cells stay empty
    assert (tmp_path / "t.csv").read_text().splitlines()[0] == "N,f,m2,m2_err,set,aspect,periodic"
    a, b = read_tables_csv(tmp_path / "t.csv")
    assert a.aspect.tolist() == [1.0, 1.0] and a.periodic.tolist() == [True, True]
    assert b.aspect is None and b.periodic is None
    assert (a.set_name, b.set_name) == (t.set_name, "other")
    np.testing.assert_array_equal(a.m2, t.m2)
    np.testing.assert_array_equal(a.m2_err, t.m2_err)
    np.testing.assert_array_equal(b.sizes, other.sizes)
    assert [x.set_name for x in read_m2_tables(tmp_path / "t.h5")] == [t.set_name]


def test_table_csv_keeps_the_m2_variant(tmp_path):
    f = np.linspace(0, 3, 31)
    t = percolation_table("square", [4, 6], 5, seed=1, f_grid=f)
    s2 = M2Table(f=t.f, sizes=t.sizes, m2=t.m2, m2_err=t.m2_err, variant="mean_s2_over_clusters", set_name="s2")
    write_tables_csv(tmp_path / "v.csv", [t, s2])
    assert (tmp_path / "v.csv").read_text().splitlines()[0] == "N,f,m2,m2_err,set,variant,aspect,periodic"
    a, b = read_tables_csv(tmp_path / "v.csv")
    assert (a.variant, b.variant) == ("sum_excl_largest_over_N", "mean_s2_over_clusters")
    np.testing.assert_array_equal(b.m2, t.m2)
    write_tables_csv(tmp_path / "one.csv", s2)
    assert read_tables_csv(tmp_path / "one.csv")[0].variant == "mean_s2_over_clusters"
    p = tmp_path / "bad.csv"
    p.write_text("N,f,m2,m2_err,variant\n10,0,1,0.1,sum_excl_largest_over_N\n10,0.5,1,0.1,s2\n")
    with pytest.raises(InvalidInputError, match="line 3: variant: expected one of .*, got 's2'$"):
        read_tables_csv(p)
    p.write_text("N,f,m2,m2_err,variant\n10,0,1,0.1,sum_excl_largest_over_N\n10,0.5,1,0.1,mean_s2_over_clusters\n")
    with pytest.raises(InvalidInputError, match="expected one variant per set"):
        read_tables_csv(p)


def test_table_csv_errors(tmp_path):
    p = tmp_path / "t.csv"
    p.write_text("N,f,m2\n1,0,0\n")
    with pytest.raises(InvalidInputError, match="missing m2_err"):
        read_tables_csv(p)
    p.write_text("N,f,m2,m2_err\n10,0,1,0.1\n10,0.5,1,0.1\n20,0,1,0.1\n")
    with pytest.raises(InvalidInputError, match="same f grid"):
        read_tables_csv(p)


def test_percolation_cli_writes_tables(tmp_path, capsys):
    out, csv = tmp_path / "p.h5", tmp_path / "p.csv"
    rc = main(["percolation", "--lattice", "square", "--sizes", "4", "8", "--samples", "20", "--seed", "3",
               "--grid", "0", "3", "61", "--out", str(out), "--csv", str(csv)])
    assert rc == 0
    (t,) = read_m2_tables(out)
    assert t.sizes.tolist() == [32.0, 128.0] and t.samples[0].shape == (20, 61)
    ref = percolation_table("square", [4, 8], 20, seed=3, f_grid=np.linspace(0, 3, 61))
    np.testing.assert_array_equal(t.m2, ref.m2)
    (c,) = read_tables_csv(csv)
    np.testing.assert_array_equal(c.m2, ref.m2)
    assert "f_peak" in capsys.readouterr().out


def test_sweep_cli_on_csv_files(tmp_path):
    files = []
    for q, L in enumerate([4, 4, 8, 8, 8]):
        net = lattice_network("square", L, q)
        files.append(str(_bond_csv(tmp_path / f"s{q}.csv", net.i, net.j, net.force)))
    csv = tmp_path / "m2.csv"
    assert main(["sweep", *files, "--csv", str(csv), "--grid", "0", "4", "41"]) == 0
    (t,) = read_tables_csv(csv)
    assert t.sizes.tolist() == [32.0, 128.0]
    ref = ensemble_table([[sweep(read_bonds_csv(p)) for p in files[:2]], [sweep(read_bonds_csv(p)) for p in files[2:]]],
                         np.linspace(0, 4, 41))
    np.testing.assert_array_equal(t.m2, ref.m2)


@pytest.mark.parametrize(
    "argv, message",
    [
        (["percolation", "--sizes", "8", "--samples", "0"], "samples: expected an integer >= 1, got 0"),
        (["percolation", "--sizes", "7"], "size: expected an even L"),
        (["percolation", "--sizes", "8", "8"], "sizes: expected distinct sizes"),
        (["percolation", "--sizes", "8", "--grid", "2", "1", "10"], "grid: expected FMIN < FMAX"),
        (["sweep", "BADCSV", "--levels", "3"], "levels: expected 1 for bond-list CSV input"),
        (["sweep", "BADCSV", "--force", "magnitude"], "force: expected 'normal' for bond-list CSV input"),
        (["sweep", "BADCSV"], "line 2: force: expected a number, got 'x'"),
        (["sweep", "MISSING"], "expected a readable file"),
        (["sweep", "BADCSV", "--repeat", "3"], "repeat: expected 1, or >= 1 with --control"),
        (["sweep", "BADCSV", "--control", "iid", "--seed", "-1"], "seed: expected an integer >= 0, got -1"),
    ],
)
def test_cli_bad_input_one_line_exit_2(tmp_path, capsys, argv, message):
    bad = tmp_path / "bad.csv"
    bad.write_text("i,j,force\n0,1,x\n")
    argv = [str(bad) if a == "BADCSV" else str(tmp_path / "nope.csv") if a == "MISSING" else a for a in argv]
    assert main(argv) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and message in lines[0], lines


def test_exit_code_of_the_real_command(tmp_path):
    bad = tmp_path / "bad.csv"
    bad.write_text("i,j,force\n0,1,-1\n")
    r = subprocess.run([sys.executable, "-m", "forcechains", "sweep", str(bad)], capture_output=True, text=True)
    assert r.returncode == 2
    assert r.stderr.strip().splitlines() == [f"forcechains: error: {bad} line 2: force: expected a finite number >= 0, got -1.0"]


def test_sweep_cli_on_packings_with_shuffled_control(tmp_path):
    from forcechains.contacts import find_contacts
    from forcechains.io import write_packing
    from forcechains.packing import make_packing
    from forcechains.sources.percolation import shuffled_forces
    from forcechains.subsystems import sweep_levels
    from forcechains.tasks import control_rng, task_seed

    packing = make_packing(200, 1e-2, 0.2, "hertz", 3, residual_tol=1e-6, pressure_tol=1e-4)
    with open_store(tmp_path / "p.h5", "a") as h:
        write_packing(h, "s", 0, packing)
    f = np.linspace(0, 4, 81)
    assert main(["sweep", str(tmp_path / "p.h5"), "--levels", "3", "--out", str(tmp_path / "t.h5"),
                 "--grid", "0", "4", "81"]) == 0
    assert main(["sweep", str(tmp_path / "p.h5"), "--levels", "3", "--out", str(tmp_path / "t.h5"),
                 "--grid", "0", "4", "81", "--control", "shuffled", "--repeat", "2", "--seed", "5"]) == 0
    real, shuffled = read_m2_tables(tmp_path / "t.h5")
    assert (real.set_name, shuffled.set_name) == ("s", "s_shuffled")
    net = find_contacts(packing)
    levels = sweep_levels(net, 3)
    np.testing.assert_array_equal(real.samples[2][0], m2_on_grid(levels[0][0], f))
    assert [x.shape[0] for x in real.samples] == [4, 2, 1] and [x.shape[0] for x in shuffled.samples] == [8, 4, 2]
    np.testing.assert_array_equal(shuffled.groups[0], [0] * 8)  # draws on one geometry share its unit
    # the control stream of a job's task 'packings/s/000000' under root seed 5; draw 2 is its second permutation
    rng = control_rng(task_seed(5, "packings/s/000000"))
    first, again = (sweep_levels(shuffled_forces(net, rng), 3) for _ in range(2))
    np.testing.assert_array_equal(shuffled.samples[2][0], m2_on_grid(first[0][0], f))
    np.testing.assert_array_equal(shuffled.samples[2][1], m2_on_grid(again[0][0], f))
    assert main(["sweep", str(tmp_path / "p.h5"), "--levels", "3", "--square-only", "--csv", str(tmp_path / "q.csv"),
                 "--grid", "0", "4", "81"]) == 0
    (square,) = read_tables_csv(tmp_path / "q.csv")
    # open square pieces only: level 2 (the smallest size); neither the periodic cell nor the 2:1 halves
    np.testing.assert_array_equal(square.sizes, real.sizes[[0]])
    np.testing.assert_array_equal(square.m2, real.m2[[0]])


def test_bench_sweep_runs_and_reports_ratios(tmp_path, capsys):
    """`forcechains bench sweep` still runs against the current kernel (its phase profile cuts
    copies of the kernel's source at named lines) and reports paired ratios to np.argsort."""
    import json

    out = tmp_path / "bench.json"
    assert main(["bench", "sweep", "--lattice", "--repeats", "1", "--samples", "2", "3", "--error-size", "8",
                 "--json", str(out)]) == 0
    text = capsys.readouterr().out
    assert "sweep_levels_on_grid, 5 levels" in text and "kernel: + base union-find, no groups" in text
    data = json.loads(out.read_text())
    rows = {r["what"]: r for r in data["speed"]}
    assert rows["sweep_levels_on_grid, 5 levels, 401 f"]["x_argsort"] > 1.0  # a sweep is dearer than its sort
    assert {r["what"] for r in data["phases"]} >= {"kernel: full, grid outputs", "31 Sweep records"}


# A tiny real job: two size series (sets sharing a `table`) and a set of its own. "near" pools
# 64- and 68-grain cells: mean N within 10 %, which the job keeps as two sizes (grains per piece
# differ) where fss.merge's POOL_RATIO rule would pool them into one.
JOB_SPEC = {"seed": 4, "grid": {"n_f": 81}, "packings": [
    {"law": "hertz", "pressure": 1e-2, "table": "series", "n_particles": 64, "count": 2, "levels": 1},
    {"law": "hertz", "pressure": 1e-2, "table": "series", "n_particles": 256, "count": 2, "levels": 3},
    {"law": "hertz", "pressure": 1e-2, "table": "near", "name": "near64", "n_particles": 64, "count": 2, "levels": 1},
    {"law": "hertz", "pressure": 1e-2, "table": "near", "name": "near68", "n_particles": 68, "count": 2, "levels": 1},
    {"law": "hertz", "pressure": 1e-2, "n_particles": 96, "count": 2, "levels": 2},
]}
GRID = ["--grid", "0", "4", "81"]  # the job's grid


@pytest.fixture(scope="module")
def job_file(tmp_path_factory):
    """A job file as the batch job's writer (forcechains.batch.writer) leaves it: /job, every task group, /packings and /tables."""
    from forcechains.io.tasks import record_job, write_tables, write_task
    from forcechains.spec import parse_spec
    from forcechains.tasks import expand_tasks, run_task

    spec = parse_spec(JOB_SPEC)
    path = tmp_path_factory.mktemp("job") / "job.h5"
    with open_store(path, "a") as f:
        record_job(f, spec.to_json(), spec.f_grid)
        for task in expand_tasks(spec):
            result = run_task(task)
            assert result.ok, result.error
            write_task(f, result)
        write_tables(f)
    return path


def _assert_same_tables(got, want):
    """Every field of two lists of M2Tables, bit for bit."""
    assert [t.set_name for t in got] == [t.set_name for t in want]
    for a, b in zip(got, want):
        assert (a.set_name, a.variant) == (b.set_name, b.variant)
        for key in ("f", "sizes", "m2", "m2_err", "aspect", "periodic"):
            np.testing.assert_array_equal(getattr(a, key), getattr(b, key), err_msg=f"{a.set_name}.{key}")
        for key in ("samples", "groups", "f_span"):
            assert len(getattr(a, key)) == len(getattr(b, key))
            for x, y in zip(getattr(a, key), getattr(b, key)):
                np.testing.assert_array_equal(x, y, err_msg=f"{a.set_name}.{key}")


def _shuffled_job_tables(path, root, control="shuffled", repeat=1):
    """The tables a job would record for the control forces of its packing tasks: the task
    rows' `_shuffled` columns, drawn as task_rows(shuffle=True) draws them (control_rng of the
    task's seed under root seed `root`), pooled by tables_from_rows(suffix='_shuffled');
    `repeat` draws per task are entries of one task (one bootstrap unit)."""
    from forcechains.contacts import find_contacts
    from forcechains.io.packings import read_packing
    from forcechains.io.tasks import read_job, read_task
    from forcechains.sources.percolation import iid_forces, shuffled_forces
    from forcechains.spec import spec_from_dict
    from forcechains.tasks import control_rng, expand_tasks, rows_from_levels, tables_from_rows

    spec = spec_from_dict(read_job(path)["spec"])
    draw = shuffled_forces if control == "shuffled" else iid_forces
    entries = []
    with open_store(path) as f:
        for task in expand_tasks(replace(spec, seed=root)):  # task.seed: the control's seed under root `root`
            arrays, _ = read_task(f, task.task_id)
            net = find_contacts(read_packing(f, f"packings/{task.set_name}/{task.index:06d}"))
            rng = control_rng(task.seed)
            for _ in range(repeat):
                rows = rows_from_levels(draw(net, rng), task.params["levels"], spec.f_grid)
                np.testing.assert_array_equal(rows["n_bonds"], arrays["n_bonds"])  # the job's own pieces
                extra = {f"{k}_shuffled": rows[k] for k in ("m2", "f_span")}
                entries.append((task.kind, task.set_name, task.index, task.params, dict(arrays, **extra)))
    tables = tables_from_rows(spec.f_grid, entries, suffix="_shuffled")
    return [replace(t, set_name=f"{k}_{control}") for k, t in tables.items()]


def test_sweep_of_a_series_job_file_equals_the_job_table_and_gives_its_shuffled_control(job_file, tmp_path, capsys):
    """`forcechains sweep JOB.h5` gives the job's /tables bit for bit (one pooling rule:
    forcechains.tasks.tables_from_rows), for both m2 variants; --control shuffled gives the
    tables the job's tasks would record for their shuffled forces."""
    from forcechains.io.tasks import read_tables as read_job_tables

    want = read_m2_tables(str(job_file))  # the job's /tables
    assert [t.set_name for t in want] == ["hertz_p1e-02_d0.20_n96", "near", "series"]
    out = tmp_path / "t.h5"
    assert main(["sweep", str(job_file), "--out", str(out), *GRID]) == 0
    _assert_same_tables(read_m2_tables(str(out)), want)
    near = next(t for t in want if t.set_name == "near")
    assert near.sizes.shape == (2,) and near.sizes[1] / near.sizes[0] < 1.1  # two sizes, not pooled by mean N
    assert main(["sweep", str(job_file), "--out", str(tmp_path / "c.h5"), "--variant", "mean_s2_over_clusters", *GRID]) == 0
    clusters = read_job_tables(job_file, variant="mean_s2_over_clusters")
    _assert_same_tables(read_m2_tables(str(tmp_path / "c.h5")), [clusters[t.set_name] for t in want])

    assert main(["sweep", str(job_file), "--out", str(tmp_path / "s.h5"), "--control", "shuffled", *GRID]) == 0
    shuffled = read_m2_tables(str(tmp_path / "s.h5"))
    assert [t.set_name for t in shuffled] == ["hertz_p1e-02_d0.20_n96_shuffled", "near_shuffled", "series_shuffled"]
    _assert_same_tables(shuffled, _shuffled_job_tables(job_file, root=4))  # default: the job's own seed
    for a, b in zip(shuffled, want):
        np.testing.assert_array_equal(a.sizes, b.sizes)
        assert not np.array_equal(a.m2, b.m2)
    # an explicit --seed is the root seed of the same derivation
    assert main(["sweep", str(job_file), "--out", str(tmp_path / "s4.h5"), "--control", "shuffled", "--seed", "4", *GRID]) == 0
    _assert_same_tables(read_m2_tables(str(tmp_path / "s4.h5")), shuffled)
    capsys.readouterr()


def test_sweep_control_of_a_job_file_draws_from_the_task_seeds(job_file, tmp_path, capsys):
    """--control iid / --repeat / --set / --seed: each packing's draws come from
    control_rng(task_seed(seed, task id)) in order, so selecting a set or another root seed
    changes nothing else."""
    out = tmp_path / "i.h5"
    assert main(["sweep", str(job_file), "--out", str(out), "--control", "iid", "--repeat", "2", "--seed", "9", *GRID]) == 0
    got = read_m2_tables(str(out))
    _assert_same_tables(got, _shuffled_job_tables(job_file, root=9, control="iid", repeat=2))
    series = next(t for t in got if t.set_name == "series_iid")
    assert [len(g) for g in series.groups] == [2 * 2 * 4, 2 * 2, 2 * 2 * 2, 2 * 2 * 1]
    # one set of a series: the job's table name, that set's sizes, the same draws
    assert main(["sweep", str(job_file), "--out", str(tmp_path / "one.h5"), "--control", "iid", "--repeat", "2",
                 "--seed", "9", "--set", "hertz_p1e-02_d0.20_n256", *GRID]) == 0
    one, = read_m2_tables(str(tmp_path / "one.h5"))
    assert one.set_name == "series_iid"
    # the 256-grain set's sizes: its open pieces and the larger of the two periodic cells
    keep = [q for q, n in enumerate(series.sizes) if not series.periodic[q] or n == series.sizes[series.periodic].max()]
    assert len(keep) == 3
    np.testing.assert_array_equal(one.sizes, series.sizes[keep])
    np.testing.assert_array_equal(one.m2, series.m2[keep])
    capsys.readouterr()


def test_sweep_of_a_job_file_leaves_out_packings_without_their_task(job_file, tmp_path, capsys):
    """A packing whose task group is missing (a crash between the two writes) is not in the
    job's tables, nor in the sweep's."""
    import shutil

    from forcechains.io.tasks import write_tables

    path = tmp_path / "cut.h5"
    shutil.copy(job_file, path)
    with open_store(path, "a") as f:
        del f["tasks/packings/hertz_p1e-02_d0.20_n256/000001"]
        write_tables(f)
        assert "packings/hertz_p1e-02_d0.20_n256/000001" in f
    want = read_m2_tables(str(path))
    assert main(["sweep", str(path), "--out", str(tmp_path / "t.h5"), *GRID]) == 0
    _assert_same_tables(read_m2_tables(str(tmp_path / "t.h5")), want)
    capsys.readouterr()


def test_sweep_control_of_bond_lists_draws_from_the_task_seeds(tmp_path, capsys):
    """CSV input: file q of table NAME draws from control_rng(task_seed(seed, 'csv/NAME/<q>'))."""
    from forcechains.sources.percolation import shuffled_forces
    from forcechains.tasks import control_rng, task_seed

    files = []
    for q in range(2):
        net = lattice_network("square", 4, q)
        files.append(str(_bond_csv(tmp_path / f"s{q}.csv", net.i, net.j, net.force)))
    out = tmp_path / "m2.h5"
    assert main(["sweep", *files, "--out", str(out), "--grid", "0", "4", "41", "--control", "shuffled",
                 "--repeat", "2", "--seed", "3", "--set", "run"]) == 0
    (t,) = read_m2_tables(str(out))
    assert t.set_name == "run_shuffled"
    samples = []
    for q, path in enumerate(files):
        rng = control_rng(task_seed(3, f"csv/run/{q:06d}"))
        samples += [sweep(shuffled_forces(read_bonds_csv(path), rng)) for _ in range(2)]
    ref = ensemble_table([samples], np.linspace(0, 4, 41))
    np.testing.assert_array_equal(t.m2, ref.m2)
    capsys.readouterr()


def test_sweep_of_a_frictional_job_file_gives_its_magnitude_tables(tmp_path, capsys):
    """--force magnitude: the |F| rows of a frictional packing task, pooled as the job pools
    them (tables_from_tasks(force='magnitude'))."""
    from forcechains.io.tasks import read_tables as read_job_tables
    from forcechains.io.tasks import record_job, write_tables, write_task
    from forcechains.spec import parse_spec
    from forcechains.tasks import expand_tasks, run_task

    spec = parse_spec({"seed": 2, "grid": {"n_f": 41}, "packings": [
        {"law": "hertz-mindlin", "pressure": 1e-2, "friction": 0.5, "n_particles": 32, "count": 1, "levels": 2,
         "residual_tol": 1e-3, "pressure_tol": 1e-2}]})  # loose tolerances: a cheap DEM packing
    job = tmp_path / "job.h5"
    with open_store(job, "a") as f:
        record_job(f, spec.to_json(), spec.f_grid)
        for task in expand_tasks(spec):
            write_task(f, run_task(task))
        write_tables(f)
    grid = ["--grid", "0", "4", "41"]
    assert main(["sweep", str(job), "--out", str(tmp_path / "n.h5"), *grid]) == 0
    _assert_same_tables(read_m2_tables(str(tmp_path / "n.h5")), read_m2_tables(str(job)))
    assert main(["sweep", str(job), "--out", str(tmp_path / "m.h5"), "--force", "magnitude", *grid]) == 0
    magnitude = read_m2_tables(str(tmp_path / "m.h5"))
    _assert_same_tables(magnitude, list(read_job_tables(job, force="magnitude").values()))
    assert not np.array_equal(magnitude[0].m2, read_m2_tables(str(job))[0].m2)
    capsys.readouterr()


def test_sweep_control_of_a_job_file_equals_the_reproduce_control(job_file, tmp_path, capsys):
    """`forcechains sweep JOB --control shuffled` on the job's grid and reproduce.control_tables
    take one path (io.tasks.tables_from_store) and one seed derivation: the same shuffled tables
    for the sets named CONTROL_SET..., bit for bit."""
    from forcechains.io.tasks import tables_from_store
    from forcechains.reproduce import control_tables

    want = control_tables(str(job_file), progress=False)
    assert sorted(want) == ["hertz_p1e-02_d0.20_n96_shuffled", "series_shuffled"]
    assert main(["sweep", str(job_file), "--out", str(tmp_path / "s.h5"), "--control", "shuffled", *GRID]) == 0
    got = {t.set_name: t for t in read_m2_tables(str(tmp_path / "s.h5"))}
    _assert_same_tables([got[k] for k in sorted(want)], [want[k] for k in sorted(want)])
    # an open store and a path give the same tables and the job's root seed
    with open_store(job_file) as f:
        tables, root = tables_from_store(f, np.linspace(0, 4, 81), control="shuffled")
    assert root == JOB_SPEC["seed"]
    _assert_same_tables(list(tables.values()), list(got.values()))
    capsys.readouterr()
