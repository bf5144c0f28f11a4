"""`forcechains sweep` and `forcechains percolation`, and the table / bond-list files they use."""
import subprocess
import sys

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
    again = sweep_levels(shuffled_forces(net, np.random.default_rng([5, 0, 1])), 3)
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


def test_sweep_of_a_series_job_file_equals_the_job_table_and_gives_its_shuffled_control(tmp_path, capsys):
    """A job whose packing sets share a `table`: the sweep re-derives the job's size series
    (per-set levels from the recorded spec, sets merged by fss.merge), and --control shuffled
    gives the same series with shuffled forces."""
    from forcechains.io.tasks import read_tables as read_job_tables
    from forcechains.io.tasks import record_job, write_task
    from forcechains.spec import parse_spec
    from forcechains.tasks import expand_tasks, run_task

    common = {"law": "hertz", "pressure": 1e-2, "table": "series"}
    spec = parse_spec({"seed": 4, "grid": {"n_f": 81}, "packings": [dict(common, n_particles=64, count=2, levels=1),
                                                                     dict(common, n_particles=256, count=2, levels=3)]})
    job = tmp_path / "job.h5"
    with open_store(job, "a") as f:
        record_job(f, spec.to_json(), spec.f_grid)
        for task in expand_tasks(spec):
            write_task(f, run_task(task))
    want = read_job_tables(job)["series"]
    pending, = read_m2_tables(str(job))  # a job file without /tables yet: the finished tasks' tables
    np.testing.assert_array_equal(pending.m2, want.m2)
    out = tmp_path / "t.h5"
    assert main(["sweep", str(job), "--out", str(out), "--grid", "0", "4", "81"]) == 0
    got, = read_m2_tables(str(out))
    np.testing.assert_allclose(got.sizes, want.sizes, rtol=1e-12)
    for a, b in zip(got.samples, want.samples):
        np.testing.assert_array_equal(np.sort(a, axis=0), np.sort(b, axis=0))
    assert [len(set(g.tolist())) for g in got.groups] == [len(set(g.tolist())) for g in want.groups]
    assert got.periodic.tolist() == want.periodic.tolist()
    assert main(["sweep", str(job), "--out", str(tmp_path / "s.h5"), "--control", "shuffled", "--grid", "0", "4", "81"]) == 0
    shuffled, = read_m2_tables(str(tmp_path / "s.h5"))
    assert shuffled.set_name == "series_shuffled"
    np.testing.assert_allclose(shuffled.sizes, want.sizes, rtol=1e-12)
    assert not np.array_equal(shuffled.m2, want.m2)
    capsys.readouterr()
