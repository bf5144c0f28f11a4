"""The exact control: bond percolation on the periodic triangular lattice through
`forcechains percolation` -> `forcechains collapse` gives the exact 2D exponents.

Exact values: phi = gamma / (2 nu) = (43/18) / (8/3) = 43/48 = 0.8958 and nu = 4/3 (den Nijs
1979; Nienhuis 1982), p_c = 2 sin(pi/18) = 0.347296 (Sykes & Essam 1964), so with U(0,1) forces
f_c = 2 (1 - p_c) = 1.3054 in units of the mean force.

`forcechains collapse` runs the full analysis (docs/fss.md): the collapse, the spanning and peak
estimators and their size drift, combined. The default-suite control uses L = 32, 64, 128, the
slow test L = 64, 128, 256.
"""
import json
import math

import pytest

from forcechains.cli import main

PHI = 43 / 48
NU = 4 / 3
P_C = 2 * math.sin(math.pi / 18)


def _control(tmp_path, capsys, sizes, samples, extra=()):
    out = str(tmp_path / "perc.h5")
    argv = ["percolation", "--lattice", "triangular", "--sizes", *map(str, sizes), "--samples", str(samples),
            "--grid", "0.9", "1.7", "321", "--out", out]
    assert main(argv) == 0
    capsys.readouterr()
    assert main(["collapse", out, "--json", "--bootstrap", "40", "--compare", "4/3", "1.6", *extra]) == 0
    return json.loads(capsys.readouterr().out)


def _check(fit, phi_tol):
    """The combined estimate (forcechains.fss) is near the exact values, and its total error covers them."""
    pc = 1 - fit["fc"] / 2
    report = (f"phi={fit['phi']:.4f}+-{fit['phi_total_err']:.4f} nu={fit['nu']:.3f}+-{fit['nu_total_err']:.3f} "
              f"p_c={pc:.4f}+-{fit['fc_total_err'] / 2:.4f} converged={fit['converged']} {fit['diagnostics']}")
    print(report)
    assert fit["phi_total_err"] == pytest.approx(math.hypot(fit["phi_err"], fit["phi_sys"]))
    assert abs(fit["nu"] - NU) <= 0.1, report
    assert abs(pc - P_C) <= 0.002, report
    assert abs(fit["phi"] - PHI) <= phi_tol, report
    # the truth lies within twice the reported total (statistical + systematic) error
    for q, exact in (("phi", PHI), ("nu", NU), ("fc", 2 * (1 - P_C))):
        assert abs(fit[q] - exact) <= 2 * fit[f"{q}_total_err"], report
    # the estimators that need per-sample spanning data ran
    ran = {(e["name"], e["quantity"]) for e in fit["estimators"] if e["available"]}
    assert {("span_width", "nu"), ("span_crossing", "fc"), ("peak_height", "phi"), ("collapse", "nu")} <= ran, ran
    # the estimate lies nearer 4/3 than 1.6, in total sigma (at these sizes the two are not
    # told apart by a full sigma in every ensemble: docs/verdict.md, exact controls)
    sig = {round(c["reference"], 3): c["sigma"] for c in fit["compare"]}
    assert sig[1.6] > sig[1.333], sig


@pytest.mark.timeout(300)
def test_triangular_percolation_exponents(tmp_path, capsys):
    fit = _control(tmp_path, capsys, (32, 64, 128), 1000)
    _check(fit, phi_tol=0.02)


@pytest.mark.slow
@pytest.mark.timeout(3600)
def test_triangular_percolation_exponents_large(tmp_path, capsys):
    fit = _control(tmp_path, capsys, (64, 128, 256), 1000)
    _check(fit, phi_tol=0.02)
