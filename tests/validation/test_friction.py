"""Validation of frictional Hertz-Mindlin packings (docs/science.md, Packings; issue 7).

Larger ensembles, opt-in (--runslow). Each test prints the measured figures it checks
(run with -s to see them). Expectations and their sources:

- 3 < z < 4 for frictional disks at low pressure, z decreasing with mu (docs/science.md, Reference numbers;
  e.g. Silbert, Soft Matter 6, 2918 (2010) for z_J(mu)); at p = 1e-3 the Hertz overlaps
  (~0.04 R) add ~0.6 to z, so mu = 0 and 0.1 sit above 4 there and the 3 < z < 4 check is
  made at mu >= 0.5, and for every mu > 0 at p = 1e-5.
- mu = 0 is frictionless Hertz: z and P(F) equal the enthalpy minimiser's within errors.
- |F_t| << f_c ~ 1.3-1.6 <F_n>, so m2 thresholded on |F_n| or on |F| agrees within errors.
"""
import math

import numpy as np
import pytest

from forcechains.packing.dem import frictional_rattlers, make_frictional_packing
from forcechains.records import ContactNetwork

pytestmark = pytest.mark.slow


def _network(pk, with_tangential=True):
    pos, radii, length = pk.positions, pk.radii, pk.box_length
    i, j = pk.spring_pairs[:, 0], pk.spring_pairs[:, 1]
    d = pos[j] - pos[i]
    image = -np.round(d / length).astype(np.int64)
    branch = d + image * length
    r = np.linalg.norm(branch, axis=1)
    ov = radii[i] + radii[j] - r
    fn = (2.0 / 3.0) * np.sqrt(radii[i] * radii[j] / (radii[i] + radii[j])) * ov**1.5
    ft = np.linalg.norm(pk.spring_forces, axis=1)
    return ContactNetwork(
        len(radii), i, j, fn, tangential=ft if with_tangential else None, branch=branch, image=image,
        positions=pos, radii=radii, box=np.array([length, length]), periodic=True, source="packing",
    )


def _mean_se(values):
    v = np.asarray(values, float)
    return v.mean(), v.std(ddof=1) / math.sqrt(len(v))


@pytest.fixture(scope="module")
def z_of_mu():
    out = {}
    for mu in (0.0, 0.1, 0.5, 1.0):
        z = [make_frictional_packing(1000, 1e-3, 0.2, seed=s, friction=mu).info["z_no_rattlers"] for s in range(4)]
        out[mu] = _mean_se(z)
    print("\nz without rattlers at p = 1e-3, N = 1000, 4 seeds:",
          {mu: f"{m:.3f} +- {e:.3f}" for mu, (m, e) in out.items()})
    return out


def test_z_decreases_with_friction(z_of_mu):
    mus = sorted(z_of_mu)
    for a, b in zip(mus, mus[1:]):
        (za, ea), (zb, eb) = z_of_mu[a], z_of_mu[b]
        assert za - zb > 2 * math.hypot(ea, eb), (a, b)
    for mu in (0.5, 1.0):
        assert 3.0 < z_of_mu[mu][0] < 4.0


def test_low_pressure_frictional_z_between_3_and_4():
    for mu in (0.1, 0.5, 1.0, 10.0):
        pk = make_frictional_packing(1000, 1e-5, 0.2, seed=0, friction=mu)
        print(f"\np = 1e-5, mu = {mu}: z_nr = {pk.info['z_no_rattlers']:.3f}, steps {pk.info['iterations']}")
        assert 3.0 < pk.info["z_no_rattlers"] < 4.0


@pytest.mark.parametrize("pressure, friction", [(1e-5, 0.5), (1e-1, 0.5), (1e-3, 10.0)])
def test_hard_cases(pressure, friction):
    pk = make_frictional_packing(1000, pressure, 0.2, seed=1, friction=friction)
    info = pk.info
    print(f"\np = {pressure:g}, mu = {friction:g}: {info['iterations']} steps, {info['wall_s']:.1f} s, "
          f"z_nr {info['z_no_rattlers']:.3f}, phi {info['area_fraction']:.4f}, mean overlap {info['mean_overlap']:.4f}")
    net = _network(pk)
    assert np.all(net.tangential <= friction * net.force * (1 + 1e-12))
    assert info["residual"] < 1e-6 and info["pressure_error"] < 1e-4 and info["ke_per_grain"] < 1e-12


def test_tangential_forces_small_and_m2_same_for_normal_and_magnitude():
    """30 packings, N = 1000, p = 1e-3, mu = 0.5: the ensemble-mean m2(f) thresholded on |F_n|
    and on |F| (each f in units of its own mean) agree at every grid point within 3.5 combined
    standard errors (401 correlated grid points: 3.5 sigma keeps the false-alarm rate small), and
    so do the peak heights and positions."""
    from forcechains.network import DEFAULT_F_GRID as grid, m2_on_grid, sweep

    k = 30
    ratios_max, ratios_mean, m2_n, m2_f = [], [], [], []
    for seed in range(k):
        net = _network(make_frictional_packing(1000, 1e-3, 0.2, seed=seed, friction=0.5))
        mean_fn = net.force.mean()
        ratios_max.append(net.tangential.max() / mean_fn)
        ratios_mean.append(net.tangential.mean() / mean_fn)
        m2_n.append(m2_on_grid(sweep(net, force="normal"), grid))
        m2_f.append(m2_on_grid(sweep(net, force="magnitude"), grid))
    m2_n, m2_f = np.array(m2_n), np.array(m2_f)
    mean_n, mean_f = m2_n.mean(axis=0), m2_f.mean(axis=0)
    se_n, se_f = (m2_n.std(axis=0, ddof=1) / math.sqrt(k)), (m2_f.std(axis=0, ddof=1) / math.sqrt(k))
    ok = np.hypot(se_n, se_f) > 0
    dev = np.abs(mean_n - mean_f)[ok] / np.hypot(se_n, se_f)[ok]
    a, b = mean_n.argmax(), mean_f.argmax()
    print(f"\nmax |F_t|/<F_n> = {max(ratios_max):.3f} (per-packing max, mean {np.mean(ratios_max):.3f}), "
          f"mean |F_t|/<F_n> = {np.mean(ratios_mean):.4f}")
    print(f"ensemble m2 peak: |F_n| {mean_n[a]:.3f} +- {se_n[a]:.3f} at f = {grid[a]:.2f}; "
          f"|F| {mean_f[b]:.3f} +- {se_f[b]:.3f} at f = {grid[b]:.2f}; "
          f"max |difference| / combined se over the grid = {dev.max():.2f}")
    assert np.mean(ratios_mean) < 0.25  # f_c ~ 1.3-1.6 <F_n>: the typical F_t is far below it
    assert dev.max() < 3.5
    assert abs(mean_n[a] - mean_f[b]) < 3 * math.hypot(se_n[a], se_f[b])
    assert abs(grid[a] - grid[b]) < 0.1


def _minimiser_packing(n, pressure, d, seed):
    """The frictionless enthalpy minimiser (FIRE, through make_packing) from a random dilute start."""
    from forcechains.packing import make_packing

    pk = make_packing(n, pressure, polydispersity=d, law="hertz", seed=seed)
    return pk.positions, pk.radii, pk.box_length


def _contacts(positions, radii, length):
    from forcechains.geometry import neighbor_pairs

    i, j = neighbor_pairs(positions, radii, length)
    d = positions[j] - positions[i]
    d -= length * np.round(d / length)
    ov = radii[i] + radii[j] - np.linalg.norm(d, axis=1)
    keep = ov > 0
    i, j, ov = i[keep], j[keep], ov[keep]
    fn = (2.0 / 3.0) * np.sqrt(radii[i] * radii[j] / (radii[i] + radii[j])) * ov**1.5
    rattler = frictional_rattlers(len(radii), i, j, 3)
    core = ~(rattler[i] | rattler[j])
    return fn, 2.0 * core.sum() / (~rattler).sum()


def test_frictionless_limit_matches_the_enthalpy_minimiser():
    from scipy.stats import ks_2samp

    z_dem, z_min, f_dem, f_min = [], [], [], []
    for seed in range(12):
        a = make_frictional_packing(1000, 1e-3, 0.2, seed=seed, friction=0.0)
        fa, za = _contacts(a.positions, a.radii, a.box_length)
        fb, zb = _contacts(*_minimiser_packing(1000, 1e-3, 0.2, seed + 100))
        z_dem.append(za)
        z_min.append(zb)
        f_dem.append(fa / fa.mean())
        f_min.append(fb / fb.mean())
    (za, ea), (zb, eb) = _mean_se(z_dem), _mean_se(z_min)
    f_dem, f_min = np.concatenate(f_dem), np.concatenate(f_min)
    ks = ks_2samp(f_dem, f_min)
    moments = ["<f^2> %.4f, P(f<0.1) %.4f, P(f>2) %.4f" % (np.mean(f**2), np.mean(f < 0.1), np.mean(f > 2))
               for f in (f_dem, f_min)]
    print(f"\nmu = 0 DEM z_nr {za:.3f} +- {ea:.3f}; minimiser {zb:.3f} +- {eb:.3f}; "
          f"P(F/<F>) KS statistic {ks.statistic:.4f} (p = {ks.pvalue:.3g}); "
          f"DEM {moments[0]}; minimiser {moments[1]}")
    assert abs(za - zb) < 3 * math.hypot(ea, eb)
    # contacts of one packing are correlated, so the KS p-value overstates significance; the
    # statistic itself must be small (two P(F) with different shapes give D > 0.05)
    assert ks.statistic < 0.03
