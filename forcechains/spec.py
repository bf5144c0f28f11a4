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
from .kinds import INT, KINDS, REAL, REQUIRED, STR

# Per key: (kind of value, default or REQUIRED, extra check); each task kind declares its own
# keys (forcechains.kinds).
KIND_FIELDS = {name: kind.fields for name, kind in KINDS.items()}

GRID_FIELDS = {
    "f_max": (REAL, 4.0, ("real", 0.0, None, True)),
    "n_f": (INT, 401, ("int", 2, 1_000_000)),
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
    if kind == STR:
        if not isinstance(value, str):
            raise InvalidInputError(f"{where}: expected a string, got {value!r}")
    elif kind == INT:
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
            if default is REQUIRED:
                raise InvalidInputError(f"{where}.{key}: expected {kind}, got nothing (the key is required)")
            out[key] = default
        else:
            out[key] = _value(f"{where}.{key}", kind, table[key], check)
    return out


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
    return KINDS[kind].table(params)


def _check_tables(placed):
    """Sizes within one table must differ (they are told apart by mean N), and tables of
    different kinds must have different names; `placed` is a list of (where, ParameterSet)."""
    kinds, sizes, physics = {}, {}, {}
    for where, s in placed:
        key, size = table_key(s.kind, s.params), KINDS[s.kind].size(s.params)
        other = kinds.setdefault(key, (s.kind, where))
        if other[0] != s.kind:
            raise InvalidInputError(f"{where}: expected a table name not used by {other[1]}, got table {key!r} again")
        if KINDS[s.kind].series:
            first = physics.setdefault(key, (where, {k: s.params.get(k) for k in KINDS[s.kind].series}))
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
            if KINDS[kind].check is not None:
                KINDS[kind].check(where, params)
            name = params["name"] if params["name"] is not None else KINDS[kind].set_name(params)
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
