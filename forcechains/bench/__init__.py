"""Speed-against-error benchmarks, one module per topic (`forcechains bench TOPIC`).

Times are medians of repeats; every table also carries a baseline measured in the same process,
because this machine is shared and noisy.
"""
import json
import time

from .._text import print_table  # noqa: F401  (the benches print their tables with it)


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


def write_json(path, payload):
    with open(path, "w") as fh:
        json.dump(payload, fh, indent=2, sort_keys=True)
