"""Validation of frictional Hertz-Mindlin packings (SCIENCE.md section 4, issue 7).

Larger ensembles, opt-in (--runslow). Each test prints the measured figures it checks
(run with -s to see them). Expectations and their sources:

- 3 < z < 4 for frictional disks at low pressure, z decreasing with mu (SCIENCE.md section 3;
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
    from forcechains.network import DEFAULT_F_GRID, m2_on_grid, sweep

    ratios_max, ratios_mean, dm2, peaks = [], [], [], []
    for seed in range(10):
        pk = make_frictional_packing(1000, 1e-3, 0.2, seed=seed, friction=0.5)
        net = _network(pk)
        mean_fn = net.force.mean()
        ratios_max.append(net.tangential.max() / mean_fn)
        ratios_mean.append(net.tangential.mean() / mean_fn)
        a = m2_on_grid(sweep(net, force="normal"), DEFAULT_F_GRID)
        b = m2_on_grid(sweep(net, force="magnitude"), DEFAULT_F_GRID)
        dm2.append(a - b)
        peaks.append((a.max(), b.max(), DEFAULT_F_GRID[a.argmax()], DEFAULT_F_GRID[b.argmax()]))
    dm2 = np.array(dm2)
    peaks = np.array(peaks)
    mean_d = dm2.mean(axis=0)
    se_d = dm2.std(axis=0, ddof=1) / math.sqrt(len(dm2))
    pa, pb = _mean_se(peaks[:, 0]), _mean_se(peaks[:, 1])
    fa, fb = _mean_se(peaks[:, 2]), _mean_se(peaks[:, 3])
    print(f"\nmax |F_t|/<F_n> = {max(ratios_max):.3f} (mean over packings {np.mean(ratios_max):.3f}), "
          f"mean |F_t|/<F_n> = {np.mean(ratios_mean):.4f}")
    print(f"peak m2: |F_n| {pa[0]:.3f} +- {pa[1]:.3f}, |F| {pb[0]:.3f} +- {pb[1]:.3f}; "
          f"f at peak: {fa[0]:.3f} +- {fa[1]:.3f} vs {fb[0]:.3f} +- {fb[1]:.3f}")
    ok = se_d > 0
    print(f"paired difference m2(|F_n|) - m2(|F|): max |mean| / se = {np.max(np.abs(mean_d[ok]) / se_d[ok]):.2f} "
          f"over {ok.sum()} grid points, max |mean| = {np.abs(mean_d).max():.3f}")
    assert np.mean(ratios_mean) < 0.25  # f_c ~ 1.3-1.6 <F_n>: the mean F_t is far below it
    # peak heights and positions agree within 3 combined standard errors of the ensemble
    assert abs(pa[0] - pb[0]) < 3 * math.hypot(pa[1], pb[1])
    assert abs(fa[0] - fb[0]) < 3 * math.hypot(fa[1], fb[1]) + 0.01


def _minimiser_packing(n, pressure, d, seed):
    """The frictionless enthalpy minimiser (FIRE) from a random dilute start."""
    try:
        from forcechains.packing import make_packing
    except ImportError:
        make_packing = None
    if make_packing is not None:
        pk = make_packing(n, pressure, polydispersity=d, law="hertz", seed=seed)
        return pk.positions, pk.radii, pk.box_length
    fire = pytest.importorskip("forcechains.packing.fire")
    rng = np.random.default_rng(seed)
    radii = rng.uniform(1 - d, 1 + d, n)
    length = math.sqrt(math.pi * np.sum(radii**2) / 0.5)
    positions, length, _ = fire.minimize_enthalpy(rng.uniform(0, length, (n, 2)), radii, length, "hertz", pressure)
    return positions, radii, length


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
