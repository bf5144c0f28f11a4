"""`forcechains correlations INPUT`: the decay exponent a of bond-force correlations, C(r) ~ r^(-a).

INPUT is a packings HDF5 file (`forcechains pack` or an ensemble job; --set picks one packing
set), a CSV with header x,y,force of bond midpoints (optional `sample` column; --box L: periodic
square cell of side L, else open in the bounding box; --diameter: the mean grain diameter in the
CSV's units), or snooker:N, the flat ensemble on an n-row rack sampled here (--chains,
--samples, --thin, --burn-in; blocks inside the rack only).

Scales are in mean grain diameters. Estimators: 'sk' (structure factor of F/<F> - 1 on the
cell's wavevectors, S ~ k^(a-2), r = 2 pi/k; the default on periodic cells) and 'block'
(variance of the mean bond force over square blocks of side l, V ~ l^(-a), fitted with the exact
torus sum; the default on open samples and the cross-check on periodic ones). a < 2 means
long-range correlations; Weinrib-Halperin: they change nu (to 2/a) only if a < 3/2. Errors: a
jackknife over independent samples (chains for snooker) plus the fit-range sensitivity.
--shuffle permutes the forces among the bonds of every sample first (the short-range control).
"""
from __future__ import annotations

import json
import math

from ..errors import InvalidInputError


def _read(args):
    from .. import correlations as C

    src = args.input
    if src.startswith("snooker:"):
        text = src.split(":", 1)[1]
        try:
            rows = int(text)
        except ValueError:
            raise InvalidInputError(f"input: expected snooker:N with an integer number of rows N, got {src!r}") from None
        if args.box is not None:
            raise InvalidInputError(f"box: expected no --box for a snooker rack (an open triangle), got {args.box:g}")
        return C.snooker_fields(rows, args.chains, args.samples, args.thin, args.burn_in, args.seed)
    import os

    if not os.path.isfile(src):
        raise InvalidInputError(f"input: expected an existing HDF5 or CSV file (or snooker:N), got {src!r}")
    if C.is_hdf5(src):
        if args.box is not None:
            raise InvalidInputError(f"box: expected no --box for an HDF5 file (its cell is stored), got {args.box:g}")
        return C.read_hdf5_fields(src, args.set), None
    return C.read_csv_fields(src, box=args.box, diameter=args.diameter), None


def _check_args(args):
    for name in ("r_min", "r_max", "diameter", "box"):
        v = getattr(args, name)
        if v is not None and not (math.isfinite(v) and v > 0):
            raise InvalidInputError(f"{name.replace('_', '-')}: expected a finite number > 0, got {v:g}")
    for name in ("chains", "samples", "thin"):
        if getattr(args, name) < 1:
            raise InvalidInputError(f"{name}: expected an integer >= 1, got {getattr(args, name)}")
    for name in ("burn_in", "seed"):
        if getattr(args, name) < 0:
            raise InvalidInputError(f"{name.replace('_', '-')}: expected an integer >= 0, got {getattr(args, name)}")


def run(args):
    import numpy as np

    from .. import correlations as C

    _check_args(args)
    fields, groups = _read(args)
    if args.shuffle:
        rng = np.random.default_rng(np.random.SeedSequence(args.seed, spawn_key=(7,)))
        fields = [C.shuffled(f, rng) for f in fields]
    periodic = fields[0].periodic
    method = args.method or C.default_method(periodic)
    if method == "sk" and not periodic:
        raise InvalidInputError("method: expected 'block' for an open sample, got 'sk' (the structure factor needs a periodic cell)")
    fit = C.decay_exponent(fields, method=method, r_min=args.r_min, r_max=args.r_max, shuffled_control=args.shuffle,
                           groups=groups)
    out = fit.to_dict()
    if periodic and not args.no_cross_check:
        other = "block" if method == "sk" else "sk"
        try:
            cross = C.decay_exponent(fields, method=other, r_min=args.r_min, r_max=args.r_max, groups=groups)
            out["cross_check"] = {"method": other, "a": cross.a, "a_err": C._plain(cross.a_err), "r_min": cross.r_min,
                                  "r_max": cross.r_max, "kind": cross.kind}
        except InvalidInputError as exc:
            out["cross_check"] = {"method": other, "error": str(exc)}
    out["input"] = args.input
    if args.json:
        print(json.dumps(out, sort_keys=True))
        return 0
    print(_summary(out))
    return 0


def _summary(d):
    unit = "l" if d["method"] == "block" else "r = 2 pi/k"
    err = "nan" if d["a_err"] is None else f"{d['a_err']:.3f}"
    stat = "nan" if d["a_stat"] is None else f"{d['a_stat']:.3f}"
    sys_ = "nan" if d["a_sys"] is None else f"{d['a_sys']:.3f}"
    lines = [
        f"# {d['input']}: {d['n_samples']} independent samples, {d['n_bonds']:.0f} bonds each, "
        f"{'periodic cell' if d['periodic'] else 'open region'} {d['box'][0]:.1f} x {d['box'][1]:.1f} diameters"
        + (" (forces shuffled: control)" if d["shuffled"] else ""),
        f"# method {d['method']}, fit over {unit} in [{d['r_min']:.2f}, {d['r_max']:.2f}] mean grain diameters",
    ]
    if d["method"] == "block":
        lines.append("#        l    blocks           var       var_err         model")
        for r in d["scales"]:
            lines.append(f"  {r['l']:8.2f}  {r['n_blocks']:8.1f}  {r['var']:12.5g}  {_g(r['var_err'])}  {r['model']:12.5g}")
    else:
        lines.append("#        r         k  modes             S         S_err         model")
        for r in d["scales"]:
            lines.append(f"  {r['r']:8.2f}  {r['k']:8.4f}  {r['n_modes']:5d}  {r['S']:12.5g}  {_g(r['S_err'])}  {r['model']:12.5g}")
    lines.append(f"a = {d['a']:.3f} +- {err} (stat {stat}, fit range {sys_})")
    if "cross_check" in d:
        c = d["cross_check"]
        if "error" in c:
            lines.append(f"cross-check {c['method']}: {c['error']}")
        else:
            ce = "nan" if c["a_err"] is None else f"{c['a_err']:.3f}"
            lines.append(f"cross-check {c['method']}: a = {c['a']:.3f} +- {ce} over [{c['r_min']:.2f}, {c['r_max']:.2f}]")
    lines.append(d["verdict"])
    return "\n".join(lines)


def _g(v):
    return f"{'nan':>12}" if v is None else f"{v:12.5g}"


def register(sub):
    p = sub.add_parser("correlations", help="decay exponent a of bond-force correlations (Weinrib-Halperin)",
                       description=__doc__)
    p.add_argument("input", metavar="INPUT", help="packings HDF5, CSV x,y,force[,sample], or snooker:N")
    p.add_argument("--method", choices=("sk", "block"), default=None,
                   help="estimator (default: sk on periodic cells, block on open samples)")
    p.add_argument("--r-min", type=float, default=None, metavar="R",
                   help="smallest fitted scale, mean grain diameters (default 3)")
    p.add_argument("--r-max", type=float, default=None, metavar="R",
                   help="largest fitted scale, diameters (default: cell/2 for block, cell for sk, region/2 open)")
    p.add_argument("--box", type=float, default=None, metavar="L",
                   help="CSV only: periodic square cell of side L (CSV units); without it the sample is open")
    p.add_argument("--diameter", type=float, default=1.0, metavar="D",
                   help="CSV only: mean grain diameter in the CSV's length units (default 1)")
    p.add_argument("--set", default=None, help="HDF5 only: the packing set (needed when the file holds several)")
    p.add_argument("--shuffle", action="store_true", help="permute the forces among the bonds first (control)")
    p.add_argument("--seed", type=int, default=0, help="seed of --shuffle and of snooker chains (default 0)")
    p.add_argument("--chains", type=int, default=8, help="snooker: independent chains (default 8)")
    p.add_argument("--samples", type=int, default=4, help="snooker: samples per chain (default 4)")
    p.add_argument("--thin", type=int, default=50, help="snooker: sweeps between samples (default 50)")
    p.add_argument("--burn-in", type=int, default=2000, help="snooker: sweeps before the first sample (default 2000)")
    p.add_argument("--no-cross-check", action="store_true", help="skip the other estimator on periodic cells")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(run=run)
