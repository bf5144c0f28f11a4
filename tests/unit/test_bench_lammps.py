"""`forcechains bench lammps`: the unit conversion, the file formats, and (with a LAMMPS venv) a real run.

The LAMMPS tests need $FORCECHAINS_LAMMPS_PYTHON: a python whose environment has the `lammps`
module (e.g. a venv with `pip install 'lammps[mpi]'`); without it they are skipped.
"""
import json
import math
import os

import numpy as np
import pytest

from forcechains.bench import lammps as bl
from forcechains.cli import main
from forcechains.contacts import packing_stats
from forcechains.errors import InvalidInputError
from forcechains.packing import initial_state, make_packing


def _lammps_python():
    path = os.environ.get(bl.ENV_PYTHON)
    if not path:
        return None, f"no LAMMPS: ${bl.ENV_PYTHON} is not set (a python with the lammps module)"
    if not (os.path.isfile(path) and os.access(path, os.X_OK)):
        return None, f"no LAMMPS: ${bl.ENV_PYTHON}={path!r} is not an executable file"
    return path, ""


LAMMPS_PYTHON, NO_LAMMPS = _lammps_python()
needs_lammps = pytest.mark.skipif(LAMMPS_PYTHON is None, reason=NO_LAMMPS or "LAMMPS found")


def test_pressure_conversion_from_the_force_laws():
    """A forcechains packing's p_2D recomputed with LAMMPS' law and units is 3/2 its forcechains p."""
    pk = make_packing(64, 1e-3, 0.1, "hertz", seed=3)
    st = packing_stats(pk)
    # LAMMPS units: lengths in the mean diameter D = 2R, F = K sqrt(R_eff) delta^(3/2) with K = 1
    x, r, box = pk.positions / 2.0, pk.radii / 2.0, pk.box_length / 2.0
    d = x[:, None, :] - x[None, :, :]
    d -= box * np.round(d / box)
    ell = np.hypot(d[..., 0], d[..., 1])
    rsum = r[:, None] + r[None, :]
    delta = np.where((ell < rsum) & ~np.eye(len(r), dtype=bool), rsum - ell, 0.0)
    reff = r[:, None] * r[None, :] / rsum
    force = np.sqrt(reff) * delta ** 1.5
    p2d_lammps = 0.5 * np.sum(force * ell) / (2.0 * box * box)   # each pair counted twice
    assert math.isclose(p2d_lammps, bl.lammps_pressure(st["virial_pressure"]), rel_tol=1e-12)
    assert math.isclose(bl.lammps_pressure(1e-3 / 1.5), 1e-3, rel_tol=1e-15)


def test_data_file_and_dump_round_trip(tmp_path):
    pos, radii, box = initial_state(10, 0.1, 0)
    bl.write_data(tmp_path / "s.data", pos, radii, box)
    text = (tmp_path / "s.data").read_text().splitlines()
    atoms = np.array([[float(v) for v in s.split()] for s in text[text.index("Atoms # sphere") + 2:]])
    assert np.array_equal(atoms[:, 2], radii) and np.array_equal(atoms[:, 4:6] * 2.0, pos)
    # a dump as write_dump writes it, box shifted by change_box, atoms out of order
    lo, half = 0.25, box / 2.0
    rows = [f"{int(a[0])} {float(a[4]) + lo!r} {float(a[5]) + lo!r} {float(a[2])!r}" for a in atoms[::-1]]
    (tmp_path / "f.dump").write_text("\n".join(
        ["ITEM: TIMESTEP", "0", "ITEM: NUMBER OF ATOMS", "10", "ITEM: BOX BOUNDS pp pp pp",
         f"{lo!r} {lo + half!r}", f"{lo!r} {lo + half!r}", "-0.5 0.5", "ITEM: ATOMS id x y diameter", *rows]) + "\n")
    x, r, length = bl.read_dump(tmp_path / "f.dump")
    assert np.array_equal(r, radii) and math.isclose(length, box, rel_tol=1e-15)
    np.testing.assert_allclose(x, pos, rtol=0, atol=1e-12 * box)


def test_missing_lammps_python_is_refused(monkeypatch, tmp_path, capsys):
    monkeypatch.delenv(bl.ENV_PYTHON, raising=False)
    assert bl.find_lammps_python(None) is None
    with pytest.raises(InvalidInputError, match="expected an executable python"):
        bl.find_lammps_python(str(tmp_path / "nothing"))
    assert main(["bench", "lammps", "--n", "10"]) == 2
    assert "FORCECHAINS_LAMMPS_PYTHON" in capsys.readouterr().err


@needs_lammps
def test_real_lammps_run_against_forcechains(tmp_path, capsys):
    out = tmp_path / "b.json"
    assert main(["bench", "lammps", "--n", "100", "--seeds", "1", "--lammps-python", LAMMPS_PYTHON,
                 "--workdir", str(tmp_path), "--json", str(out), "--time-limit", "300"]) == 0
    payload = json.loads(out.read_text())
    runs = {r["code"]: r for r in payload["runs"]}
    assert set(runs) == {"lammps", "forcechains"}
    for r in runs.values():
        assert r["returncode"] == 0 and r["wall_s"] > 0 and r["cpu_s"] > 0 and r["rss_mb"] > 1
        # both judged by packing_stats in forcechains units, at the same tolerances
        assert abs(r["pressure"] / payload["pressure"] - 1.0) <= 1e-7
        assert r["residual"] <= 2e-10
    lmp = runs["lammps"]
    assert lmp["lammps_converged"] and lmp["steps"] > 0
    assert math.isclose(lmp["lammps_pressure"], 1.5 * lmp["pressure"], rel_tol=1e-12)
    # different minimisers, different packings; N = 100 is a small sample
    assert abs(lmp["area_fraction"] / runs["forcechains"]["area_fraction"] - 1.0) < 0.03
    assert "ratio_wall" in capsys.readouterr().out
