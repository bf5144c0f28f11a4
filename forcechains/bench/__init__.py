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
    """Write a bench's tables as JSON, with `meta`: the command line, date, machine and version
    (what `forcechains bench page` prints above the tables)."""
    import datetime
    import os
    import platform
    import sys

    from .. import __version__

    meta = {"command": "forcechains " + " ".join(sys.argv[1:]), "version": __version__,
            "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
            "machine": f"{platform.platform()}, {os.cpu_count()} CPUs, Python {platform.python_version()}"}
    with open(path, "w") as fh:
        json.dump({**payload, "meta": meta}, fh, indent=2, sort_keys=True, default=str)
