"""m2 tables in the store and as CSV, and the plain bond-list CSV reader.

Units: f in units of each sample's own mean normal force; N = number of bonds (mean per size).

HDF5 layout: /tables/<set>/ holds f (k,), sizes (s,), m2 and m2_err (s, k), aspect (s,) float64
and periodic (s,) bool when known, and per size q the per-sample arrays samples_<q> (n_q, k),
groups_<q> (n_q,), f_span_<q> (n_q,), s_span_<q> (n_q,) when present; attributes set_name, variant, n_sizes,
provenance (JSON).
CSV tables: header `N,f,m2,m2_err` (+ `set` when several sets, + `variant` naming the m2
definition when it is not the default 'sum_excl_largest_over_N', + `aspect`, `periodic` when
known), one row per size and threshold.
Bond lists: header with at least `i,j,force` (grain indices from 0; other columns ignored).
"""
from __future__ import annotations

import csv
import os

import numpy as np

from ..errors import InvalidInputError
from ..records import ContactNetwork, M2Table
from .store import group_names, read_group, write_group

TABLE_COLUMNS = ("N", "f", "m2", "m2_err")
SHAPE_COLUMNS = ("aspect", "periodic")
BOND_COLUMNS = ("i", "j", "force")
HDF5_MAGIC = b"\x89HDF\r\n\x1a\n"

DEFAULT_VARIANT = "sum_excl_largest_over_N"
VARIANTS = (DEFAULT_VARIANT, "mean_s2_over_clusters")


def write_table(f, table: M2Table, provenance: dict | None = None, replace: bool = False, dtype=None) -> str:
    """Write one M2Table atomically to /tables/<set_name>; returns the group path.

    dtype : store m2, m2_err and the per-sample m2, f_span and s_span in this float type (e.g. float32 for
        a compact file; read back as float64); None keeps float64.
    """
    if not isinstance(table, M2Table):
        raise InvalidInputError(f"table: expected an M2Table, got {type(table).__name__}")
    cast = (lambda a: a) if dtype is None else (lambda a: np.asarray(a).astype(dtype))
    arrays = {"f": table.f, "sizes": table.sizes, "m2": cast(table.m2), "m2_err": cast(table.m2_err)}
    for name in ("aspect", "periodic"):
        if getattr(table, name) is not None:
            arrays[name] = getattr(table, name)
    for name in ("samples", "groups", "f_span", "s_span"):
        value = getattr(table, name)
        if value is not None:
            for q, a in enumerate(value):
                arrays[f"{name}_{q:03d}"] = cast(a) if name != "groups" else a
    path = f"tables/{table.set_name}"
    write_group(
        f, path, arrays,
        {"set_name": table.set_name, "variant": table.variant, "n_sizes": int(table.sizes.shape[0]),
         "provenance": provenance or {}},
        replace=replace,
    )
    return "/" + path


def read_table(f, set_name: str) -> M2Table:
    """The M2Table stored under /tables/<set_name>."""
    path = f"tables/{set_name}"
    if path not in f:
        raise InvalidInputError(f"set: expected one of {table_names(f)}, got {set_name!r}")
    arrays, attrs = read_group(f, path)
    s = int(attrs["n_sizes"])

    def per_size(name):
        keys = [f"{name}_{q:03d}" for q in range(s)]
        return tuple(arrays[k] for k in keys) if s and all(k in arrays for k in keys) else None

    return M2Table(
        f=arrays["f"], sizes=arrays["sizes"], m2=arrays["m2"], m2_err=arrays["m2_err"],
        samples=per_size("samples"), groups=per_size("groups"), f_span=per_size("f_span"), s_span=per_size("s_span"),
        set_name=attrs.get("set_name", set_name), variant=attrs.get("variant", "sum_excl_largest_over_N"),
        aspect=arrays.get("aspect"), periodic=arrays.get("periodic"),
    )


def table_names(f) -> list[str]:
    return group_names(f, "tables")


def read_tables(f) -> dict[str, M2Table]:
    """{set name: M2Table} of every table in an open store, sorted by set name."""
    return {name: read_table(f, name) for name in table_names(f)}


def read_m2_tables(path) -> list[M2Table]:
    """The M2Tables of a table file, HDF5 (written by `forcechains sweep`) or CSV, by path.

    A batch job file that has no /tables yet (a job still running or interrupted) gives the
    tables of its finished tasks (forcechains.io.tasks.tables_from_tasks).
    """
    from .store import open_store

    with open(os.fspath(path), "rb") if os.path.isfile(path) else _missing(path) as fh:
        magic = fh.read(8)
    if magic == HDF5_MAGIC:
        with open_store(path) as f:
            tables = read_tables(f)
            if not tables and "job" in f and "tasks" in f:
                from .tasks import tables_from_tasks

                tables = tables_from_tasks(f)
            return list(tables.values())
    return read_tables_csv(path)


def _missing(path):
    raise InvalidInputError(f"input: expected an existing file, got {os.fspath(path)!r}")


def write_m2_tables(path, tables, provenance: dict | None = None, replace: bool = True) -> None:
    """Write tables into the store at `path` (created if absent), one group per set."""
    from .store import open_store

    with open_store(path, "a") as f:
        for t in [tables] if isinstance(tables, M2Table) else tables:
            write_table(f, t, provenance=provenance, replace=replace)


def write_tables_csv(path, tables) -> None:
    """CSV with header N,f,m2,m2_err (+ set for several tables, + variant if any is not the default,
    + aspect and periodic (1/0) if any table knows them; empty for a table that does not).

    Full float precision. The `variant` column keeps the m2 definition through the CSV round trip;
    a default-only table without shape information keeps the plain four (or five) columns.
    """
    if isinstance(tables, M2Table):
        tables = [tables]
    multi = len(tables) > 1
    tagged = any(t.variant != DEFAULT_VARIANT for t in tables)
    shaped = [c for c in SHAPE_COLUMNS if any(getattr(t, c) is not None for t in tables)]
    tmp = f"{os.fspath(path)}.tmp-{os.getpid()}"
    with open(tmp, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(list(TABLE_COLUMNS) + (["set"] if multi else []) + (["variant"] if tagged else []) + shaped)
        for t in tables:
            extra = ([t.set_name] if multi else []) + ([t.variant] if tagged else [])
            for q, n in enumerate(t.sizes):
                shape = [_shape_text(getattr(t, c), q) for c in shaped]
                for k, fv in enumerate(t.f):
                    row = [repr(float(n)), repr(float(fv)), repr(float(t.m2[q, k])), repr(float(t.m2_err[q, k]))]
                    w.writerow(row + extra + shape)
    os.replace(tmp, path)


def _shape_text(values, q):
    if values is None:
        return ""
    return str(int(values[q])) if values.dtype == np.bool_ else repr(float(values[q]))


def _rows(path, required):
    """Header and rows of a CSV file, refusing files without the required columns."""
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise InvalidInputError(f"input: expected an existing CSV file, got {path!r}")
    with open(path, newline="") as fh:
        reader = csv.reader(fh)
        try:
            header = [h.strip() for h in next(reader)]
        except StopIteration:
            raise InvalidInputError(f"{path}: expected a header line with columns {','.join(required)}, got an empty file") from None
        except (csv.Error, UnicodeDecodeError) as exc:
            raise InvalidInputError(f"{path}: expected a CSV file, got unreadable text ({exc})") from None
        missing = [c for c in required if c not in header]
        if missing:
            raise InvalidInputError(f"{path}: expected columns {','.join(required)}, got header {','.join(header)!r} (missing {','.join(missing)})")
        rows = []
        try:
            for row in reader:
                if row and any(c.strip() for c in row):
                    rows.append((reader.line_num, row))
        except (csv.Error, UnicodeDecodeError) as exc:
            raise InvalidInputError(f"{path} line {reader.line_num}: expected CSV text, got unreadable text ({exc})") from None
    return path, header, rows


def _column(path, header, rows, name, kind):
    """One column as an array; a one-line error names the first bad value and its line."""
    c = header.index(name)
    out = np.empty(len(rows), np.int64 if kind == "index" else np.float64)
    for q, (line, row) in enumerate(rows):
        text = row[c].strip() if c < len(row) else ""
        try:
            value = int(text) if kind == "index" else float(text)
        except ValueError:
            want = "an integer grain index" if kind == "index" else "a number"
            raise InvalidInputError(f"{path} line {line}: {name}: expected {want}, got {text!r}") from None
        out[q] = value
    return out


def read_bonds_csv(path, n_nodes: int | None = None) -> ContactNetwork:
    """A ContactNetwork from a bond list with header `i,j,force` (extra columns ignored).

    Grain indices start at 0; n_nodes defaults to the largest index + 1. Refused with a one-line
    error: a missing column, a non-numeric value, a negative or NaN/inf force, an index out of
    range, a file without bonds.
    """
    path, header, rows = _rows(path, BOND_COLUMNS)
    if not rows:
        raise InvalidInputError(f"{path}: expected at least one bond, got none")
    i = _column(path, header, rows, "i", "index")
    j = _column(path, header, rows, "j", "index")
    force = _column(path, header, rows, "force", "number")
    bad = np.flatnonzero(~np.isfinite(force) | (force < 0))
    if bad.size:
        line = rows[bad[0]][0]
        raise InvalidInputError(f"{path} line {line}: force: expected a finite number >= 0, got {float(force[bad[0]])!r}")
    top = int(max(i.max(), j.max())) + 1
    n = top if n_nodes is None else int(n_nodes)
    for name, idx in (("i", i), ("j", j)):
        bad = np.flatnonzero((idx < 0) | (idx >= n))
        if bad.size:
            line = rows[bad[0]][0]
            raise InvalidInputError(f"{path} line {line}: {name}: expected a grain index in [0, {n}), got {int(idx[bad[0]])} (index out of range)")
    return ContactNetwork(n_nodes=n, i=i, j=j, force=force, source=f"csv:{os.path.basename(path)}")


_PERIODIC_TEXT = {"1": True, "true": True, "0": False, "false": False}


def _shape_values(path, header, rows, name):
    """The aspect or periodic column as a list (None for an empty cell or a missing column)."""
    if name not in header:
        return [None] * len(rows)
    c = header.index(name)
    out = []
    for line, row in rows:
        text = row[c].strip() if c < len(row) else ""
        if not text:
            out.append(None)
        elif name == "periodic":
            if text.lower() not in _PERIODIC_TEXT:
                raise InvalidInputError(f"{path} line {line}: periodic: expected 0, 1, true or false, got {text!r}")
            out.append(_PERIODIC_TEXT[text.lower()])
        else:
            try:
                value = float(text)
            except ValueError:
                value = float("nan")
            if not (np.isfinite(value) and value >= 1.0):
                raise InvalidInputError(f"{path} line {line}: aspect: expected a finite number >= 1 (long / short side), got {text!r}")
            out.append(value)
    return out


def _per_size(path, name, set_name, values, N, sizes):
    """One value of `name` per size of a set, or None when the set leaves the column empty."""
    if all(v is None for v in values):
        return None
    out = []
    for n in sizes:
        seen = {values[r] for r in np.flatnonzero(N == n)}
        if len(seen) > 1:
            shown = ", ".join(sorted("empty" if v is None else str(v) for v in seen))
            raise InvalidInputError(f"{path}: set {set_name!r}: {name}: expected one value per size, got {shown} at N = {n:g}")
        if None in seen:
            raise InvalidInputError(f"{path}: set {set_name!r}: {name}: expected a value for every size, got none at N = {n:g}")
        out.append(seen.pop())
    return out


def read_tables_csv(path) -> list[M2Table]:
    """M2Tables from a CSV with header N,f,m2,m2_err (+ optional set, variant, aspect, periodic).

    One table per set. Every size of a set must list the same thresholds. The tables carry
    means and errors only. Without a `variant` column m2 is the default definition; an unknown
    or, within one set, mixed variant is refused with a one-line error. `aspect` (long / short
    side, >= 1) and `periodic` (0/1 or true/false) hold one value per size, or are empty for a
    set of unknown shape.
    """
    path, header, rows = _rows(path, TABLE_COLUMNS)
    if not rows:
        raise InvalidInputError(f"{path}: expected table rows, got none")
    cols = {name: _column(path, header, rows, name, "number") for name in TABLE_COLUMNS}
    for name, v in cols.items():
        bad = np.flatnonzero(~np.isfinite(v))
        if bad.size:
            raise InvalidInputError(f"{path} line {rows[bad[0]][0]}: {name}: expected a finite number, got {float(v[bad[0]])!r}")
    bad = np.flatnonzero((cols["m2_err"] < 0) | (cols["m2"] < 0) | (cols["N"] <= 0))
    if bad.size:
        line = rows[bad[0]][0]
        raise InvalidInputError(f"{path} line {line}: N, m2, m2_err: expected N > 0, m2 >= 0, m2_err >= 0, got a row breaking this")
    if "set" in header:
        c = header.index("set")
        sets = np.array([row[c].strip() if c < len(row) else "" for _, row in rows])
    else:
        sets = np.array([os.path.splitext(os.path.basename(path))[0]] * len(rows))
    if "variant" in header:
        c = header.index("variant")
        variants = np.array([row[c].strip() if c < len(row) else "" for _, row in rows])
        bad = np.flatnonzero(~np.isin(variants, VARIANTS))
        if bad.size:
            raise InvalidInputError(f"{path} line {rows[bad[0]][0]}: variant: expected one of "
                                    f"{', '.join(repr(v) for v in VARIANTS)}, got {str(variants[bad[0]])!r}")
    else:
        variants = np.full(len(rows), DEFAULT_VARIANT)
    shapes = {c: _shape_values(path, header, rows, c) for c in SHAPE_COLUMNS}
    tables = []
    for name in dict.fromkeys(sets.tolist()):
        sel = sets == name
        N, f, m2, err = (cols[k][sel] for k in TABLE_COLUMNS)
        sizes = np.unique(N)
        grid = np.unique(f)
        if N.shape[0] != sizes.shape[0] * grid.shape[0]:
            raise InvalidInputError(f"{path}: set {name!r}: expected every size on the same f grid once, got {N.shape[0]} rows for {sizes.shape[0]} sizes x {grid.shape[0]} thresholds")
        q = np.searchsorted(sizes, N)
        k = np.searchsorted(grid, f)
        M = np.full((sizes.shape[0], grid.shape[0]), np.nan)
        E = np.full_like(M, np.nan)
        M[q, k] = m2
        E[q, k] = err
        if np.isnan(M).any():
            raise InvalidInputError(f"{path}: set {name!r}: expected every size on the same f grid once, got missing or repeated (N, f) pairs")
        kinds = np.unique(variants[sel])
        if kinds.size > 1:
            raise InvalidInputError(f"{path}: set {name!r}: expected one variant per set, got {', '.join(kinds.tolist())}")
        shape = {c: _per_size(path, c, name, [v for v, keep in zip(shapes[c], sel) if keep], N, sizes)
                 for c in SHAPE_COLUMNS}
        tables.append(M2Table(f=grid, sizes=sizes, m2=M, m2_err=E, set_name=name, variant=str(kinds[0]), **shape))
    return tables
