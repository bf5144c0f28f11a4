"""Aligned plain-text tables for terminal output (the sweep summary, the benchmarks)."""


def print_table(rows, columns, file=None):
    """Print dict rows as an aligned text table."""
    widths = {c: max(len(c), *(len(_fmt(r.get(c))) for r in rows)) if rows else len(c) for c in columns}
    print("  ".join(c.rjust(widths[c]) for c in columns), file=file)
    for r in rows:
        print("  ".join(_fmt(r.get(c)).rjust(widths[c]) for c in columns), file=file)


def _fmt(v):
    if isinstance(v, float):
        return f"{v:.4g}"
    return "" if v is None else str(v)
