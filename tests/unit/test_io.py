"""The HDF5 store: schema stamp, foreign files refused, atomic groups, round trips."""
import h5py
import numpy as np
import pytest

from forcechains import io
from forcechains.errors import InvalidInputError, SchemaError
from forcechains.records import Packing


def _packing(n=5, seed=0):
    rng = np.random.default_rng(seed)
    return Packing(rng.random((n, 2)) * 4, 1 + 0.1 * rng.random(n), 4.0, "hertz", {"seed": seed}, {"iterations": 7})


def test_round_trip_and_stamp(tmp_path):
    path = tmp_path / "p.h5"
    with io.open_store(path, "a") as f:
        io.write_packing(f, "s", 3, _packing())
    with h5py.File(path, "r") as f:
        assert f.attrs["schema"] == io.SCHEMA_NAME
        assert f.attrs["schema_version"] == io.SCHEMA_VERSION
        assert "m2" in f.attrs["conventions"]
    with io.open_store(path) as f:
        assert "_incomplete" not in f  # nothing left behind by a complete write
        (s, idx, p), = list(io.read_packings(f))
    q = _packing()
    assert (s, idx) == ("s", 3)
    np.testing.assert_array_equal(p.positions, q.positions)
    assert p.params == {"seed": 0} and p.info == {"iterations": 7}


def test_foreign_file_refused_and_untouched(tmp_path):
    path = tmp_path / "other.h5"
    with h5py.File(path, "w") as f:
        f.attrs["schema"] = "hoomd"
    before = path.read_bytes()
    with pytest.raises(SchemaError, match="schema 'hoomd'"):
        with io.open_store(path, "a"):
            pass
    assert path.read_bytes() == before
    text = tmp_path / "t.h5"
    text.write_text("hello")
    with pytest.raises(SchemaError, match="not HDF5"):
        io.check_output(text)


def test_bad_outputs_create_nothing(tmp_path):
    with pytest.raises(InvalidInputError, match="existing directory"):
        io.check_output(tmp_path / "missing" / "x.h5")
    with pytest.raises(InvalidInputError, match="directory"):
        io.check_output(tmp_path)
    assert list(tmp_path.iterdir()) == []


def test_interrupted_write_leaves_no_group(tmp_path):
    path = tmp_path / "p.h5"

    class Boom(Exception):
        pass

    class Exploding:
        def __array__(self, dtype=None, copy=None):
            raise Boom

    with io.open_store(path, "a") as f:
        io.write_packing(f, "s", 0, _packing())
        with pytest.raises(Boom):
            io.write_group(f, "packings/s/000001", {"positions": np.zeros(3), "radii": Exploding()})
    with io.open_store(path, "a") as f:  # the next writer sweeps the leftover
        assert "_incomplete" not in f
        assert io.group_names(f, "packings/s") == ["000000"]


def test_existing_group_not_overwritten(tmp_path):
    with io.open_store(tmp_path / "p.h5", "a") as f:
        io.write_packing(f, "s", 0, _packing())
        with pytest.raises(InvalidInputError, match="existing"):
            io.write_packing(f, "s", 0, _packing())


def test_file_locked_by_a_writer_is_not_called_foreign(tmp_path):
    import subprocess
    import sys

    path = tmp_path / "p.h5"
    with io.open_store(path, "a") as f:
        io.write_packing(f, "s", 0, _packing())
    # Another process holding the file open for writing: HDF5's lock refuses us.
    holder = subprocess.Popen(
        [sys.executable, "-c", f"import h5py, sys, time; f = h5py.File({str(path)!r}, 'a'); print('ok', flush=True); time.sleep(60)"],
        stdout=subprocess.PIPE, text=True,
    )
    try:
        assert holder.stdout.readline().strip() == "ok"
        with pytest.raises(InvalidInputError, match="locked file"):
            io.check_output(path)
    finally:
        holder.kill()
        holder.wait()
