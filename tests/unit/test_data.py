"""The explorer's default file (forcechains.data.build_default): compact tables, packings, estimates."""
import h5py
import numpy as np
import pytest

from forcechains import fss, scaling
from forcechains.data import build_default, build_ensemble
from forcechains.errors import InvalidInputError
from forcechains.io import open_store
from forcechains.io.sweeps import read_tables, write_table
from forcechains.sources.percolation import percolation_table


@pytest.fixture(scope="module")
def source(tmp_path_factory):
    path = tmp_path_factory.mktemp("default") / "study.h5"
    build_ensemble(path, sets=({"law": "hertz", "pressure": 1e-2, "polydispersity": 0.2},), n_particles=128,
                   count=3, levels=2, seed=5)
    with open_store(str(path), "a") as f:
        write_table(f, percolation_table("triangular", [8, 16, 32], 60, seed=3))
    return path


@pytest.fixture(scope="module")
def default(source):
    return build_default(source, source.with_name("default.h5"), packings_per_set=2, bootstrap=2)


def test_default_keeps_every_table_in_float32_and_the_first_packings(source, default):
    out = default  # packings_per_set=2 here; the shipped default keeps 1
    with open_store(str(source)) as f:
        before = read_tables(f)
    with open_store(out) as f:
        after = read_tables(f)
        assert sorted(f["packings"]) == ["hertz_p1e-02_d0.20_n128"]
        assert sorted(f["packings/hertz_p1e-02_d0.20_n128"]) == ["000000", "000001"]
        assert f["tables/percolation_triangular/samples_000"].dtype == np.float32
        assert f["tables/percolation_triangular/groups_000"].dtype.kind == "i"
    assert sorted(after) == sorted(before)
    for name, t in before.items():
        keep = (t.f >= 0.5 - 1e-12) & (t.f <= 2.5 + 1e-12)  # the default f_range
        np.testing.assert_array_equal(after[name].f, t.f[keep])
        for a, b in zip(t.samples, after[name].samples):
            np.testing.assert_allclose(b, a[:, keep], rtol=2.0 ** -12, atol=1e-30)
        for a, b in zip(t.groups, after[name].groups):
            np.testing.assert_array_equal(a, b)


def test_stored_estimate_is_the_analysis_of_the_stored_table(default):
    out = default
    with h5py.File(out, "r") as f:
        est = dict(f["estimates/percolation_triangular"].attrs)
    with open_store(out) as f:
        table = read_tables(f)["percolation_triangular"]
    a = fss.analyse(table, bootstrap=2, rng=0, x_max=scaling.DEFAULT_X_MAX)
    assert (est["phi"], est["nu"], est["f_c"]) == (a.phi, a.nu, a.fc)
    assert est["x_max"] == scaling.DEFAULT_X_MAX and "2 bootstrap" in est["source"]


def test_bad_source_leaves_nothing(tmp_path):
    empty = tmp_path / "empty.h5"
    with open_store(str(empty), "a") as f:
        f.create_group("packings")
    with pytest.raises(InvalidInputError, match="expected m2 tables"):
        build_default(empty, tmp_path / "out.h5")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["empty.h5"]
    with pytest.raises(InvalidInputError, match="expected a new file"):
        build_default(empty, empty)
