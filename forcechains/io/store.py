"""A forcechains HDF5 store: schema stamp, foreign files refused, crash-safe group writes.

Every group is written under a temporary name inside `/_incomplete/` and then moved to its final
name, with a flush after the move; a crash mid-write therefore leaves at most an entry in
`/_incomplete/`, which the next writer deletes and readers never see.
"""
from __future__ import annotations

import contextlib
import json
import os
import uuid

import h5py
import numpy as np

from .. import __version__
from ..errors import InvalidInputError, SchemaError

SCHEMA_NAME = "forcechains"
SCHEMA_VERSION = 1
_INCOMPLETE = "_incomplete"

CONVENTIONS = {
    "lengths": "mean radius R",
    "forces_hertz": "E' R^2, F = (2/3) sqrt(R*) n^(3/2)",
    "forces_harmonic": "k R, F = n",
    "pressure": "p = p_2D / (2R) in E' (hertz); p = p_2D / k (harmonic); p_2D = (1/2A) sum F l",
    "threshold": "f in units of the sample's own mean normal force",
    "m2": "per sample sum over clusters except one largest of s^2, divided by the sample's number of bonds N, then averaged over samples",
    "cluster_size": "number of bonds",
    "subsystems": "recursive halving along x then y; a bond belongs to a piece when both centres lie in it",
}


def _unreadable(path, exc):
    """The error for an h5py OSError: a lock held by another process, or not an HDF5 file."""
    text = str(exc).lower()
    if "lock" in text or getattr(exc, "errno", None) == 11:
        return InvalidInputError(f"{path}: expected a file no other process is writing, got a locked file")
    return SchemaError(f"{path}: expected a {SCHEMA_NAME} HDF5 file, got a file that is not HDF5")


def _check_schema(f, path):
    name = f.attrs.get("schema")
    if isinstance(name, bytes):
        name = name.decode()
    if name != SCHEMA_NAME:
        raise SchemaError(f"{path}: expected a {SCHEMA_NAME} HDF5 file, got schema {name!r}")
    version = int(f.attrs.get("schema_version", -1))
    if version > SCHEMA_VERSION:
        raise SchemaError(
            f"{path}: expected schema_version <= {SCHEMA_VERSION}, got {version} (upgrade forcechains)"
        )


def check_output(path) -> None:
    """Refuse, before any work is done, an output that cannot be written.

    Raises InvalidInputError (unwritable place, a directory) or SchemaError (a foreign file).
    Creates nothing.
    """
    path = os.fspath(path)
    if os.path.isdir(path):
        raise InvalidInputError(f"out: expected a file path, got directory {path!r}")
    if os.path.exists(path):
        if not os.access(path, os.W_OK):
            raise InvalidInputError(f"out: expected a writable file, got read-only {path!r}")
        try:
            with h5py.File(path, "r") as f:
                _check_schema(f, path)
        except OSError as exc:
            raise _unreadable(path, exc) from None
        return
    parent = os.path.dirname(os.path.abspath(path))
    if not os.path.isdir(parent):
        raise InvalidInputError(f"out: expected an existing directory, got {parent!r}")
    if not os.access(parent, os.W_OK):
        raise InvalidInputError(f"out: expected a writable directory, got {parent!r}")


@contextlib.contextmanager
def open_store(path, mode="r"):
    """Open a forcechains file; 'r' reads, 'a' creates or appends. Foreign files are refused."""
    path = os.fspath(path)
    if mode not in ("r", "a"):
        raise InvalidInputError(f"mode: expected 'r' or 'a', got {mode!r}")
    if mode == "r":
        if not os.path.exists(path):
            raise InvalidInputError(f"input: expected an existing file, got {path!r}")
        try:
            f = h5py.File(path, "r")
        except OSError as exc:
            raise _unreadable(path, exc) from None
        try:
            _check_schema(f, path)
        except BaseException:
            f.close()
            raise
    else:
        check_output(path)
        new = not os.path.exists(path)
        f = h5py.File(path, "a")
        if new:
            f.attrs["schema"] = SCHEMA_NAME
            f.attrs["schema_version"] = SCHEMA_VERSION
            f.attrs["package_version"] = __version__
            f.attrs["conventions"] = json.dumps(CONVENTIONS, sort_keys=True)
            f.flush()
        if _INCOMPLETE in f:
            del f[_INCOMPLETE]
            f.flush()
    try:
        yield f
    finally:
        f.close()


def _encode_attr(value):
    if isinstance(value, (dict, list, tuple)):
        return json.dumps(value, sort_keys=True)
    if value is None:
        return "null"
    return value


def write_group(f, path, arrays: dict, attrs: dict | None = None, replace=False):
    """Write datasets and attributes as one group at `path`, atomically (temp name + move).

    dicts and lists in `attrs` are stored as JSON strings. Raises InvalidInputError if the group
    exists and `replace` is false.
    """
    path = "/" + path.strip("/")
    if path in f and not replace:
        raise InvalidInputError(f"group: expected a new name, got existing {path!r}")
    tmp = f"/{_INCOMPLETE}/{uuid.uuid4().hex}"
    g = f.create_group(tmp)
    for key, value in arrays.items():
        value = np.asarray(value)
        if value.size >= 1024:
            g.create_dataset(key, data=value, chunks=True, compression="gzip", compression_opts=4, shuffle=True)
        else:
            g.create_dataset(key, data=value)
    for key, value in (attrs or {}).items():
        g.attrs[key] = _encode_attr(value)
    f.flush()
    if path in f:
        del f[path]
    parent = path.rsplit("/", 1)[0] or "/"
    f.require_group(parent)
    f.move(tmp, path)
    if not len(f[_INCOMPLETE]):
        del f[_INCOMPLETE]
    f.flush()


def _decode_attr(value):
    if isinstance(value, bytes):
        value = value.decode()
    if isinstance(value, str) and value[:1] in "{[" or value == "null":
        try:
            return json.loads(value)
        except (ValueError, TypeError):
            return value
    if isinstance(value, np.generic):
        return value.item()
    return value


def read_group(f, path):
    """Return (arrays, attrs) of a group: numpy arrays and decoded attributes."""
    g = f[path]
    arrays = {k: g[k][()] for k in g if isinstance(g[k], h5py.Dataset)}
    attrs = {k: _decode_attr(v) for k, v in g.attrs.items()}
    return arrays, attrs


def group_names(f, path):
    """Sorted names of the subgroups at `path` (empty if absent)."""
    if path not in f:
        return []
    return sorted(k for k, v in f[path].items() if isinstance(v, h5py.Group))
