"""`forcechains pack` through the real CLI: output, appending, and refusals that touch nothing."""
import json
import os
import subprocess
import sys

import h5py
import numpy as np
import pytest

from forcechains import io
from forcechains.cli import main

SMALL = ["--n", "40", "--pressure", "1e-2", "--quiet"]


def _fails_cleanly(capsys, argv, match):
    code = main(argv)
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2
    assert len(err) == 1 and match in err[0], err
    return err[0]


@pytest.mark.parametrize(
    "extra, match",
    [
        (["--n", "1"], "got 1"),
        (["--polydispersity", "1.0"], "polydispersity"),
        (["--polydispersity", "-0.1"], "polydispersity"),
        (["--pressure", "0"], "pressure"),
        (["--pressure=-1e-3"], "pressure"),
        (["--pressure", "nan"], "nan"),
        (["--pressure", "inf"], "inf"),
        (["--law", "yukawa"], "'yukawa'"),
        (["--count", "0"], "count"),
        (["--residual-tol", "0"], "residual_tol"),
        (["--start", "lattice"], "N = k^2"),
    ],
)
def test_bad_parameters_exit_2_and_create_nothing(tmp_path, capsys, extra, match):
    out = tmp_path / "p.h5"
    _fails_cleanly(capsys, ["pack", *SMALL, *extra, "--out", str(out)], match)
    assert not out.exists()


def test_unwritable_output(tmp_path, capsys):
    _fails_cleanly(capsys, ["pack", *SMALL, "--out", str(tmp_path / "missing" / "p.h5")], "missing")
    _fails_cleanly(capsys, ["pack", *SMALL, "--out", str(tmp_path)], "directory")
    plain = tmp_path / "plain"
    plain.write_text("")
    _fails_cleanly(capsys, ["pack", *SMALL, "--out", str(plain / "p.h5")], "directory")
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o500)
    try:
        if os.access(ro, os.W_OK):
            pytest.skip("running as a user who can write anywhere")
        _fails_cleanly(capsys, ["pack", *SMALL, "--out", str(ro / "p.h5")], "writable")
    finally:
        ro.chmod(0o700)
    assert list(ro.iterdir()) == []


def test_foreign_files_are_refused_untouched(tmp_path, capsys):
    other = tmp_path / "other.h5"
    with h5py.File(other, "w") as f:
        f.attrs["schema"] = "hoomd"
    text = tmp_path / "notes.h5"
    text.write_text("not hdf5")
    for path, match in ((other, "hoomd"), (text, "not HDF5")):
        before = path.read_bytes()
        _fails_cleanly(capsys, ["pack", *SMALL, "--out", str(path)], match)
        assert path.read_bytes() == before


def test_json_lines_and_appending_continue_index_and_seeds(tmp_path, capsys):
    out = tmp_path / "p.h5"
    assert main(["pack", *SMALL, "--count", "2", "--out", str(out), "--json"]) == 0
    rows = [json.loads(line) for line in capsys.readouterr().out.splitlines()]
    assert [r["seed"] for r in rows] == [0, 1] and [r["index"] for r in rows] == [0, 1]
    for r in rows:
        for key in ("n_particles", "pressure", "residual", "z", "area_fraction", "iterations", "wall_s"):
            assert key in r
        assert r["n_particles"] == 40 and r["residual"] <= 1e-10 and r["converged"]
    # the same command again adds new packings with new seeds
    assert main(["pack", *SMALL, "--out", str(out), "--json", "--count", "1"]) == 0
    (row,) = [json.loads(line) for line in capsys.readouterr().out.splitlines()]
    assert (row["index"], row["seed"]) == (2, 2)
    # an explicit seed already stored is refused, file unchanged
    before = out.read_bytes()
    _fails_cleanly(capsys, ["pack", *SMALL, "--out", str(out), "--seed", "1"], "seed")
    assert out.read_bytes() == before
    with io.open_store(out) as f:
        got = list(io.read_packings(f))
    assert [(s, i) for s, i, _ in got] == [("hertz_p1e-02_d0.20_n40", k) for k in range(3)]
    assert [p.params["seed"] for _, _, p in got] == [0, 1, 2]
    for _, _, p in got:
        assert np.all(np.isfinite(p.positions)) and p.info["converged"]


def test_stored_packing_is_the_one_make_packing_returns(tmp_path, capsys):
    from forcechains.packing import make_packing

    out = tmp_path / "p.h5"
    assert main(["pack", *SMALL, "--count", "1", "--seed", "7", "--law", "harmonic", "--out", str(out)]) == 0
    with io.open_store(out) as f:
        ((_, _, stored),) = list(io.read_packings(f))
    direct = make_packing(40, 1e-2, 0.2, "harmonic", 7)
    assert stored.positions.tobytes() == direct.positions.tobytes()
    assert stored.box_length == direct.box_length


def test_budget_exhausted_is_reported_and_not_written(tmp_path, capsys):
    out = tmp_path / "p.h5"
    assert main(["pack", *SMALL, "--count", "1", "--max-steps", "10", "--out", str(out), "--json"]) == 1
    cap = capsys.readouterr()
    (row,) = [json.loads(line) for line in cap.out.splitlines()]
    assert row["converged"] is False and "residual" in row["error"]
    assert not out.exists()


def test_help_and_subprocess_entry_point():
    res = subprocess.run([sys.executable, "-m", "forcechains", "pack", "--help"], capture_output=True, text=True)
    assert res.returncode == 0 and "--pressure" in res.stdout and "seed" in res.stdout
    res = subprocess.run([sys.executable, "-m", "forcechains", "pack", "--n", "1"], capture_output=True, text=True)
    assert res.returncode == 2 and len(res.stderr.strip().splitlines()) == 1


def test_a_rounded_set_name_never_mixes_parameters(tmp_path, capsys):
    # set names round the pressure to one digit: 2.4e-2 and 2e-2 share 'p2e-02'
    out = tmp_path / "p.h5"
    argv = ["pack", "--n", "40", "--quiet", "--count", "1", "--out", str(out)]
    assert main([*argv, "--pressure", "2e-2"]) == 0
    before = out.read_bytes()
    _fails_cleanly(capsys, [*argv, "--pressure", "2.4e-2"], "pressure")
    assert out.read_bytes() == before
