"""Jamming of frictionless disks: the published scaling laws, reproduced by make_packing.

Sources: O'Hern, Silbert, Liu & Nagel, PRE 68, 011306 (2003): z - z_iso ~ (phi - phi_J)^(1/2)
and p ~ (phi - phi_J)^(a - 1) for a contact potential U ~ n^a, hence z - z_iso ~ p^(1/3) for
Hertz (a = 5/2) and p^(1/2) for harmonic (a = 2); phi_J ~ 0.84 for polydisperse disks.
Finite-size isostatic count (Goodrich, Liu & Nagel, PRL 109, 095704 (2012)): a rigid periodic
2D network of N' load-bearing grains needs N_c >= 2 (N' - 1) + 1 contacts, so the excess used
below is dz = z_no_rattlers - (4 - 2 / N'); with it the power law holds down to N' dz ~ 1.
"""
import numpy as np
import pytest

from forcechains.contacts import packing_stats
from forcechains.packing import make_packing


def _excess(law, n, pressures, seeds, d=0.2):
    """Mean dz and area fraction per pressure, and every packing's balance figures."""
    dz, phi, checks = [], [], []
    for p in pressures:
        rows = []
        for seed in range(seeds):
            pk = make_packing(n, p, d, law, seed)
            st = packing_stats(pk)
            live = n - st["n_rattlers"]
            rows.append((st["z_no_rattlers"] - (4.0 - 2.0 / live), st["area_fraction"]))
            checks.append(st)
        rows = np.array(rows)
        dz.append(rows[:, 0].mean())
        phi.append(rows[:, 1].mean())
    slope = np.polyfit(np.log(pressures), np.log(dz), 1)[0]
    return slope, np.array(dz), np.array(phi), checks


def _balanced(checks, pressures_per, residual_tol=1e-10, pressure_tol=1e-8):
    for st in checks:
        # every non-rattler balanced and the virial pressure on target, recomputed from positions
        assert st["residual"] <= residual_tol
        assert abs(st["pressure_error"]) <= pressure_tol
        assert st["n_rattler_bonds"] == 0


def test_hertz_excess_coordination_reduced():
    # N = 256, 3 seeds, p = 1e-4 ... 1e-2: measured slope 0.336 (3 seeds). The seed-to-seed
    # scatter of dz is ~5 % at these sizes, i.e. +-0.02 on a slope over two decades; local
    # slopes between decades differ by +-0.03 (corrections to scaling far from jamming, where
    # phi reaches 1.01 at p = 1e-2). Tolerance 0.06 covers both.
    pressures = np.array([1e-4, 1e-3, 1e-2])
    slope, dz, phi, checks = _excess("hertz", 256, pressures, 3)
    assert slope == pytest.approx(1 / 3, abs=0.06)
    assert np.all(np.diff(phi) > 0)
    _balanced(checks, pressures)


def test_harmonic_excess_coordination_reduced():
    # N = 256, 4 seeds, p = 1e-3 ... 3e-2, where N' dz >= 30 (clear of the finite-size
    # crossover). Measured slope ~0.52 on N = 1000; the harmonic dz at N = 256 scatters by
    # ~10 % per seed, +-0.04 on the slope over 1.5 decades: tolerance 0.08.
    pressures = np.array([1e-3, 3e-3, 1e-2, 3e-2])
    slope, dz, phi, checks = _excess("harmonic", 256, pressures, 4)
    assert slope == pytest.approx(1 / 2, abs=0.08)
    _balanced(checks, pressures)


def test_area_fraction_approaches_jamming():
    # Hertz p = 1e-5: phi - phi_J ~ p^(2/3) ~ 5e-4 is below the sample-to-sample spread of
    # phi_J itself at N = 256 (~0.005), so phi must lie within 0.84 +- 0.015 (the published
    # polydisperse value is 0.84 with +-0.005 spread between protocols and polydispersities).
    phi = [packing_stats(make_packing(256, 1e-5, 0.2, "hertz", s))["area_fraction"] for s in range(2)]
    assert np.mean(phi) == pytest.approx(0.84, abs=0.015)


@pytest.mark.slow
def test_hertz_exponent_n1000():
    # The check: N = 1000, p = 1e-5 ... 1e-2, 3 seeds. Measured 0.347 (local slopes
    # 0.37, 0.35, 0.32 per decade; an earlier version of the minimiser, another protocol path,
    # gave 0.334). With ~3 % scatter per point the statistical error is ~0.01; corrections to
    # scaling give the systematic part: tolerance 0.04.
    pressures = np.array([1e-5, 1e-4, 1e-3, 1e-2])
    slope, dz, phi, checks = _excess("hertz", 1000, pressures, 3)
    assert slope == pytest.approx(1 / 3, abs=0.04)
    assert phi[0] == pytest.approx(0.84, abs=0.01)
    _balanced(checks, pressures)


@pytest.mark.slow
def test_harmonic_exponent_n1000():
    # N = 1000, p = 1e-4 ... 1e-2, 3 seeds; measured 0.53 (local slopes 0.53, 0.53).
    # p = 1e-5 is left out of the fit: there p N^2 = 10, at the finite-size crossover of
    # harmonic packings (Goodrich et al. 2012: N dz = F(p N^2)), where dz drops towards 0 below
    # the power law (measured local slope 0.69 between 1e-5 and 1e-4, with dz = 0.006 - 0.010,
    # i.e. 6 - 10 excess contacts). The residual tolerance is 1e-9: float64 positions resolve a
    # harmonic packing at p = 1e-4 only to ~1e-10 (resolution floor 3 spacing(L) / <n>).
    # Tolerance 0.05: seed scatter of dz (~10 % at 1e-4) gives +-0.03 on the slope.
    pressures = np.array([1e-4, 1e-3, 1e-2])
    dz, checks = [], []
    for p in pressures:
        rows = []
        for seed in range(3):
            st = packing_stats(make_packing(1000, p, 0.2, "harmonic", seed, residual_tol=1e-9))
            rows.append(st["z_no_rattlers"] - (4.0 - 2.0 / (1000 - st["n_rattlers"])))
            checks.append(st)
        dz.append(np.mean(rows))
    slope = np.polyfit(np.log(pressures), np.log(dz), 1)[0]
    assert slope == pytest.approx(1 / 2, abs=0.05)
    _balanced(checks, pressures, residual_tol=1e-9)
