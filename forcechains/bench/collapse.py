"""`forcechains bench collapse`: speed of the collapse quality, fit and bootstrap, and the error of
the fitted nu against the number of samples and of sizes.

Units: f in units of the mean force; N in bonds; times in seconds. The synthetic tables of this
module follow an exact scaling form (see `synthetic_table`), so the error of a fit is measured
against a known truth; percolation tables (`--percolation`) test the physics case.
"""
from __future__ import annotations

import time

import numpy as np

from .. import _check
from ..errors import InvalidInputError
from ..records import M2Table
from . import median_time, print_table, write_json


def scaling_function(x):
    """The synthetic master curve M(x) = (1 + tanh(x) / 2) / (1 + x^2): peaked and asymmetric."""
    return (1.0 + 0.5 * np.tanh(x)) / (1.0 + x * x)


def synthetic_table(phi=0.9, nu=1.4, f_c=1.3, sizes=(1000, 2000, 4000, 8000, 16000), samples=200, f=None,
                    rng=0, spread=1.0, shift=1.0, amp_x=1.0, amp_y=1.0, set_name="synthetic", omega=None,
                    correction=0.0, shift_correction=0.0) -> M2Table:
    """An M2Table that scales exactly: mean m2 = N^phi M~(amp_x x) / amp_y, x = (f - f_c) N^{1/(2 nu)}.

    omega, correction, shift_correction : a correction to scaling of known form (docs/collapse.md),
    m2 = N^phi M(amp_x x + d N^{-omega/2}) (1 + c N^{-omega/2}) / amp_y with c = correction and
    d = shift_correction; None: none.

    Each sample j has its own pseudo-critical point and amplitude, as in percolation:
    m2_j(f) = N^phi g_j M(amp_x x - delta_j) / amp_y with delta_j ~ normal(0, shift) and
    g_j ~ lognormal of mean 1 and log-spread `spread` (sample-to-sample relative spread ~ 1.3 at
    spread 1, like percolation's 1.6). The mean over samples is then N^phi times M smoothed
    by a Gaussian, still an exact scaling form, with noise correlated along f as in real sweeps.
    samples=0 gives the noiseless table N^phi M(amp_x x) / amp_y with 1 % errors and no samples.

    Returns an M2Table with samples and groups (one group per sample, same ids at every size).
    """
    rng = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
    samples = _check.integer("samples", samples, minimum=0)
    f = np.linspace(f_c - 1.0, f_c + 1.0, 201) if f is None else np.asarray(f, dtype=np.float64)
    a = 0.5 / nu
    sizes = np.asarray(sizes, dtype=np.float64)
    small = (lambda n: 0.0) if omega is None else (lambda n: n ** (-0.5 * omega))  # noqa: E731
    if samples == 0:
        m2 = np.array([n ** phi * scaling_function(amp_x * (f - f_c) * n ** a + shift_correction * small(n))
                       * (1 + correction * small(n)) / amp_y for n in sizes])
        return M2Table(f=f, sizes=sizes, m2=m2, m2_err=0.01 * m2, set_name=set_name)
    per_size = []
    for n in sizes:
        delta = shift * rng.standard_normal(samples)
        g = rng.lognormal(-0.5 * spread * spread, spread, samples)
        x = amp_x * (f[None, :] - f_c) * n ** a + shift_correction * small(n) - delta[:, None]
        per_size.append(n ** phi * g[:, None] * scaling_function(x) * (1 + correction * small(n)) / amp_y)
    m2 = np.array([s.mean(axis=0) for s in per_size])
    err = np.array([s.std(axis=0, ddof=1) / np.sqrt(samples) for s in per_size])
    groups = tuple(np.arange(samples) for _ in sizes)
    return M2Table(f=f, sizes=sizes, m2=m2, m2_err=err, samples=tuple(per_size), groups=groups, set_name=set_name)


def register(topics):
    p = topics.add_parser("collapse", help="collapse quality, fit and bootstrap: speed and error of nu",
                          description=__doc__)
    p.add_argument("--repeats", type=int, default=5, help="repeats per timing (median)")
    p.add_argument("--replicas", type=int, default=6, help="independent synthetic tables per error row")
    p.add_argument("--bootstrap", type=int, default=200, help="bootstrap refits to time")
    p.add_argument("--percolation", metavar="TABLE", help="also fit this percolation CSV/HDF5 table")
    p.add_argument("--json", metavar="PATH", help="write the tables as JSON")
    p.add_argument("--coverage", type=int, default=0, metavar="K",
                   help="also analyse K independent percolation ensembles and report how often the total "
                        "errors cover the exact phi, nu, f_c")
    p.add_argument("--lattice", default="triangular", choices=("triangular", "square"), help="lattice of --coverage")
    p.add_argument("--sizes", type=int, nargs="+", default=(16, 32, 64), metavar="L", help="sizes of --coverage")
    p.add_argument("--samples", type=int, default=400, help="samples per size of --coverage")
    p.add_argument("--coverage-table", metavar="TABLE",
                   help="also cut this percolation table (HDF5 with samples) into --parts disjoint ensembles and "
                        "report how often their total errors cover the exact values")
    p.add_argument("--parts", type=int, default=10, help="ensembles of --coverage-table")
    p.add_argument("--skip-errors", action="store_true", help="skip the synthetic error table (slow)")
    p.set_defaults(run=run)


def _speed(repeats, bootstrap):
    from ..scaling import fit_collapse, quality

    table = synthetic_table(sizes=(1000, 2000, 4000, 8000, 16000), f=np.linspace(0.3, 2.3, 200), rng=1)
    quality(table, 0.9, 1.4, 1.3)
    fit_collapse(table, height=0.5, systematics=False, bootstrap=2)
    base, _ = median_time(lambda: np.sort(table.m2.ravel()), repeats=max(repeats, 20))
    t_s, _ = median_time(lambda: quality(table, 0.9, 1.4, 1.3), repeats=max(repeats, 50))
    t_fit_h, fit = median_time(lambda: fit_collapse(table, height=0.5, systematics=False), repeats=repeats)
    t_fit_x, _ = median_time(lambda: fit_collapse(table, systematics=False), repeats=repeats)
    t0 = time.perf_counter()
    boot = fit_collapse(table, systematics=False, bootstrap=bootstrap, rng=2)
    t_boot = time.perf_counter() - t0  # the central fit and its refits (a difference of two timings can go negative)
    return [
        dict(what="sort of m2 (baseline)", seconds=base, ratio=1.0, note="np.sort of 5 x 200"),
        dict(what="one S evaluation, 5 sizes x 200", seconds=t_s, ratio=t_s / base, note="target <= 1e-3 s"),
        dict(what="one fit, height window", seconds=t_fit_h, ratio=t_fit_h / base,
             note=f"nu={fit.nu:.3f} target <= 1 s"),
        dict(what="one fit, |x| <= 2 window (default)", seconds=t_fit_x, ratio=t_fit_x / base, note="target <= 1 s"),
        dict(what=f"one fit + {bootstrap} bootstrap refits, |x| window", seconds=t_boot, ratio=t_boot / base,
             note=f"nu_err={boot.nu_err:.3f} target <= 30 s"),
    ]


def _analysis_speed(bootstrap):
    """The whole analysis (forcechains.fss: collapse, estimators, drift) of 5 sizes x 401 x 100 samples."""
    from ..fss import analyse
    from ..sources.percolation import percolation_table

    table = percolation_table("triangular", (16, 24, 32, 48, 64), 100, seed=11)
    base, _ = median_time(lambda: np.sort(table.m2.ravel()), repeats=20)
    t0 = time.perf_counter()
    a = analyse(table, bootstrap=bootstrap, rng=0)
    t = time.perf_counter() - t0
    return dict(what=f"full analysis, 5 sizes x 401 x 100 samples, {bootstrap} replicas", seconds=t, ratio=t / base,
                note=f"nu={a.nu:.3f}+-{a.total('nu'):.3f} target <= 60 s")


def _exact(lattice):
    from ..sources.percolation import f_c_uniform

    return dict(phi=43 / 48, nu=4 / 3, fc=f_c_uniform(lattice))


def _pulls(tables, exact, bootstrap, progress, seeds):
    """Analyse each table; rows of estimates and pulls (estimate - exact) / total error, and the summary."""
    from ..fss import analyse

    rows = []
    for k, (table, seed) in enumerate(zip(tables, seeds)):
        a = analyse(table() if callable(table) else table, bootstrap=bootstrap, rng=k)
        row = dict(seed=seed, converged=a.converged)
        for q in ("phi", "nu", "fc"):
            row[q] = getattr(a, q)
            row[f"{q}_total_err"] = a.total(q)
            row[f"{q}_pull"] = (getattr(a, q) - exact[q]) / a.total(q)
        rows.append(row)
        if progress is not None:
            progress(k, row)
    count = len(rows)
    summary = []
    for q in ("phi", "nu", "fc"):
        pulls = np.abs([r[f"{q}_pull"] for r in rows])
        summary.append(dict(quantity=q, exact=exact[q], mean=float(np.mean([r[q] for r in rows])),
                            scatter=float(np.std([r[q] for r in rows], ddof=1)) if count > 1 else None,
                            median_total_err=float(np.median([r[f"{q}_total_err"] for r in rows])),
                            within_1sigma=float(np.mean(pulls <= 1)), within_2sigma=float(np.mean(pulls <= 2))))
    return rows, summary


def coverage(count, lattice="triangular", sizes=(16, 32, 64), samples=400, bootstrap=100, progress=None):
    """Analyse `count` independent percolation ensembles; per quantity the pulls (estimate - exact) / total error.

    Returns a list of dict rows (seed, phi, nu, fc, their total errors, converged) and a summary
    of the fraction within 1 and 2 total sigma (expected about 68 and 95 %).
    """
    from ..sources.percolation import percolation_table

    tables = [lambda k=k: percolation_table(lattice, sizes, samples, seed=1000 + k) for k in range(count)]
    return _pulls(tables, _exact(lattice), bootstrap, progress, [1000 + k for k in range(count)])


def coverage_of_table(table, parts, bootstrap=100, progress=None):
    """As coverage, on `parts` disjoint ensembles cut from one percolation table (fss.split_units);
    the lattice is read from the set name 'percolation_<lattice>'."""
    from ..fss import split_units
    from ..sources.percolation import LATTICES

    lattice = table.set_name.removeprefix("percolation_")
    if lattice not in LATTICES:
        raise InvalidInputError(f"--coverage-table: expected a percolation table (set percolation_<lattice>), "
                                f"got set {table.set_name!r}")
    return _pulls(split_units(table, parts), _exact(lattice), bootstrap, progress, list(range(parts)))


def _errors(replicas):
    """Fitted nu against the number of samples and of sizes, on synthetic tables (truth nu = 1.4)."""
    from ..scaling import fit_collapse

    rows = []
    all_sizes = (500, 1000, 2000, 4000, 8000, 16000)
    for samples in (100, 400, 1600):
        for n_sizes in (3, 4, 6):
            sizes = all_sizes[-n_sizes:]
            nus, errs, times, failed = [], [], [], 0
            for r in range(replicas):
                table = synthetic_table(sizes=sizes, samples=samples, rng=1000 * samples + 10 * n_sizes + r,
                                        f=np.linspace(0.3, 2.3, 401))
                t0 = time.perf_counter()
                try:
                    fit = fit_collapse(table, systematics=False, bootstrap=40, rng=r)
                except InvalidInputError:
                    failed += 1
                    continue
                times.append(time.perf_counter() - t0)
                nus.append(fit.nu)
                errs.append(fit.nu_err)
            nus = np.array(nus)
            ok = nus.size >= 2
            rows.append(dict(samples=samples, sizes=n_sizes, failed=failed,
                             nu_mean=float(nus.mean()) if ok else None,
                             nu_scatter=float(nus.std(ddof=1)) if ok else None,
                             nu_err_reported=float(np.median(errs)) if ok else None,
                             bias=float(nus.mean() - 1.4) if ok else None,
                             seconds_per_fit=float(np.median(times)) if ok else None))
    return rows


def _percolation(path):
    from ..scaling import fit_collapse

    table = _read_tables(path)[0]
    rows = []
    for drop in range(0, table.sizes.shape[0] - 1):
        for window in (dict(x_max=1.0), dict(x_max=1.5), dict(x_max=2.0), dict(x_max=3.0), dict(height=0.5)):
            t0 = time.perf_counter()
            fit = fit_collapse(table, drop_smallest=drop, systematics=False, bootstrap=50, rng=0, **window)
            name = f"|x|<={window['x_max']:g}" if "x_max" in window else f"m2>={window['height']:g}peak"
            rows.append(dict(smallest_N=float(fit.sizes[0]), sizes=int(fit.sizes.shape[0]), window=name,
                             phi=fit.phi, phi_err=fit.phi_err, nu=fit.nu, nu_err=fit.nu_err, fc=fit.f_c,
                             fc_err=fit.f_c_err, S=fit.quality, seconds=time.perf_counter() - t0))
    return rows


def _read_tables(path):
    """The M2Tables of a table file (forcechains.io.sweeps), refusing a file without any."""
    from ..io.sweeps import read_m2_tables

    tables = list(read_m2_tables(path))
    if not tables:
        raise InvalidInputError(f"--percolation: expected m2 tables in {path!r}, got none")
    return tables


def _subsample(table, n_units, drop):
    """The table restricted to the first n_units independent units of each size (sizes drop..)."""
    from ..fss import select_units, subset

    groups = table.groups if table.groups is not None else [np.arange(smp.shape[0]) for smp in table.samples]
    keep = [np.isin(g, np.unique(g)[:n_units]) for g in groups]
    return subset(select_units(table, keep), np.arange(drop, table.sizes.shape[0]))


def _percolation_samples(table):
    """Fitted nu and its error against the number of samples and of sizes, on a percolation table."""
    from ..scaling import fit_collapse

    rows = []
    most = min(np.unique(g).size for g in table.groups) if table.groups is not None else min(s.shape[0] for s in table.samples)
    counts = sorted({n for n in (most // 8, most // 4, most // 2, most) if n >= 20})
    for drop in range(0, table.sizes.shape[0] - 2):
        for n in counts:
            sub = _subsample(table, n, drop)
            t0 = time.perf_counter()
            try:
                fit = fit_collapse(sub, systematics=False, bootstrap=40, rng=0)
            except InvalidInputError as exc:
                rows.append(dict(samples=n, sizes=int(sub.sizes.shape[0]), smallest_N=float(sub.sizes[0]), note=str(exc)[:40]))
                continue
            rows.append(dict(samples=n, sizes=int(sub.sizes.shape[0]), smallest_N=float(sub.sizes[0]), phi=fit.phi,
                             phi_err=fit.phi_err, nu=fit.nu, nu_err=fit.nu_err, fc=fit.f_c, fc_err=fit.f_c_err,
                             seconds=time.perf_counter() - t0))
    return rows


def run(args):
    repeats = _check.integer("--repeats", args.repeats, minimum=1)
    replicas = _check.integer("--replicas", args.replicas, minimum=2)
    bootstrap = _check.integer("--bootstrap", args.bootstrap, minimum=2)
    speed = _speed(repeats, bootstrap) + [_analysis_speed(bootstrap)]
    print("speed (medians; ratio against the baseline measured in this process)")
    print_table(speed, ["what", "seconds", "ratio", "note"])
    payload = dict(speed=speed)
    if not args.skip_errors:
        errors = _errors(replicas)
        print(f"\nerror of nu against samples and sizes (synthetic, truth nu = 1.4, {replicas} replicas each)")
        print_table(errors, ["samples", "sizes", "failed", "nu_mean", "bias", "nu_scatter", "nu_err_reported", "seconds_per_fit"])
        payload["errors"] = errors
    progress = lambda k, r: print(f"  ensemble {k}: phi {r['phi']:.4f}+-{r['phi_total_err']:.4f} "  # noqa: E731
                                  f"nu {r['nu']:.4f}+-{r['nu_total_err']:.4f} fc {r['fc']:.4f}+-{r['fc_total_err']:.4f}",
                                  flush=True)
    columns = ["quantity", "exact", "mean", "scatter", "median_total_err", "within_1sigma", "within_2sigma"]
    if args.coverage:
        count = _check.integer("--coverage", args.coverage, minimum=2)
        rows, summary = coverage(count, args.lattice, tuple(args.sizes), _check.integer("--samples", args.samples, minimum=10),
                                 progress=progress)
        print(f"\ncoverage of the total errors: {count} {args.lattice} ensembles, L = {list(args.sizes)}, "
              f"{args.samples} samples (expected 0.68 / 0.95)")
        print_table(summary, columns)
        payload["coverage"] = dict(rows=rows, summary=summary)
    if args.coverage_table:
        table = _read_tables(args.coverage_table)[0]
        parts = _check.integer("--parts", args.parts, minimum=2)
        rows, summary = coverage_of_table(table, parts, progress=progress)
        print(f"\ncoverage of the total errors: {parts} disjoint ensembles of {args.coverage_table} "
              f"(N = {table.sizes.astype(int).tolist()}; expected 0.68 / 0.95)")
        print_table(summary, columns)
        payload["coverage_table"] = dict(path=args.coverage_table, parts=parts, rows=rows, summary=summary)
    if args.percolation:
        perc = _percolation(args.percolation)
        print("\npercolation table: estimates against the window and the smallest size used")
        print_table(perc, ["smallest_N", "sizes", "window", "phi", "phi_err", "nu", "nu_err", "fc", "fc_err", "S", "seconds"])
        payload["percolation"] = perc
        table = _read_tables(args.percolation)[0]
        if table.samples is not None:
            sub = _percolation_samples(table)
            print("\npercolation table: nu and its error against samples and sizes (|x| <= 2, 40 refits)")
            print_table(sub, ["samples", "sizes", "smallest_N", "phi", "phi_err", "nu", "nu_err", "fc", "fc_err", "seconds", "note"])
            payload["percolation_samples"] = sub
    if args.json:
        write_json(args.json, payload)
    return 0
