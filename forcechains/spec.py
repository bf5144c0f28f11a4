"""Ensemble job specifications: a TOML file -> a validated, canonical `JobSpec`.

A spec names a root seed, the common threshold grid, and lists of parameter sets, one
array-of-tables per task kind::

    seed = 20060223
    [grid]                   # f = linspace(0, f_max, n_f), f in units of the sample's mean force
    f_max = 4.0
    n_f = 401
    [[packings]]             # one task = one packing, its contacts and its per-level sweeps
    law = "hertz"
    pressure = 1e-3
    polydispersity = 0.2
    n_particles = 10000
    count = 100
    levels = 5               # sizes: the full cell and 2, 4, 8, 16 open pieces

Every key is checked: unknown keys, wrong types, negative counts, unknown force laws,
duplicate parameter sets and two sets of one m2 table (`table_key`) with the same system size raise `InvalidInputError` with one line naming the bad value. The
canonical form (`JobSpec.to_dict`) fills in every default, so two specs that mean the same job
compare equal, and `differences` says in words what changed between two of them.
Units: pressures as in forcechains.records (E' for Hertz, k for harmonic); forces in units of the
sample's own mean normal force on the grid.
"""
from __future__ import annotations

import json
import os

try:  # Python >= 3.11
    import tomllib
except ModuleNotFoundError:  # Python 3.10: the same parser as the tomli package
    import tomli as tomllib
from dataclasses import dataclass

import numpy as np

from . import _check
from .errors import InvalidInputError
from .records import FORCE_LAWS

_REQUIRED = object()

# Per key: (kind of value, default or _REQUIRED, extra check). None as a default means "use the
# library's own default" and is recorded as null.
_INT, _REAL, _STR = "an integer", "a real number", "a string"

KIND_FIELDS = {
    "packings": {
        "name": (_STR, None, None),
        # the m2 table the set joins (default: its own); sets of one table form one size series
        "table": (_STR, None, None),
        "law": (_STR, _REQUIRED, ("choice", FORCE_LAWS)),
        "pressure": (_REAL, _REQUIRED, ("real", 0.0, None, True)),
        "polydispersity": (_REAL, 0.2, ("real", 0.0, 1.0, False, True)),
        "n_particles": (_INT, _REQUIRED, ("int", 2)),
        "count": (_INT, _REQUIRED, ("int", 0)),
        "levels": (_INT, 5, ("int", 1, 13)),
        "residual_tol": (_REAL, None, ("real", 0.0, None, True)),
        "pressure_tol": (_REAL, None, ("real", 0.0, None, True)),
        "max_steps": (_INT, None, ("int", 1)),
        # a wall-clock cap per packing: bounded tasks, but machine-dependent outcomes
        "time_limit": (_REAL, None, ("real", 0.0, None, True)),
        "friction": (_REAL, None, ("real", 0.0, None)),
    },
    "percolation": {
        "name": (_STR, None, None),
        "lattice": (_STR, "triangular", ("choice", ("triangular", "square"))),
        "size": (_INT, _REQUIRED, ("int", 2)),
        "samples": (_INT, _REQUIRED, ("int", 1)),
        "count": (_INT, _REQUIRED, ("int", 0)),
    },
    "snooker": {
        "name": (_STR, None, None),
        "rows": (_INT, _REQUIRED, ("int", 4)),
        "samples": (_INT, _REQUIRED, ("int", 1)),
        # defaults well past the measured autocorrelation (tau_int of m2 near its peak is 1.5-20
        # sweeps for n = 26-103, docs/sources.md): samples start far from the all-equal start
        "thin": (_INT, 10, ("int", 1)),
        "burn_in": (_INT, 1000, ("int", 0)),
        "count": (_INT, _REQUIRED, ("int", 0)),
    },
    "qmodel": {
        "name": (_STR, None, None),
        "width": (_INT, _REQUIRED, ("int", 2)),
        "height": (_INT, _REQUIRED, ("int", 2)),
        "samples": (_INT, _REQUIRED, ("int", 1)),
        "variant": (_STR, "weightless", ("choice", ("weightless", "weighted"))),
        "count": (_INT, _REQUIRED, ("int", 0)),
    },
}

GRID_FIELDS = {
    "f_max": (_REAL, 4.0, ("real", 0.0, None, True)),
    "n_f": (_INT, 401, ("int", 2, 1_000_000)),
}

TOP_KEYS = ("seed", "description", "grid", *KIND_FIELDS)


@dataclass(frozen=True, slots=True)
class ParameterSet:
    """One parameter set of one task kind: `count` tasks with identical parameters."""

    kind: str
    name: str
    params: dict

    @property
    def count(self) -> int:
        return self.params["count"]


@dataclass(frozen=True, slots=True)
class JobSpec:
    """A validated ensemble job: root seed, threshold grid, parameter sets (in file order)."""

    seed: int
    f_max: float
    n_f: int
    sets: tuple
    description: str = ""

    @property
    def f_grid(self) -> np.ndarray:
        """(n_f,) float64 thresholds 0 ... f_max in units of the sample's own mean force."""
        return np.linspace(0.0, self.f_max, self.n_f)

    def to_dict(self) -> dict:
        """Canonical, JSON-serialisable form with every default filled in."""
        out = {"seed": self.seed, "description": self.description, "grid": {"f_max": self.f_max, "n_f": self.n_f}}
        for kind in KIND_FIELDS:
            entries = [dict(s.params) for s in self.sets if s.kind == kind]
            if entries:
                out[kind] = entries
        return out

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), sort_keys=True)


def _value(where, kind, value, check):
    if kind == _STR:
        if not isinstance(value, str):
            raise InvalidInputError(f"{where}: expected a string, got {value!r}")
    elif kind == _INT:
        value = _check.integer(where, value)
    else:
        value = _check.real(where, value)
    if check is None:
        return value
    if check[0] == "choice":
        return _check.choice(where, value, check[1])
    if check[0] == "int":
        return _check.integer(where, value, *check[1:])
    return _check.real(where, value, *check[1:])


def _table(where, table, fields):
    if not isinstance(table, dict):
        raise InvalidInputError(f"{where}: expected a table, got {type(table).__name__} {table!r}")
    for key in table:
        if key not in fields:
            raise InvalidInputError(f"{where}.{key}: expected one of the keys {', '.join(fields)}, got unknown key {key!r}")
    out = {}
    for key, (kind, default, check) in fields.items():
        if key not in table:
            if default is _REQUIRED:
                raise InvalidInputError(f"{where}.{key}: expected {kind}, got nothing (the key is required)")
            out[key] = default
        else:
            out[key] = _value(f"{where}.{key}", kind, table[key], check)
    return out


def _set_name(kind, p):
    if p["name"] is not None:
        return p["name"]
    if kind == "packings":
        # The canonical name of forcechains.io.set_name, restated here so the spec stays free of
        # h5py; tests check that the two agree.
        name = f"{p['law']}_p{p['pressure']:.0e}_d{p['polydispersity']:.2f}_n{p['n_particles']}"
        if p["friction"] is not None:
            name += f"_mu{p['friction']:g}"
        return name
    if kind == "percolation":
        return f"{p['lattice']}_L{p['size']}"
    if kind == "snooker":
        return f"snooker_n{p['rows']}"
    return f"qmodel_{p['variant']}_w{p['width']}_h{p['height']}"


def _check_set(where, kind, p):
    if kind == "packings":
        if p["friction"] is not None and p["law"] != "hertz-mindlin":
            raise InvalidInputError(
                f"{where}.friction: expected no friction for the frictionless law {p['law']!r}, got {p['friction']!r}"
            )
        pieces = 2 ** (p["levels"] - 1)
        if p["n_particles"] < 8 * pieces:
            raise InvalidInputError(
                f"{where}.levels: expected at least 8 grains per piece ({pieces} pieces need n_particles >= {8 * pieces}), "
                f"got levels {p['levels']} for n_particles {p['n_particles']}"
            )


def table_key(kind: str, params: dict) -> str:
    """The name of the M2Table a parameter set's samples belong to (also /tables/<name>).

    A packing set is one table on its own, named like the set (its sizes are the subsystem
    levels), unless it names a `table`: the packing sets of one table are one size series, whose
    sizes are (grains per piece, shape) over all their levels. The sets of another kind form one
    table with one size per set, split by what changes the physics: 'snooker',
    'percolation_<lattice>', 'qmodel_<variant>_aspect<h/w>' (a finite-size family needs a fixed
    aspect ratio, docs/science.md, q-model; samples per task, thinning and burn-in may differ
    between sizes).
    """
    if kind == "packings":
        return params.get("table") or params["name"]
    if kind == "percolation":
        return f"percolation_{params['lattice']}"
    if kind == "qmodel":
        return f"qmodel_{params['variant']}_aspect{params['height'] / params['width']:g}"
    return kind


#: What packing sets of one table must share: they differ only in size, count, levels and limits.
SERIES_KEYS = ("law", "pressure", "polydispersity", "friction")


def _size_key(kind, p):
    """What fixes a set's system size within its table."""
    return {"packings": p.get("n_particles"), "percolation": p.get("size"), "snooker": p.get("rows")}.get(kind, (p.get("width"), p.get("height")))


def _check_tables(placed):
    """Sizes within one table must differ (they are told apart by mean N), and tables of
    different kinds must have different names; `placed` is a list of (where, ParameterSet)."""
    kinds, sizes, physics = {}, {}, {}
    for where, s in placed:
        key, size = table_key(s.kind, s.params), _size_key(s.kind, s.params)
        other = kinds.setdefault(key, (s.kind, where))
        if other[0] != s.kind:
            raise InvalidInputError(f"{where}: expected a table name not used by {other[1]}, got table {key!r} again")
        if s.kind == "packings":
            first = physics.setdefault(key, (where, {k: s.params.get(k) for k in SERIES_KEYS}))
            for k, v in first[1].items():
                if s.params.get(k) != v:
                    raise InvalidInputError(
                        f"{where}.{k}: expected {v!r} as in {first[0]}, which shares table {key!r}, got {s.params.get(k)!r}"
                    )
        if size is not None:
            other = sizes.setdefault((key, size), where)
            if other != where:
                raise InvalidInputError(
                    f"{where}: expected a size other than that of {other} in table {key!r}, got the same size {size!r}"
                )


def parse_spec(data: dict) -> JobSpec:
    """Validate a spec given as a dict (parsed TOML) and return its canonical JobSpec."""
    if not isinstance(data, dict):
        raise InvalidInputError(f"spec: expected a table, got {type(data).__name__}")
    for key in data:
        if key not in TOP_KEYS:
            raise InvalidInputError(f"{key}: expected one of the top-level keys {', '.join(TOP_KEYS)}, got unknown key {key!r}")
    if "seed" not in data:
        raise InvalidInputError("seed: expected an integer >= 0, got nothing (the key is required)")
    seed = _check.integer("seed", data["seed"], minimum=0)
    description = data.get("description", "")
    if not isinstance(description, str):
        raise InvalidInputError(f"description: expected a string, got {description!r}")
    grid = _table("grid", data.get("grid", {}), GRID_FIELDS)
    sets, seen, placed = [], {}, []
    for kind in KIND_FIELDS:
        if kind not in data:
            continue
        entries = data[kind]
        if not isinstance(entries, list):
            raise InvalidInputError(f"{kind}: expected an array of tables [[{kind}]], got {type(entries).__name__}")
        for q, table in enumerate(entries):
            where = f"{kind}[{q}]"
            params = _table(where, table, KIND_FIELDS[kind])
            _check_set(where, kind, params)
            name = _set_name(kind, params)
            for key, value in (("name", name), ("table", params.get("table") or name)):
                if not value or "/" in value or value.startswith("."):
                    raise InvalidInputError(f"{where}.{key}: expected a name without '/' or a leading '.', got {value!r}")
            if (kind, name) in seen:
                raise InvalidInputError(
                    f"{where}: expected a parameter set distinct from {seen[(kind, name)]}, got the same set name {name!r}"
                )
            seen[(kind, name)] = where
            params["name"] = name
            sets.append(ParameterSet(kind, name, params))
            placed.append((where, sets[-1]))
    _check_tables(placed)
    if not sets:
        raise InvalidInputError(f"spec: expected at least one parameter set ([[{']], [['.join(KIND_FIELDS)}]]), got none")
    return JobSpec(seed=seed, f_max=grid["f_max"], n_f=grid["n_f"], sets=tuple(sets), description=description)


def load_spec(path) -> JobSpec:
    """Read and validate a TOML spec file; every problem is one InvalidInputError line."""
    path = os.fspath(path)
    try:
        with open(path, "rb") as fh:
            data = tomllib.load(fh)
    except FileNotFoundError:
        raise InvalidInputError(f"spec: expected an existing TOML file, got {path!r}") from None
    except IsADirectoryError:
        raise InvalidInputError(f"spec: expected a TOML file, got directory {path!r}") from None
    except tomllib.TOMLDecodeError as exc:
        raise InvalidInputError(f"spec: expected valid TOML, got {exc} in {path!r}") from None
    return parse_spec(data)


def spec_from_dict(recorded: dict) -> JobSpec:
    """Rebuild a JobSpec from its canonical dict (as recorded in an output file)."""
    data = json.loads(json.dumps(recorded))
    for kind in KIND_FIELDS:
        for entry in data.get(kind, []):
            for key in [k for k, v in entry.items() if v is None]:
                del entry[key]
    return parse_spec(data)


def _flatten(value, prefix=""):
    if isinstance(value, dict):
        out = {}
        for k, v in value.items():
            out.update(_flatten(v, f"{prefix}.{k}" if prefix else k))
        return out
    if isinstance(value, list):
        out = {f"{prefix}": f"{len(value)} entries"} if prefix.split(".")[-1] in KIND_FIELDS else {}
        for q, v in enumerate(value):
            out.update(_flatten(v, f"{prefix}[{q}]"))
        return out
    return {prefix: value}


def differences(recorded: dict, current: dict) -> list:
    """What differs between two canonical spec dicts, as 'key: recorded X, got Y' strings.

    A key missing on one side and None (the library default) on the other is not a difference,
    so files recorded before an optional key existed still resume.
    """
    a, b = _flatten(recorded), _flatten(current)
    out = []
    for key in sorted(set(a) | set(b)):
        va, vb = a.get(key, "absent"), b.get(key, "absent")
        # an optional key added in a later version (default None) is no difference
        if va != vb and {va, vb} != {"absent", None}:
            out.append(f"{key}: recorded {va!r}, got {vb!r}")
    return out


def only_counts_grew(recorded: dict, current: dict) -> bool:
    """True when the two specs differ at most in parameter-set counts, none of which shrank."""
    def strip(d):
        d = json.loads(json.dumps(d))
        counts = {}
        for kind in KIND_FIELDS:
            for q, entry in enumerate(d.get(kind, [])):
                counts[(kind, q)] = entry.pop("count")
                for key in [k for k, v in entry.items() if v is None]:
                    del entry[key]  # as in differences: a None default equals an absent key
        return d, counts

    ra, ca = strip(recorded)
    rb, cb = strip(current)
    return ra == rb and ca.keys() == cb.keys() and all(cb[k] >= ca[k] for k in ca)
