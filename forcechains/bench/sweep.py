"""`forcechains bench sweep`: speed of the sweep against one sort, and m2 error against samples.

Units: times in milliseconds (wall, and CPU time of the thread: median and minimum); f in units of the sample's mean force; N in bonds.

1. Speed (median wall and CPU-thread times): the sweep of one ~25,000-bond network with all five
   subsystem levels (one sort of packed keys, one pass: a union-find over the finest pieces plus
   per-level groups joined by the cut bonds; subsystems.sweep_levels, per-step Sweep records, and
   subsystems.sweep_levels_on_grid, m2 straight onto the 401-point grid), against np.argsort
   of its forces run right before every timed call (x_argsort: median of those paired ratios;
   the goal is a ratio
   <= 3); also the sweep of the full cell alone, the naive route (halve, then sweep every piece
   with its own sort) and one LabelIndex.labels call.
   Then a profile by phase: the sort, the pieces (finest piece, side masks, bond levels), and
   the kernel cut short after each stage (copies of the kernel's own source with the later
   stages removed), the full kernel with grid and with per-step outputs, and the Sweep records.
   The network is a packing's (forcechains.contacts): the first of --packing FILE, else a new
   10,000-grain Hertz packing (p = 1e-2, d = 0.2; about 27,000 bonds); --lattice uses a periodic
   triangular lattice of L = 90 instead (24,300 bonds, i.i.d. forces).
2. Error: m2 at the exact f_c of triangular-lattice percolation (L = --error-size) as a function
   of the number of samples: the standard error of the mean over samples, relative, against the
   1.6 / sqrt(samples) rule of docs/science.md, Percolation control, and the time per sample.
"""
from __future__ import annotations

import numpy as np

from . import print_table, write_json


def _network(path, set_name, lattice=False):
    if lattice:
        from ..sources.percolation import lattice_network

        return lattice_network("triangular", 90, 0), "triangular lattice L=90 (iid U(0,1))"
    if path is None:
        import time

        from ..contacts import find_contacts
        from ..packing import make_packing

        t0 = time.perf_counter()
        # tolerances relaxed from the defaults: the bench needs a realistic network, fast
        packing = make_packing(10000, 1e-2, 0.2, "hertz", 1, residual_tol=1e-6, pressure_tol=1e-4)
        return find_contacts(packing), (f"new Hertz packing, 10000 grains, p=1e-2, d=0.2, seed 1 "
                                        f"(made in {time.perf_counter() - t0:.0f} s)")
    from ..contacts import find_contacts
    from ..io.packings import read_packings
    from ..io.store import open_store

    with open_store(path) as f:
        for set_, index, packing in read_packings(f, set_name):
            net = find_contacts(packing)
            return net, f"packing {set_}/{index} of {packing.n_particles} grains"
    from ..errors import InvalidInputError

    raise InvalidInputError(f"packing: expected a file with packings, got none in {path!r}")


def _paired(fn, baseline, repeats):
    """Wall and CPU-thread times of fn, each run right after one run of the baseline: per-run
    ratios to the baseline next to it are far less sensitive to other processes than ratios of
    separate medians (the minimum shows how much of a median is contention)."""
    import time

    wall, cpu, base_cpu, wall_x, cpu_x = [], [], [], [], []
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.thread_time()
        baseline()
        t1, c1 = time.perf_counter(), time.thread_time()
        fn()
        t2, c2 = time.perf_counter(), time.thread_time()
        wall.append(t2 - t1)
        cpu.append(c2 - c1)
        base_cpu.append(c1 - c0)
        wall_x.append((t2 - t1) / (t1 - t0))
        cpu_x.append((c2 - c1) / max(c1 - c0, 1e-9))
    # the last column: fastest run over fastest baseline run
    return [np.median(wall), np.median(cpu), np.min(cpu), np.median(wall_x), np.median(cpu_x),
            np.min(cpu) / max(np.min(base_cpu), 1e-9)]


def speed(net, repeats=7):
    """Rows of median wall and CPU times (ms) and their ratios to one np.argsort of the forces."""
    from ..network import LabelIndex, sweep
    from ..subsystems import halve, sweep_levels, sweep_levels_on_grid

    sweep(net)
    sweep_levels(net, 5)  # compile outside the timings
    sweep_levels_on_grid(net, 5)
    li = LabelIndex(net)
    li.labels(1.0)
    pieces = halve(net, 5)
    cases = [
        ("np.argsort(force) (baseline)", lambda: np.argsort(net.force), repeats),
        ("sweep, full cell", lambda: sweep(net), repeats),
        ("sweep_levels, 5 levels (31 samples)", lambda: sweep_levels(net, 5), repeats),
        ("sweep_levels_on_grid, 5 levels, 401 f", lambda: sweep_levels_on_grid(net, 5), repeats),
        ("halve(5) (piece records)", lambda: halve(net, 5), max(3, repeats // 2)),
        ("sweep of every halve() piece, own sorts", lambda: [[sweep(p) for p in level] for level in pieces],
         max(3, repeats // 2)),
        ("LabelIndex.labels(f)", lambda: li.labels(1.3), repeats),
        ("LabelIndex.summary(f)", lambda: li.summary(1.3), repeats),
    ]
    return _timed(cases)


def _timed(cases):
    """Rows of median times (ms) and of median paired ratios to the first case (the baseline)."""
    baseline = cases[0][1]
    rows = []
    for what, fn, r in cases:
        wall, cpu, cpu_min, wall_x, cpu_x, cpu_min_x = _paired(fn, baseline, r)
        rows.append({"what": what, "ms": 1e3 * wall, "x_argsort": wall_x, "cpu_ms": 1e3 * cpu, "cpu_x_argsort": cpu_x,
                     "cpu_min_ms": 1e3 * cpu_min, "cpu_min_x_argsort": cpu_min_x})
    return rows


def _kernel_stage(cut_at, replacement):
    """A copy of _sweep_kernel with one stage removed (profiling only; not cached): the cut is
    made in _sweep_kernel or in its bond loop _add_bonds, whichever holds `cut_at`."""
    import inspect

    import numba

    from .. import _network_kernels as kernels

    scope = dict(kernels.__dict__)
    sources = {}
    for name in ("_add_bonds", "_sweep_kernel"):
        src = inspect.getsource(getattr(kernels, name).py_func)
        sources[name] = src[src.index("def "):]  # without the decorator
    if sum(src.count(cut_at) for src in sources.values()) != 1:
        raise RuntimeError(f"bench: kernel source changed, cannot cut it at {cut_at.strip()!r}")
    for name, options in (("_add_bonds", {"_nrt": False, "forceinline": True}), ("_sweep_kernel", {})):
        exec(sources[name].replace(cut_at, replacement), scope)
        scope[name] = numba.njit(nogil=True, **options)(scope[name])
    return scope["_sweep_kernel"]


def phases(net, repeats=7):
    """Median times of the phases of sweep_levels_on_grid(net, 5) and sweep_levels(net, 5),
    against np.argsort of the forces. Kernel rows are cumulative: copies of the kernel cut
    short after a stage (timing only; the cut copies compute wrong numbers)."""
    from .. import network as nw
    from .. import subsystems as sub
    from .._network_kernels import StepColumns, SweepBonds, _sweep_kernel

    first = _kernel_stage("    state = _new_state(", "    return pieces.n_bonds\n    state = _new_state(")
    setup = _kernel_stage("    _add_bonds(", "    return pieces.n_bonds\n    _add_bonds(")
    no_union = _kernel_stage("        ra = _find_kernel(base.parent, a)\n",
                             "        continue\n        ra = _find_kernel(base.parent, a)\n")
    no_groups = _kernel_stage("            used = _add_cut_bond(", "            pass\n        elif False:\n            used = _add_cut_bond(")
    forces = net.force
    order = nw._force_order(forces)
    hid, masks, depth, mode0 = sub._level_arrays(net, 5)
    wrap = mode0 == nw.SPAN_WRAP
    image = net.image if wrap else np.zeros((0, 2), np.int64)
    m = order.shape[0]
    e = StepColumns(np.zeros(0), np.zeros(0), np.zeros(0), np.zeros(0, np.int64), np.zeros(0, np.int64))
    grid = nw.DEFAULT_F_GRID

    def block():
        b = np.empty((5, 5 * m))
        return StepColumns(b[0], b[1], b[2], b[3].view(np.int64), b[4].view(np.int64))

    args = (order, SweepBonds(net.i, net.j, forces, image, depth), hid, masks, 5, wrap)
    for fn in (first, setup, no_union, no_groups):
        fn(*args, grid, e)
    out = nw._run_levels(net, forces, order, hid, masks, depth, 5, mode0)
    cases = [
        ("np.argsort(force) (baseline)", lambda: np.argsort(forces), repeats),
        ("sort: packed keys, np.sort (network._force_order)", lambda: nw._force_order(forces), repeats),
        ("pieces, side masks, bond levels", lambda: sub._level_arrays(net, 5), repeats),
        ("kernel: piece bond counts and means", lambda: first(*args, grid, e), repeats),
        ("kernel: + state", lambda: setup(*args, grid, e), repeats),
        ("kernel: + grid points, no union-find", lambda: no_union(*args, grid, e), repeats),
        ("kernel: + base union-find, no groups", lambda: no_groups(*args, grid, e), repeats),
        ("kernel: full, grid outputs", lambda: _sweep_kernel(*args, grid, e), repeats),
        ("kernel: full, per-step outputs", lambda: _sweep_kernel(*args, np.zeros(0), block()), repeats),
        ("31 Sweep records", lambda: nw._sweeps_from(out, [1, 2, 4, 8, 16], nw.VARIANTS[0]), repeats),
        ("sweep_levels_on_grid(net, 5), all phases", lambda: sub.sweep_levels_on_grid(net, 5), repeats),
        ("sweep_levels(net, 5), all phases", lambda: sub.sweep_levels(net, 5), repeats),
    ]
    return _timed(cases)


def error_vs_samples(size=64, counts=(25, 100, 400, 1600), seed=0):
    """Relative standard error of m2(f_c) against the number of samples (triangular lattice)."""
    import time

    from ..sources.percolation import f_c_uniform, percolation_samples

    fc = f_c_uniform("triangular")
    t0 = time.perf_counter()
    m2, nb, _ = percolation_samples("triangular", size, max(counts), seed=seed, f_grid=np.array([fc]))
    per_sample = (time.perf_counter() - t0) / max(counts)
    v = m2[:, 0]
    rows = []
    for n in counts:
        x = v[:n]
        rel = x.std(ddof=1) / np.sqrt(n) / x.mean()
        rows.append({"samples": n, "N": int(nb[0]), "m2(f_c)": float(x.mean()), "rel_err": float(rel),
                     "rel_spread": float(x.std(ddof=1) / x.mean()), "1.6/sqrt(n)": 1.6 / np.sqrt(n),
                     "seconds": per_sample * n})
    return rows


def register(topics):
    p = topics.add_parser("sweep", help="sweep speed against one sort; m2 error against samples", description=__doc__)
    p.add_argument("--packing", metavar="FILE",
                   help="packings HDF5 file: bench its first packing's network (default: make one, ~10-60 s)")
    p.add_argument("--lattice", action="store_true", help="bench a triangular lattice (L = 90) instead of a packing")
    p.add_argument("--set", default=None, help="parameter set in --packing")
    p.add_argument("--repeats", type=int, default=7)
    p.add_argument("--error-size", type=int, default=64, help="lattice L of the error table")
    p.add_argument("--samples", type=int, nargs="+", default=[25, 100, 400, 1600])
    p.add_argument("--json", metavar="PATH", help="also write the results as JSON")
    p.set_defaults(run=run)


def run(args):
    from .. import _check

    _check.integer("repeats", args.repeats, minimum=1)
    for n in args.samples:
        _check.integer("samples", n, minimum=2)
    net, what = _network(args.packing, args.set, args.lattice)
    print(f"# speed: {what}, {net.n_contacts} bonds, {net.n_nodes} grains")
    rows = speed(net, args.repeats)
    columns = ["what", "ms", "x_argsort", "cpu_ms", "cpu_x_argsort", "cpu_min_ms", "cpu_min_x_argsort"]
    print_table(rows, columns)
    print("# phases of the five-level sweep (kernel rows are cumulative)")
    phase_rows = phases(net, args.repeats)
    print_table(phase_rows, columns)
    print(f"# error: m2 at f_c, triangular lattice L={args.error_size}")
    err = error_vs_samples(args.error_size, tuple(sorted(args.samples)))
    print_table(err, ["samples", "N", "m2(f_c)", "rel_err", "rel_spread", "1.6/sqrt(n)", "seconds"])
    if args.json:
        write_json(args.json, {"network": what, "n_bonds": net.n_contacts, "speed": rows, "phases": phase_rows,
                               "error": err})
    return 0
