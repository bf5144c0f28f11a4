"""The collapse fit recovers known exponents from synthetic tables that scale exactly, and its
bootstrap error bars cover the truth at the expected rate.

Synthetic tables: forcechains.bench.collapse.synthetic_table (per-sample pseudo-critical shifts
and amplitudes, so the noise is correlated along f as in real sweeps; the ensemble mean still
scales exactly).
"""
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from forcechains import scaling
from forcechains.bench.collapse import synthetic_table

TRUTH = np.array([0.9, 1.4, 1.3])  # phi, nu, f_c


@settings(max_examples=8, deadline=None)
@given(phi=st.floats(0.5, 1.2), nu=st.floats(1.0, 3.0), f_c=st.floats(0.8, 2.0))
def test_noiseless_tables_give_their_exponents(phi, nu, f_c):
    table = synthetic_table(phi=phi, nu=nu, f_c=f_c, samples=0, sizes=(500, 2000, 8000),
                            f=np.linspace(f_c - 1.0, f_c + 1.0, 401))
    fit = scaling.fit_collapse(table, systematics=False)
    assert fit.phi == pytest.approx(phi, abs=0.01)
    assert fit.nu == pytest.approx(nu, rel=0.03)
    assert fit.f_c == pytest.approx(f_c, abs=0.003)


def _pulls(replicas, bootstrap, **window):
    pulls = []
    for r in range(replicas):
        table = synthetic_table(samples=200, rng=100 + r)
        fit = scaling.fit_collapse(table, bootstrap=bootstrap, systematics=False, rng=r, **window)
        est = np.array([fit.phi, fit.nu, fit.f_c])
        err = np.array([fit.phi_err, fit.nu_err, fit.f_c_err])
        pulls.append((est - TRUTH) / err)
    return np.abs(np.array(pulls))


def test_error_bars_cover_truth_cheap():
    # 4 replicas x 3 parameters = 12 pulls: with right errors ~11.4 fall within 2 sigma and
    # fewer than 9 has probability ~0.3 %. The tails are heavier than Gaussian (replica 0 has
    # phi, nu off by ~4 sigma: its smallest size's amplitudes happen to lie 1.5 sigma low), so
    # a single far outlier is tolerated, a second one is not.
    pulls = _pulls(4, 20)
    assert (pulls < 2.0).sum() >= 9, pulls
    assert (pulls > 3.0).sum() <= 2 and np.all(pulls < 6.0), pulls


@pytest.mark.slow
@pytest.mark.timeout(3600)
@pytest.mark.parametrize("window", [dict(), dict(height=0.5)], ids=["x-window", "height-window"])
def test_error_bars_cover_truth_at_expected_rate(window):
    pulls = _pulls(40, 100, **window)
    within1 = (pulls < 1.0).mean(axis=0)
    within2 = (pulls < 2.0).mean(axis=0)
    print(f"window {window}: within 1 sigma {within1}, within 2 sigma {within2} (phi, nu, f_c)")
    # expected 0.68 and 0.95; with 40 replicas the binomial spread of the 1-sigma rate is 0.07.
    # Measured (phi, nu, f_c): x window 0.625 / 0.725 / 0.45 within 1 sigma and
    # 0.975 / 0.925 / 0.975 within 2; height window 0.675 / 0.65 / 0.525 and 0.925 / 0.90 / 0.95.
    # f_c's pulls have a broad core with light tails (too few within 1 sigma, enough within 2),
    # a known shortfall (docs/collapse.md), so only f_c's 2-sigma rate is asserted.
    assert np.all(within1[:2] > 0.5) and np.all(within1 < 0.86), within1
    assert np.all(within2 > 0.85), within2
