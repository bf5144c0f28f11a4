"""forcechains reproduce --quick: the file list, valid images, results.json = fss.analyse on tables.h5, bad input."""
import json
import os

import numpy as np
import pytest

from forcechains import fss
from forcechains.cli import main
from forcechains.io.sweeps import read_m2_tables

BOOTSTRAP = 8  # the method is that of --quick; only the replica count is smaller
FIGURES = ("fig1_packing", "fig2_clusters", "fig3_collapse", "figS_collapse_sets", "figS_force_distribution",
           "figS_drift")


@pytest.fixture(scope="module")
def quick(tmp_path_factory):
    out = tmp_path_factory.mktemp("rq") / "out"
    assert main(["reproduce", "--out", str(out), "--quick", "--bootstrap", str(BOOTSTRAP), "--quiet"]) == 0
    return out


def test_files(quick):
    names = set(os.listdir(quick))
    expected = {"report.md", "report.html", "results.json", "tables.h5"}
    expected |= {f"{f}.{ext}" for f in FIGURES for ext in ("png", "svg")}
    assert names == expected
    assert not [p for p in os.listdir(quick.parent) if p.startswith(".out.tmp")]


def test_images_are_valid(quick):
    from PIL import Image

    for f in FIGURES:
        with Image.open(quick / f"{f}.png") as im:
            im.verify()
        with Image.open(quick / f"{f}.png") as im:
            assert im.size[0] > 300 and im.size[1] > 200
        assert (quick / f"{f}.svg").read_text().lstrip().startswith("<?xml")


def test_results_equal_analysis_of_tables(quick):
    doc = json.loads((quick / "results.json").read_text())
    tables = {t.set_name: t for t in read_m2_tables(quick / "tables.h5")}
    assert set(doc["sets"]) == set(tables) and len(tables) == 6
    md = tables["hertz_p1e-03_d0.20_n2000"]  # the shipped store has no shapes: the halving levels' are attached
    assert md.periodic.tolist() == [False, False, False, True] and md.aspect.tolist() == [2.0, 1.0, 2.0, 1.0]
    kinds = {r["kind"] for r in doc["rows"]}
    assert kinds == {"md", "snooker", "control", "qmodel", "percolation", "universal"}
    for name in ("percolation_triangular", "hertz_p1e-02_d0.20_n2000"):
        a = fss.analyse(tables[name], bootstrap=BOOTSTRAP, rng=0, compare=["4/3", "1.6"]).to_dict()
        for q in ("phi", "nu", "fc", "phi_total_err", "nu_total_err", "fc_total_err"):
            assert doc["sets"][name][q] == a[q]
        assert doc["sets"][name]["converged"] == a["converged"]
        row = next(r for r in doc["rows"] if r["set"] == name and r["quantity"] == "nu")
        assert row["value"] == a["nu"] and row["total"] == a["nu_total_err"]
    perc = next(r for r in doc["rows"] if r["set"] == "percolation_triangular" and r["quantity"] == "nu")
    assert perc["paper"] == pytest.approx(4 / 3) and np.isfinite(perc["sigma"])
    html = (quick / "report.html").read_text()
    assert html.count("data:image/png;base64,") == len(FIGURES)
    md = (quick / "report.md").read_text()
    assert "| quantity |" in md and "0.89 ± 0.01" in md and "platform" in md


def test_universal_rows_equal_the_universal_analysis_of_tables(quick):
    doc = json.loads((quick / "results.json").read_text())
    tables = {t.set_name: t for t in read_m2_tables(quick / "tables.h5")}
    names = ["hertz_p1e-02_d0.20_n2000", "hertz_p1e-03_d0.20_n2000", "snooker"]  # MD, then snooker; no controls
    assert [r["set"] for r in doc["universal"]["sets"]] == names
    u = fss.analyse_universal([tables[n] for n in names], bootstrap=BOOTSTRAP, rng=0, compare=["4/3", "1.6"]).to_dict()
    for q in ("phi", "nu"):
        row = next(r for r in doc["rows"] if r["kind"] == "universal" and r["quantity"] == q)
        assert row["value"] == u[q] and row["total"] == u[f"{q}_total_err"]
    assert doc["universal"]["quality"] == u["quality"]


def test_from_reuses_tables(quick, tmp_path):
    """--from: the tables and packings of a file are analysed as they are (the quick run's file,
    cut to its two MD sets to keep the test short: their packings stay in the file)."""
    import shutil

    import h5py

    kept = ("hertz_p1e-02_d0.20_n2000", "hertz_p1e-03_d0.20_n2000")
    source = tmp_path / "tables.h5"
    shutil.copy(quick / "tables.h5", source)
    with h5py.File(source, "a") as f:
        for name in [n for n in f["tables"] if n not in kept]:
            del f["tables"][name]
    out = tmp_path / "again"
    assert main(["reproduce", "--out", str(out), "--from", str(source), "--quick",
                 "--bootstrap", str(BOOTSTRAP), "--quiet"]) == 0
    a = json.loads((quick / "results.json").read_text())["sets"]
    b = json.loads((out / "results.json").read_text())["sets"]
    assert set(b) == set(kept)
    for name in kept:
        for q in ("phi", "nu", "fc", "nu_total_err"):
            assert a[name][q] == b[name][q]
    assert (out / "fig1_packing.png").exists() and (out / "fig3_collapse.png").exists()


def _bad(argv, capsys, out):
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("forcechains: error:")
    return err[0]


def test_bad_input(tmp_path, capsys):
    out = tmp_path / "out"
    text = tmp_path / "not.h5"
    text.write_text("N,f,m2,m2_err\n")
    assert "not HDF5" in _bad(["reproduce", "--out", str(out), "--from", str(text)], capsys, out)
    empty = tmp_path / "empty.h5"
    from forcechains.io import open_store

    with open_store(str(empty), "a"):
        pass
    assert "m2 tables" in _bad(["reproduce", "--out", str(out), "--from", str(empty)], capsys, out)
    spec = tmp_path / "bad.toml"
    spec.write_text("seed = 1\n[[packings]]\nlaw = 'hertz'\npressure = -1\nn_particles = 64\ncount = 1\n")
    assert "packings[0].pressure" in _bad(["reproduce", "--out", str(out), "--spec", str(spec)], capsys, out)
    assert "ranks" in _bad(["reproduce", "--out", str(out), "--ranks", "0"], capsys, out)
    assert "--spec only in full mode" in _bad(["reproduce", "--out", str(out), "--quick", "--spec", str(spec)], capsys, out)
    spec.unlink()
    assert "parent" in _bad(["reproduce", "--out", str(text / "sub"), "--quick"], capsys, out)
    assert "writable parent" in _bad(["reproduce", "--out", "/proc/forcechains-test-out", "--quick"], capsys, out)
    assert not out.exists()
    full = tmp_path / "full"
    full.mkdir()
    (full / "keep.txt").write_text("mine")
    assert "--force" in _bad(["reproduce", "--out", str(full), "--quick"], capsys, out)
    assert os.listdir(full) == ["keep.txt"]
    assert sorted(os.listdir(tmp_path)) == ["empty.h5", "full", "not.h5"]


TINY_STUDY = """seed = 5
[grid]
n_f = 201
[[packings]]
law = "hertz"
pressure = 1e-2
n_particles = 256
count = 4
levels = 3
""" + "".join(f"[[percolation]]\nsize = {L}\nsamples = 30\ncount = 2\n" for L in (8, 12, 16))


def test_full_mode_runs_the_study_job_and_resumes(tmp_path, capsys):
    """Full mode: the spec runs through the real batch job into DIR.job.h5; the report equals
    fss.analyse of that file's tables; a second run, on 2 ranks, finds every task done, computes
    none and reports the same numbers."""
    from forcechains import fss
    from forcechains.io.tasks import read_tables

    import subprocess
    import sys

    from forcechains.reproduce import ENSEMBLE

    spec = tmp_path / "study.toml"
    spec.write_text(TINY_STUDY)
    out = tmp_path / "out"
    job = tmp_path / "out.job.h5"
    # an interrupted job: --from refuses it in one line; full mode resumes it
    subprocess.run([sys.executable, "-m", ENSEMBLE, str(spec), "--out", str(job), "--max-tasks", "3", "--no-warmup"],
                   check=True, capture_output=True)
    err = _bad(["reproduce", "--out", str(out), "--from", str(job)], capsys, out)
    assert "expected a finished job file" in err and "of 4 tasks" in err
    assert main(["reproduce", "--out", str(out), "--spec", str(spec), "--bootstrap", "4"]) == 0
    text = capsys.readouterr().out
    assert "[job] ensemble: 10 tasks" in text and "3 done" in text and "ETA" in text
    doc = json.loads((out / "results.json").read_text())
    assert doc["provenance"]["recipe"]["job_summary"]["done"] == 7
    tables = read_tables(job)
    t = tables["percolation_triangular"]
    want = fss.analyse(t, bootstrap=4, rng=0, compare=["4/3", "1.6"]).to_dict()
    assert doc["sets"]["percolation_triangular"]["fc"] == want["fc"]
    # the added shuffled-force control equals `forcechains sweep JOB --control shuffled` (one seed rule)
    name = "hertz_p1e-02_d0.20_n256"
    assert f"{name}_shuffled" in doc["sets"]  # analysed (or refused with its reason) like every table
    ctrl = tmp_path / "ctrl.h5"
    assert main(["sweep", str(job), "--set", name, "--control", "shuffled", "--grid", "0", "4", "201",
                 "--out", str(ctrl)]) == 0
    capsys.readouterr()
    ours = {t.set_name: t for t in read_m2_tables(out / "tables.h5")}[f"{name}_shuffled"]
    (cli,) = read_m2_tables(ctrl)
    np.testing.assert_array_equal(ours.m2, cli.m2)
    np.testing.assert_array_equal(ours.sizes, cli.sizes)
    ctrl.unlink()
    # again on 2 ranks: no task left to run, and the analyses on 2 processes give the same numbers
    assert main(["reproduce", "--out", str(out), "--spec", str(spec), "--bootstrap", "4", "--force",
                 "--ranks", "2"]) == 0
    assert "0 to run" in capsys.readouterr().out
    assert json.loads((out / "results.json").read_text())["sets"] == doc["sets"]
    left = sorted(p.name for p in tmp_path.iterdir())
    assert left in (["out", "out.job.h5", "study.toml"], ["out", "out.job.h5", "out.job.h5.lock", "study.toml"])
