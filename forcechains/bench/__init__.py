"""Speed-against-error benchmarks, one module per topic (`forcechains bench TOPIC`).

Times are medians of repeats; every table also carries a baseline measured in the same process,
because this machine is shared and noisy.
"""
import json
import time


def median_time(fn, repeats=5):
    """Median wall time of `fn()` over `repeats` calls, and its last result."""
    times = []
    result = None
    for _ in range(repeats):
        t0 = time.perf_counter()
        result = fn()
        times.append(time.perf_counter() - t0)
    times.sort()
    return times[len(times) // 2], result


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


def write_json(path, payload):
    with open(path, "w") as fh:
        json.dump(payload, fh, indent=2, sort_keys=True)
