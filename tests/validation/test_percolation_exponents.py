"""The exact control: bond percolation on the periodic triangular lattice through
`forcechains percolation` -> `forcechains collapse` gives the exact 2D exponents.

Exact values: phi = gamma / (2 nu) = (43/18) / (8/3) = 43/48 = 0.8958 and nu = 4/3 (den Nijs
1979; Nienhuis 1982), p_c = 2 sin(pi/18) = 0.347296 (Sykes & Essam 1964), so with U(0,1) forces
f_c = 2 (1 - p_c) = 1.3054 in units of the mean force.

Sizes and window follow the evidence in docs/collapse.md: L = 16 biases nu by about +0.1 (the
known naive-collapse bias), so the default-suite control uses L = 32, 64, 128; at these sizes phi
is still biased by about +0.015 (0.895-0.899 with L = 48 ... 256), which the reported systematic
error (dropping the smallest size) covers. The slow test uses L = 64, 128, 256.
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
    assert main(["collapse", out, "--json", "--bootstrap", "40", *extra]) == 0
    return json.loads(capsys.readouterr().out)


def _check(fit, phi_tol):
    pc = 1 - fit["fc"] / 2
    pc_err = fit["fc_err"] / 2
    report = (f"phi={fit['phi']:.4f}+-{fit['phi_err']:.4f}+-{fit['phi_sys']:.4f} nu={fit['nu']:.3f}+-{fit['nu_err']:.3f}"
              f"+-{fit['nu_sys']:.3f} p_c={pc:.4f}+-{pc_err:.4f} S={fit['quality']:.2f}")
    print(report)
    assert abs(fit["nu"] - NU) <= 0.1, report
    assert abs(pc - P_C) <= 0.01, report
    assert abs(pc - P_C) <= 3 * math.hypot(pc_err, fit["fc_sys"] / 2) + 1e-3, report
    assert abs(fit["phi"] - PHI) <= phi_tol, report
    # the truth lies within the reported total (statistical + systematic) error
    assert abs(fit["phi"] - PHI) <= 2 * math.hypot(fit["phi_err"], fit["phi_sys"]), report
    assert abs(fit["nu"] - NU) <= 2 * math.hypot(fit["nu_err"], fit["nu_sys"]), report


@pytest.mark.timeout(300)
def test_triangular_percolation_exponents(tmp_path, capsys):
    fit = _control(tmp_path, capsys, (32, 64, 128), 1000)
    _check(fit, phi_tol=0.02)


@pytest.mark.slow
@pytest.mark.timeout(3600)
def test_triangular_percolation_exponents_large(tmp_path, capsys):
    fit = _control(tmp_path, capsys, (64, 128, 256), 1000)
    _check(fit, phi_tol=0.02)
