"""`forcechains collapse TABLE`: phi, nu, f_c of m2(f, N) = N^phi M((f - f_c) N^{1/(2 nu)}).

A single set gets the full finite-size-scaling analysis (forcechains.fss): the collapse and the
estimators read from the samples (spanning-threshold width, shift and crossing, spanning-probability
slope, m2 peak height and position), each with its size drift, combined into one estimate with a
total (statistical + systematic) error and a `converged` verdict. `--collapse-only` gives the
collapse alone. Several sets are fitted to one universal function (fss.analyse_universal: each
set's own full analysis, their exponents combined with a consistency test, and the joint
collapse of their collapse families for the scaling function and per-set f_c and amplitudes).

TABLE is a CSV with header N,f,m2,m2_err (one row per size and threshold; optional `set` column:
several sets are fitted to one universal function) or an HDF5 file written by `forcechains sweep`
or `forcechains percolation`. f is in units of the mean force, N in bonds. Statistical errors come
from a bootstrap over the table's samples (HDF5) or, for CSV tables that carry no samples, from a
parametric bootstrap m2 ~ normal(m2, m2_err); systematic errors (window, sizes) are reported
under their own keys.
"""
from __future__ import annotations

import json

from .. import fss, scaling
from ..errors import InvalidInputError

def read_tables(path):
    """The M2Tables of a CSV or HDF5 table file, one per parameter set (forcechains.io.sweeps)."""
    from ..io.sweeps import read_m2_tables

    tables = list(read_m2_tables(path))
    if not tables:
        raise InvalidInputError(f"TABLE: expected m2 tables in {path!r}, got none")
    return tables


def register(sub):
    p = sub.add_parser("collapse", help="finite-size-scaling collapse of m2 tables", description=__doc__)
    p.add_argument("table", metavar="TABLE", help="CSV (N,f,m2,m2_err[,set]) or HDF5 table file")
    win = p.add_mutually_exclusive_group()
    win.add_argument("--window", type=float, metavar="X",
                     help=f"fit window |x| <= X in the scaling variable (default {scaling.DEFAULT_X_MAX:g})")
    win.add_argument("--height", type=float, metavar="H",
                     help="fit window m2 >= H * peak of each size instead (e.g. 0.5), fixed points")
    p.add_argument("--bootstrap", type=int, default=100, metavar="K", help="bootstrap refits (default 100)")
    p.add_argument("--drop-smallest", type=int, default=0, metavar="D", help="leave out the D smallest sizes")
    p.add_argument("--omega", type=float, metavar="W",
                   help="fit a correction to scaling m2 = N^phi M(x) (1 + c N^(-W/2)) with free c (single set)")
    p.add_argument("--seed", type=int, default=0, help="bootstrap seed (default 0)")
    p.add_argument("--no-systematics", action="store_true", help="skip the window and size refits (--collapse-only)")
    p.add_argument("--collapse-only", action="store_true", help="fit the collapse alone (no estimators, no drift)")
    p.add_argument("--compare", nargs="+", metavar="NU", default=(),
                   help="reference values of nu, e.g. 4/3 1.6: print the distance in total sigma")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(run=run)


def run(args):
    tables = read_tables(args.table)
    window = dict(x_max=scaling.DEFAULT_X_MAX if args.window is None else args.window, height=args.height)
    common = dict(drop_smallest=args.drop_smallest, bootstrap=args.bootstrap, rng=args.seed, **window)
    if len(tables) == 1 and not args.collapse_only and args.omega is None:
        if args.drop_smallest:
            tables = [fss.subset(tables[0], range(args.drop_smallest, tables[0].sizes.shape[0]))]
        out = fss.analyse(tables[0], bootstrap=args.bootstrap, rng=args.seed, compare=args.compare, **window).to_dict()
        if args.json:
            print(json.dumps(out, sort_keys=True))
        else:
            print(_analysis_summary(out))
        return 0
    if len(tables) > 1 and not args.collapse_only and args.omega is None:
        if args.drop_smallest:
            tables = [fss.subset(t, range(args.drop_smallest, t.sizes.shape[0])) for t in tables]
        out = fss.analyse_universal(tables, bootstrap=args.bootstrap, rng=args.seed, compare=args.compare,
                                    **window).to_dict()
        if args.json:
            print(json.dumps(out, sort_keys=True))
            return 0
        print("\n".join([_universal_verdict(out)] + [f"note: {m}" for m in out["notes"]]))
        return 0
    if args.compare:
        raise InvalidInputError("compare: expected the full analysis (without --collapse-only or --omega), got one of them")
    if len(tables) == 1:
        fit = scaling.fit_collapse(tables[0], systematics=not args.no_systematics, omega=args.omega, **common)
        out = fit.to_dict()
    else:
        if args.omega is not None:
            raise InvalidInputError(f"omega: expected a single-set table for the correction to scaling, got {len(tables)} sets")
        fit = scaling.fit_universal(tables, **common)
        out = fit.to_dict()
    # The collapse alone fits every size of a set to one scaling function: say so when they differ in shape.
    mixed = [t.set_name for t in tables if len(t.families()) > 1]
    out["notes"] = [f"sets {', '.join(mixed)} mix shape families (aspect, boundary), which the collapse alone fits as "
                    "one; the full analysis (without --collapse-only) keeps them apart"] if mixed else []
    if args.json:
        print(json.dumps(out, sort_keys=True))
        return 0
    print("\n".join([_summary(out, len(tables))] + [f"note: {m}" for m in out["notes"]]))
    return 0


def _pm(d, key):
    v, e = d.get(key), d.get(f"{key}_err")
    s = "nan" if v is None else f"{v:.4f}"
    if e is not None:
        s += f" +- {e:.4f} (stat)"
    if d.get(f"{key}_sys") is not None:
        s += f" +- {d[f'{key}_sys']:.4f} (sys)"
    return s


def _summary(d, n_sets):
    win = f"|x| <= {d['window']:g}" if d["window_kind"] == "x" else f"m2 >= {d['window']:g} * peak"
    lines = [f"window {win}; statistical errors: {d['error_kind']} bootstrap ({d['n_bootstrap']} refits)"]
    if "parametric" in d["error_kind"]:
        lines.append("note: the parametric bootstrap (table without samples) treats thresholds as independent; on "
                     "sweep tables its errors came out 2-4x too small: use the HDF5 table for honest errors")
    lines += [f"phi = {_pm(d, 'phi')}", f"nu  = {_pm(d, 'nu')}"]
    if n_sets == 1:
        lines.append(f"f_c = {_pm(d, 'fc')}")
        lines.append(f"S = {d['quality']:.3f} over {d['n_points']} points, sizes {d['sizes']}")
        if d.get("omega") is not None:
            lines.append(f"correction 1 + c N^(-{d['omega']:g}/2): c = {_pm(d, 'correction')}")
    else:
        lines.append(f"S = {d['quality']:.3f} over {d['n_points']} points; reference set {d['reference']}")
        for s in d["sets"]:
            lines.append(f"  {s['set']}: f_c = {_pm(s, 'fc')}, A = {_pm(s, 'A')}, B = {_pm(s, 'B')}")
    return "\n".join(lines)


def _universal_verdict(d):
    lines = ["the sets' own estimates (total errors) and their combination:"]
    lines += [f"  {s['set']}: phi {_f(s.get('phi_own'))} +- {_f(s.get('phi_own_total_err'))}, nu {_f(s.get('nu_own'))} "
              f"+- {_f(s.get('nu_own_total_err'))}, f_c {_f(s.get('fc_own'))} ({'converged' if s.get('converged') else 'not converged'})"
              for s in d["sets"]]
    lines.append(f"  combined: phi {_f(d['phi'])} +- {_f(d['phi_total_err'])}, nu {_f(d['nu'])} +- {_f(d['nu_total_err'])}")
    win = f"|x| <= {d['window']:g}" if d["window_kind"] == "x" else f"m2 >= {d['window']:g} * peak"
    lines.append(f"joint collapse ({win}): phi {_f(d['collapse_phi'])}, nu {_f(d['collapse_nu'])}, S = {d['quality']:.3f} "
                 f"over {d['n_points']} points; reference set {d['reference']}")
    lines += [f"  {s['set']}: f_c = {_f(s['fc'])}, A = {_f(s['A'])}, B = {_f(s['B'])}" for s in d["sets"]]
    lines += [f"nu = {c['reference']:.4g} lies {c['sigma']:.1f} total sigma away" for c in d["compare"] if c.get("sigma") is not None]
    lines.append("converged" if d["converged"] else "NOT converged: " + "; ".join(d["diagnostics"]))
    return "\n".join(lines)


def _f(v, digits=4):
    return "   n/a" if v is None else f"{v:.{digits}f}"


def _analysis_summary(d):
    lines = [f"final estimate ({d['family']}; {d['n_bootstrap']} bootstrap replicas; total = stat (+) sys):"]
    for q, label in (("phi", "phi"), ("nu", "nu "), ("fc", "f_c")):
        lines.append(f"  {label} = {_f(d[q])} +- {_f(d[q + '_total_err'])}  (stat {_f(d[q + '_err'])}, sys {_f(d[q + '_sys'])})")
    lines.append("estimators:")
    for e in d["estimators"]:
        if e["available"]:
            n = e["sizes"]
            lines.append(f"  {e['name']:14s} {e['quantity']:3s} {_f(e['value'])} +- {_f(e['error'])} "
                         f"(stat {_f(e['stat'])}, sys {_f(e['sys'])}; N = {n[0]:g} ... {n[-1]:g})")
        else:
            lines.append(f"  {e['name']:14s} {e['quantity']:3s} not available: {e['reason']}")
    lines.append("collapse drift (sizes kept: phi, nu, f_c, S):")
    for r in d["drift"]:
        if r.get("error"):
            lines.append(f"  N {r['n_min']:g} ... {r['n_max']:g}: {r['error']}")
        else:
            lines.append(f"  N {r['n_min']:g} ... {r['n_max']:g}: {_f(r['phi'])} {_f(r['nu'])} {_f(r['fc'])} "
                         f"S = {_f(r['quality'], 2)}")
    for e in d["estimators"]:
        ex = [r for r in e["drift"] if r.get("form") == "extrapolated 1/L_min -> 0"]
        if e["name"] == "collapse" and ex and ex[0]["value"] is not None:
            lines.append(f"  extrapolated to 1/L_min -> 0: {e['quantity']} = {_f(ex[0]['value'])} +- {_f(ex[0]['stat'])}")
    for c in d["compare"]:
        lines.append(f"nu = {c['reference']:.4g}: {_f(c['sigma'], 1)} total sigma away")
    if d["converged"]:
        lines.append("converged: the estimators and the drift agree within their errors")
    else:
        lines.append("NOT CONVERGED:")
        lines += [f"  - {m}" for m in d["diagnostics"]]
    lines += [f"note: {m}" for m in d.get("notes", [])]
    return "\n".join(lines)
