"""Job specs: every bad value is one InvalidInputError line naming it; canonical forms compare."""
import copy
import json
import subprocess
import sys

import pytest

from forcechains.errors import InvalidInputError
from forcechains.io import set_name
from forcechains.spec import differences, load_spec, only_counts_grew, parse_spec, spec_from_dict

PACKING = {"law": "hertz", "pressure": 1e-3, "n_particles": 256, "count": 3, "levels": 3}


def spec(**kinds):
    return {"seed": 5, **kinds}


def test_defaults_are_filled_in_and_the_canonical_form_round_trips():
    s = parse_spec(spec(packings=[PACKING], snooker=[{"rows": 10, "samples": 4, "count": 2}]))
    d = s.to_dict()
    assert d["grid"] == {"f_max": 4.0, "n_f": 401}
    assert d["packings"][0]["polydispersity"] == 0.2 and d["packings"][0]["residual_tol"] is None
    # samples far from the all-equal start, spaced beyond the measured tau_int (docs/sources.md)
    assert d["snooker"][0] == {"name": "snooker_n10", "rows": 10, "samples": 4, "thin": 10, "burn_in": 1000, "count": 2}
    assert spec_from_dict(json.loads(s.to_json())) == s
    assert s.f_grid[0] == 0.0 and s.f_grid[-1] == 4.0 and s.f_grid.shape == (401,)


@pytest.mark.parametrize("friction", [None, 0.3])
def test_packing_set_names_agree_with_the_store(friction):
    p = dict(PACKING, law="hertz-mindlin" if friction else "harmonic", polydispersity=0.05)
    if friction is not None:
        p["friction"] = friction
    s = parse_spec(spec(packings=[p]))
    assert s.sets[0].name == set_name(p["law"], p["pressure"], 0.05, p["n_particles"], friction)


BAD = [
    (spec(packings=[dict(PACKING, presure=1)]), "packings[0].presure: expected one of the keys"),
    (spec(packings=[dict(PACKING, law="hooke")]), "packings[0].law: expected one of 'hertz', 'harmonic', 'hertz-mindlin', got 'hooke'"),
    (spec(packings=[dict(PACKING, count=-1)]), "packings[0].count: expected an integer >= 0, got -1"),
    (spec(packings=[dict(PACKING, n_particles=100.0)]), "packings[0].n_particles: expected an integer, got 100.0"),
    (spec(packings=[dict(PACKING, count=True)]), "packings[0].count: expected an integer, got True"),
    (spec(packings=[dict(PACKING, pressure="1e-3")]), "packings[0].pressure: expected a real number, got '1e-3'"),
    (spec(packings=[dict(PACKING, pressure=0.0)]), "packings[0].pressure: expected a finite number in (0.0, inf], got 0.0"),
    (spec(packings=[dict(PACKING, polydispersity=1.0)]), "packings[0].polydispersity: expected a finite number in [0.0, 1.0), got 1.0"),
    (spec(packings=[{k: v for k, v in PACKING.items() if k != "law"}]), "packings[0].law: expected a string, got nothing (the key is required)"),
    (spec(packings=[dict(PACKING, friction=0.5)]), "packings[0].friction: expected no friction for the frictionless law 'hertz'"),
    (spec(packings=[dict(PACKING, levels=7)]), "packings[0].levels: expected at least 8 grains per piece"),
    (spec(packings=[PACKING, dict(PACKING, count=7)]), "packings[1]: expected a parameter set distinct from packings[0]"),
    (spec(packings=dict(PACKING)), "packings: expected an array of tables [[packings]], got dict"),
    (spec(packings=[dict(PACKING, name="a/b")]), "packings[0].name: expected a name without '/'"),
    (spec(snooker=[{"rows": 3, "samples": 1, "count": 1}]), "snooker[0].rows: expected an integer >= 4, got 3"),
    (spec(qmodel=[{"width": 8, "height": 8, "samples": 1, "count": 1, "variant": "heavy"}]), "qmodel[0].variant: expected one of"),
    (spec(snooker=[{"rows": 8, "samples": 1, "count": 1}, {"rows": 8, "samples": 5, "thin": 3, "count": 1, "name": "b"}]),
     "snooker[1]: expected a size other than that of snooker[0] in table 'snooker', got the same size 8"),
    (spec(percolation=[{"size": 8, "samples": 1, "count": 1}, {"size": 8, "samples": 2, "count": 1, "name": "b"}]),
     "percolation[1]: expected a size other than that of percolation[0] in table 'percolation_triangular'"),
    (spec(qmodel=[{"width": 8, "height": 8, "samples": 1, "count": 1}, {"width": 8, "height": 8, "samples": 2, "count": 1, "name": "b"}]),
     "qmodel[1]: expected a size other than that of qmodel[0] in table 'qmodel_weightless_aspect1', got the same size (8, 8)"),
    (spec(packings=[dict(PACKING, name="snooker")], snooker=[{"rows": 8, "samples": 1, "count": 1}]),
     "snooker[0]: expected a table name not used by packings[0], got table 'snooker' again"),
    ({"seed": -1, "packings": [PACKING]}, "seed: expected an integer >= 0, got -1"),
    ({"packings": [PACKING]}, "seed: expected an integer >= 0, got nothing"),
    ({"seed": 1, "sed": 2, "packings": [PACKING]}, "sed: expected one of the top-level keys"),
    ({"seed": 1, "grid": {"n_f": 1}, "packings": [PACKING]}, "grid.n_f: expected an integer >= 2, got 1"),
    ({"seed": 1}, "spec: expected at least one parameter set"),
]


@pytest.mark.parametrize("data,message", BAD, ids=[m.split(":")[0] + str(q) for q, (_, m) in enumerate(BAD)])
def test_bad_values_give_one_line_naming_them(data, message):
    with pytest.raises(InvalidInputError) as exc:
        parse_spec(data)
    text = str(exc.value)
    assert message in text and "\n" not in text


def test_load_spec_reports_file_problems(tmp_path):
    with pytest.raises(InvalidInputError, match="expected an existing TOML file"):
        load_spec(tmp_path / "missing.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("seed = \n")
    with pytest.raises(InvalidInputError, match="spec: expected valid TOML") as exc:
        load_spec(bad)
    assert "\n" not in str(exc.value)
    good = tmp_path / "good.toml"
    good.write_text('seed = 3\n[[packings]]\nlaw = "hertz"\npressure = 1e-2\nn_particles = 64\ncount = 2\nlevels = 2\n')
    assert load_spec(good).sets[0].name == "hertz_p1e-02_d0.20_n64"


def test_differences_say_what_changed_and_counts_may_only_grow():
    a = parse_spec(spec(packings=[PACKING])).to_dict()
    b = copy.deepcopy(a)
    b["seed"] = 6
    b["packings"][0]["pressure"] = 1e-2
    assert differences(a, a) == []
    older = copy.deepcopy(a)
    del older["packings"][0]["time_limit"]  # recorded before the optional key existed
    assert differences(older, a) == []
    assert differences(a, b) == ["packings[0].pressure: recorded 0.001, got 0.01", "seed: recorded 5, got 6"]
    grown = copy.deepcopy(a)
    grown["packings"][0]["count"] = 10
    assert only_counts_grew(a, grown) and not only_counts_grew(grown, a) and not only_counts_grew(a, b)
    extra = parse_spec(spec(packings=[PACKING, dict(PACKING, pressure=1e-2)])).to_dict()
    assert "packings: recorded '1 entries', got '2 entries'" in differences(a, extra)
    assert not only_counts_grew(a, extra)


def test_sets_of_one_table_may_differ_in_size_and_other_aspect_ratios_are_other_tables():
    from forcechains.spec import table_key

    s = parse_spec(spec(qmodel=[{"width": w, "height": h, "samples": 1, "count": 1} for w, h in ((8, 8), (16, 16), (8, 16), (16, 32))]))
    assert [table_key(x.kind, x.params) for x in s.sets] == ["qmodel_weightless_aspect1"] * 2 + ["qmodel_weightless_aspect2"] * 2


def test_spec_reads_toml_with_tomli_where_tomllib_is_missing(tmp_path):
    # Python 3.10 has no tomllib; the same parser is the tomli package (here: tomllib standing in)
    good = tmp_path / "good.toml"
    good.write_text('seed = 3\n[[snooker]]\nrows = 8\nsamples = 2\ncount = 1\n')
    code = (
        "import sys, tomllib\n"
        "sys.modules['tomli'] = tomllib\n"
        "sys.modules['tomllib'] = None\n"
        "import forcechains.spec as s\n"
        "assert s.tomllib.__name__ == 'tomllib' and sys.modules['tomllib'] is None\n"
        f"print(s.load_spec({str(good)!r}).sets[0].name)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "snooker_n8"
