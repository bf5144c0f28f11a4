"""`forcechains correlations`: the decay exponent a of bond-force correlations, recovered on
synthetic fields of known a (Gaussian random fields with spectrum |k|^(a-2) on a periodic cell,
forces exp(0.5 phi) at random midpoints), short-range for i.i.d. and shuffled forces, the same
number from CSV and HDF5, one-line errors with exit code 2.

Sizes: L = 64 diameters, 12 midpoints per unit area (the correlated part dominates the
self-term over the fitted scales; at 3 per unit area the self-term pulls a up by ~0.2, see
docs/correlations.md), 8 samples.
"""
import json
import math

import numpy as np
import pytest

from forcechains import correlations as C
from forcechains.cli import main


def _fields(a, n=8, size=64, density=12.0, seed=1, **kw):
    rng = np.random.default_rng(seed)
    return [C.synthetic_field(a, size, rng, density=density, **kw) for _ in range(n)]


@pytest.mark.parametrize("a_true", [1.0, 1.25])
@pytest.mark.parametrize("method", ["sk", "block"])
def test_known_exponent_recovered(a_true, method):
    fit = C.decay_exponent(_fields(a_true), method=method)
    print(f"a_true={a_true} {method}: a={fit.a:.3f} +- {fit.a_err:.3f} (stat {fit.a_stat:.3f}, sys {fit.a_sys:.3f})")
    assert abs(fit.a - a_true) <= 0.15
    assert abs(fit.a - a_true) <= 3 * fit.a_err + 0.02
    assert fit.kind in ("long-range-relevant", "undecided")


def test_iid_and_shuffled_read_short_range():
    iid = []
    rng = np.random.default_rng(5)
    for _ in range(8):
        pts = rng.random((12000, 2)) * 64
        iid.append(C.make_field(pts, rng.exponential(1.0, 12000), box=64.0))
    shuf = [C.shuffled(f, q) for q, f in enumerate(_fields(1.0, density=3.0))]
    for name, fields in (("iid", iid), ("shuffled", shuf)):
        for method in ("sk", "block"):
            fit = C.decay_exponent(fields, method=method)
            print(f"{name} {method}: a={fit.a:.3f} +- {fit.a_err:.3f} {fit.kind}")
            assert fit.a >= 1.75
            assert fit.kind == "short-range", fit.verdict
            assert "random-percolation" in fit.verdict


def test_lattice_midpoints_and_open_blocks():
    # lattice midpoints (a = 1.0) and the same field read as an open sample (block, approximate model)
    fields = _fields(1.0, density=12.0, lattice=True)
    fit = C.decay_exponent(fields)
    assert abs(fit.a - 1.0) <= 0.15
    open_ = [C.make_field(f.points, f.force, source="open") for f in fields]
    fit_open = C.decay_exponent(open_)
    assert fit_open.method == "block" and not fit_open.periodic
    assert abs(fit_open.a - 1.0) <= 0.25


def test_weinrib_halperin_words():
    assert "nu_WH = 2/a = 2.00" in C.weinrib_halperin(1.0, 0.05)
    assert "short-range: a >= 2 within errors" in C.weinrib_halperin(2.1, 0.1)
    assert "cannot decide" in C.weinrib_halperin(1.5, 0.3)
    assert "no error estimate" in C.weinrib_halperin(1.3, float("nan"))
    s = C.weinrib_halperin(1.75, 0.05)
    assert "irrelevant" in s and "nu = 4/3" in s and "10.0 sigma above 1.25" in s


def _write_csv(path, fields, unit=1.0):
    with open(path, "w") as fh:
        fh.write("sample,x,y,force\n")
        for q, f in enumerate(fields):
            for (x, y), F in zip(f.points * unit, f.force):
                fh.write(f"{q},{float(x)!r},{float(y)!r},{float(F)!r}\n")


@pytest.fixture(scope="module")
def packing(tmp_path_factory):
    out = str(tmp_path_factory.mktemp("corr") / "pack.h5")
    assert main(["pack", "--n", "300", "--pressure", "1e-2", "--count", "1", "--seed", "1", "--out", out, "--quiet"]) == 0
    return out


def test_csv_and_hdf5_give_the_same_number(packing, tmp_path, capsys):
    # one packing: a CSV carries one --box and one --diameter, and every packing has its own
    (field,) = C.read_hdf5_fields(packing)
    assert field.periodic
    unit, box = float(field.unit), float(field.box[0] * field.unit) # mean diameter and cell in the file's units (R)
    csv = str(tmp_path / "mid.csv")
    _write_csv(csv, [field], unit)
    capsys.readouterr()
    out = {}
    for name, argv in (("h5", [packing]), ("csv", [csv, "--box", repr(box), "--diameter", repr(unit)])):
        for method in ("sk", "block"):
            assert main(["correlations", *argv, "--json", "--r-min", "1.5", "--method", method]) == 0
            out[name, method] = json.loads(capsys.readouterr().out)
    for method in ("sk", "block"):
        h5, cs = out["h5", method], out["csv", method]
        for key in ("a", "a_err", "r_min", "r_max", "method", "n_samples", "verdict", "scales"):
            assert key in h5
        assert h5["method"] == cs["method"] == method and h5["n_samples"] == cs["n_samples"] == 1
        assert math.isclose(h5["a"], cs["a"], rel_tol=0, abs_tol=1e-9)
        assert h5["r_max"] == pytest.approx(cs["r_max"], abs=1e-9)
        assert [r["model"] for r in h5["scales"]] == pytest.approx([r["model"] for r in cs["scales"]], rel=1e-9)
    assert main(["correlations", packing, "--shuffle", "--json", "--r-min", "1.5"]) == 0
    sh = json.loads(capsys.readouterr().out)
    assert sh["shuffled"] is True and sh["a"] != out["h5", "sk"]["a"]


def _bad(tmp_path, capsys, argv, needle):
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and needle in err, err


def test_bad_input_exit_2(tmp_path, capsys):
    good = str(tmp_path / "good.csv")
    _write_csv(good, _fields(1.0, n=1, size=16, density=3.0))
    missing = tmp_path / "missing.csv"
    missing.write_text("x,y,f\n1,2,3\n")
    text = tmp_path / "text.csv"
    text.write_text("x,y,force\n1,2,3\n1,2,abc\n")
    neg = tmp_path / "neg.csv"
    neg.write_text("x,y,force\n1,2,3\n1,3,-1\n")
    _bad(tmp_path, capsys, ["correlations", str(tmp_path / "nope.csv")], "nope.csv")
    _bad(tmp_path, capsys, ["correlations", str(missing)], "missing force")
    _bad(tmp_path, capsys, ["correlations", str(text)], "'abc'")
    _bad(tmp_path, capsys, ["correlations", str(neg)], "-1.0")
    _bad(tmp_path, capsys, ["correlations", good, "--r-min", "-1"], "r-min")
    _bad(tmp_path, capsys, ["correlations", good, "--box", "16", "--r-min", "5", "--r-max", "4"], "r_max")
    _bad(tmp_path, capsys, ["correlations", good, "--method", "sk"], "'sk'")
    _bad(tmp_path, capsys, ["correlations", good, "--box", "0"], "box")
    _bad(tmp_path, capsys, ["correlations", "snooker:abc"], "snooker:abc")
    _bad(tmp_path, capsys, ["correlations", "snooker:3"], "rows: expected an integer >= 4, got 3")


def test_one_sample_has_no_statistical_error(tmp_path, capsys):
    csv = str(tmp_path / "one.csv")
    _write_csv(csv, _fields(1.0, n=1, size=32, density=3.0))
    assert main(["correlations", csv, "--box", "32", "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["n_samples"] == 1 and d["a_stat"] is None and d["kind"] == "undecided"


def test_snooker_rack_blocks_inside(capsys):
    assert main(["correlations", "snooker:20", "--chains", "2", "--samples", "1", "--burn-in", "50", "--thin", "5",
                 "--r-min", "1.5", "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["method"] == "block" and d["periodic"] is False and d["n_samples"] == 2


@pytest.mark.slow
@pytest.mark.parametrize("a_true", [1.0, 1.25, 1.75])
def test_known_exponent_large(a_true):
    fields = _fields(a_true, n=16, size=128, density=6.0)
    for method in ("sk", "block"):
        fit = C.decay_exponent(fields, method=method)
        print(f"L=128 a_true={a_true} {method}: a={fit.a:.3f} +- {fit.a_err:.3f}")
        assert abs(fit.a - a_true) <= 0.15
