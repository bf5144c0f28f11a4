"""Snooker geometry, wheel moves and the flat-ensemble chain: exactness, determinism, bad input."""
import numpy as np
import pytest

from forcechains.errors import InvalidInputError
from forcechains.sources import snooker as sk


@pytest.mark.parametrize("n", [4, 5, 6, 9])
def test_geometry_counts_and_ranks(n):
    g = sk.snooker_geometry(n)
    assert g.n_disks == n * (n + 1) // 2
    assert g.n_bonds == 3 * n * (n - 1) // 2
    assert g.wall_disk.shape == (3 * n,)
    assert g.n_wheels == (n - 2) * (n - 3) // 2
    b = sk.balance_matrix(g).toarray()
    # rank 2 disks - 3 (global translations and rotation are fixed by the walls) ...
    assert np.linalg.matrix_rank(b) == 2 * g.n_disks - 3
    # ... so the null space has dimension n_bonds - rank = number of interior disks
    assert g.n_bonds - np.linalg.matrix_rank(b) == g.n_wheels
    w = sk.wheel_matrix(g).toarray()
    assert np.linalg.matrix_rank(w) == g.n_wheels


def test_every_wheel_move_is_in_the_null_space():
    g = sk.snooker_geometry(8)
    b = sk.balance_matrix(g)
    assert np.abs(b @ sk.wheel_matrix(g)).max() < 1e-14
    # the opposite sign convention (spokes +t, rims +t) is not balanced
    bad = np.abs(sk.wheel_matrix(g)).toarray()
    assert np.abs(b @ bad).max() > 0.5
    # a wheel conserves the sum of internal forces
    assert np.abs(np.asarray(sk.wheel_matrix(g).sum(axis=0))).max() == 0


def test_uniform_start_is_balanced_with_sqrt3_walls():
    g = sk.snooker_geometry(7)
    assert sk.balance_residual(g, np.ones(g.n_bonds)).max() < 1e-14
    # any other wall force leaves the boundary disks unbalanced
    net = sk.balance_matrix(g) @ np.ones(g.n_bonds) + sk.wall_load(g, 1.5)
    assert np.abs(net).max() > 0.1


def _naive_moves(forces, tau, wheels, rng, n_moves):
    for _ in range(n_moves):
        w = rng.integers(0, wheels.shape[0])
        lo, hi = forces[wheels[w, 6:]].min(), forces[wheels[w, :6]].min()
        t = (lo + hi) * rng.random() - lo
        forces[wheels[w, :6]] -= t
        forces[wheels[w, 6:]] += t
        tau[w] += t


def test_kernel_matches_naive_reference_bit_for_bit():
    chain = sk.SnookerChain(7, seed=3)
    f = chain.forces.copy()
    tau = chain.tau.copy()
    _naive_moves(f, tau, chain.geometry.wheels, np.random.default_rng(3), 500)
    chain.advance(500)
    np.testing.assert_array_equal(chain.forces, f)
    np.testing.assert_array_equal(chain.tau, tau)


def test_chain_stays_exact_positive_and_mean_invariant():
    chain = sk.SnookerChain(12, seed=11)
    chain.advance(2_000_000)
    fig = sk.check_forces(chain.geometry, chain.forces)
    assert fig["max_residual_rel"] < 1e-12
    assert fig["min_force"] >= 0
    assert abs(fig["mean_force"] - 1.0) < 1e-12
    # the chain moved far from the uniform start
    assert chain.forces.std() > 0.3
    change = chain.reproject()
    assert change < 1e-11
    assert sk.check_forces(chain.geometry, chain.forces)["max_residual_rel"] < 1e-12


def test_deterministic_and_independent_chains():
    a = sk.run_snooker_chain(6, n_samples=3, thin=2, burn_in=5, seed=7)
    b = sk.run_snooker_chain(6, n_samples=3, thin=2, burn_in=5, seed=7)
    c = sk.run_snooker_chain(6, n_samples=3, thin=2, burn_in=5, seed=8)
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x.force, y.force)
    assert not np.array_equal(a[-1].force, c[-1].force)
    streamed = list(sk.iter_snooker_chain(6, n_samples=3, thin=2, burn_in=5, seed=7))
    np.testing.assert_array_equal(streamed[-1].force, a[-1].force)
    s1, s2 = sk.chain_seeds(5, 2)
    assert not np.array_equal(
        sk.run_snooker_chain(6, 1, 1, 3, s1)[0].force, sk.run_snooker_chain(6, 1, 1, 3, s2)[0].force
    )


def test_network_record():
    net = sk.run_snooker_chain(5, n_samples=1, thin=1, burn_in=2, seed=0)[0]
    g = sk.snooker_geometry(5)
    assert net.n_contacts == 30 and net.n_nodes == 15 and net.source == "snooker"
    assert not net.periodic
    np.testing.assert_allclose(np.linalg.norm(net.branch, axis=1), 2.0)
    # lower halves of the slanted walls (rows 2, 3, 4) carry the spanning bits 1 and 2
    rows = np.round((g.positions[:, 1].max() - g.positions[:, 1]) / np.sqrt(3)).astype(int)
    assert sorted(rows[net.boundary & 1 > 0].tolist()) == [2, 3, 4]
    assert sorted(rows[net.boundary & 2 > 0].tolist()) == [2, 3, 4]
    assert np.count_nonzero(net.boundary & 4) == 5 and not np.any(net.boundary & 8)


@pytest.mark.parametrize(
    "call, match",
    [
        (lambda: sk.snooker_geometry(3), "n_rows: expected an integer >= 4, got 3"),
        (lambda: sk.snooker_geometry(5.0), "n_rows: expected an integer"),
        (lambda: sk.SnookerChain(6, 0).sweep(-1), "n_sweeps: expected an integer >= 0, got -1"),
        (lambda: sk.run_snooker_chain(6, 2, 1, -5, 0), "burn_in: expected an integer >= 0, got -5"),
        (lambda: sk.run_snooker_chain(6, 2, 0, 1, 0), "thin: expected an integer >= 1, got 0"),
        (lambda: sk.run_snooker_chain(6, -2, 1, 1, 0), "n_samples: expected an integer >= 0, got -2"),
        (lambda: sk.iter_snooker_chain(3, 2, 1, 1, 0), "n_rows: expected an integer >= 4, got 3"),
    ],
)
def test_bad_input(call, match):
    with pytest.raises(InvalidInputError, match=match):
        call()


@pytest.mark.slow
@pytest.mark.parametrize("n", [26, 103])
def test_exact_after_1e8_moves(n):
    chain = sk.SnookerChain(n, seed=123)
    for _ in range(10):
        chain.advance(10**7)
    fig = sk.check_forces(chain.geometry, chain.forces)
    assert fig["max_residual_rel"] < 1e-10
    assert fig["min_force"] >= 0
    assert abs(fig["mean_force"] - 1.0) < 1e-12
    chain.reproject()
    assert sk.check_forces(chain.geometry, chain.forces)["max_residual_rel"] < 1e-13


def test_autocorrelation_time_of_ar1():
    # AR(1) x_t = a x_{t-1} + noise has tau_int = (1 + a) / (1 - a) exactly
    rng = np.random.default_rng(0)
    a = 0.8
    noise = rng.normal(size=200_000)
    x = np.empty_like(noise)
    x[0] = noise[0]
    for t in range(1, x.size):
        x[t] = a * x[t - 1] + noise[t]
    assert sk.integrated_autocorrelation_time(x) == pytest.approx(9.0, rel=0.1)
    assert sk.integrated_autocorrelation_time(rng.normal(size=50_000)) == pytest.approx(1.0, abs=0.1)
    with pytest.raises(InvalidInputError, match="series: expected at least 4 values, got 2"):
        sk.integrated_autocorrelation_time([1.0, 2.0])


def test_streamed_tables_are_deterministic():
    a = sk.snooker_table([6, 8], n_samples=6, thin=2, burn_in=10, n_chains=2, seed=3, shuffle=True, block=3)
    b = sk.snooker_table([6, 8], n_samples=6, thin=2, burn_in=10, n_chains=2, seed=3, shuffle=True, block=3)
    assert [t.set_name for t in a] == ["snooker", "snooker_shuffled"]
    np.testing.assert_array_equal(a[0].m2, b[0].m2)
    np.testing.assert_array_equal(a[1].m2, b[1].m2)
    assert a[0].sizes.tolist() == [45.0, 84.0]
    # 2 chains x 6 samples in blocks of 3: 4 independent units per size
    assert len(np.unique(a[0].groups[0])) == 4
    with pytest.raises(InvalidInputError, match="rows: expected distinct rack sizes"):
        sk.snooker_table([6, 6], 2, 1, 1, 1, 0)


def test_cli_writes_tables(tmp_path, capsys):
    from forcechains.cli import main
    from forcechains.io.sweeps import read_m2_tables, read_tables_csv

    out, csv = tmp_path / "s.h5", tmp_path / "s.csv"
    rc = main(["snooker", "--rows", "6", "8", "--samples", "4", "--chains", "2", "--burn-in", "5", "--thin", "0",
               "--pilot", "60", "--shuffle", "--out", str(out), "--csv", str(csv)])
    assert rc == 0
    tables = {t.set_name: t for t in read_m2_tables(str(out))}
    assert set(tables) == {"snooker", "snooker_shuffled"}
    assert tables["snooker"].sizes.tolist() == [45.0, 84.0]
    assert tables["snooker"].samples[0].shape[0] == 8
    assert len(read_tables_csv(str(csv))) == 2
    assert "pilot tau_int" in capsys.readouterr().err


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--rows", "3"], "n_rows: expected an integer >= 4, got 3"),
        (["--rows", "6", "--burn-in", "-1"], "burn-in: expected an integer >= 0, got -1"),
        (["--rows", "6", "--samples", "0"], "samples: expected an integer >= 1, got 0"),
    ],
)
def test_cli_bad_input(argv, message, capsys):
    from forcechains.cli import main

    assert main(["snooker", *argv]) == 2
    err = capsys.readouterr().err.strip()
    assert err == f"forcechains: error: {message}"


def test_pilot_thinning_from_a_measured_tau():
    thin, ac = sk.pilot_thin(8, burn_in=50, seed=1, sweeps=400)
    assert thin == max(1, int(np.ceil(2 * ac["tau_max"])))
    assert 1.0 <= ac["tau_peak"] <= ac["tau_max"] < 50
    assert 1.0 < ac["f_peak"] < 2.5 and ac["m2_peak"] > 0


def test_far_start_is_balanced_positive_and_far_in_its_mode():
    g = sk.snooker_geometry(8)
    far = sk.far_start(g)
    fig = far["check"]
    assert fig["max_residual_rel"] < 1e-12 and abs(fig["mean_force"] - 1.0) < 1e-12
    assert fig["min_force"] > 0.005  # pushed 1 % inside: every force >= ~0.01
    np.testing.assert_allclose(sk.balance_residual(g, far["forces"]), 0.0, atol=1e-12)
    modes = sk.slow_mode_matrix(g) @ far["forces"]
    k = sk.MODE_NAMES.index("lr_bottom")
    assert modes[k] == pytest.approx(far["start_value"]) and far["start_value"] == pytest.approx(0.99 * far["vertex_value"])
    # the uniform start has every left-right mode exactly 0; a typical state has |lr_bottom| ~ 0.05 at n = 8
    assert np.abs(sk.slow_mode_matrix(g) @ np.ones(g.n_bonds))[:3].max() < 1e-12
    chain = sk.snooker_chain(8, 0)
    chain.sweep(2000)
    typical = abs((sk.slow_mode_matrix(g) @ chain.forces)[k])
    assert far["start_value"] > 0.25 > 3 * typical
    # the chain starts exactly there, moves, stays exact, and reproject() keeps the start
    c = sk.snooker_chain(8, 1, far["tau"])
    np.testing.assert_allclose(c.forces, far["forces"], rtol=0, atol=1e-15)
    c.sweep(50)
    assert c.reproject() < 1e-12 and sk.check_forces(g, c.forces)["min_force"] >= 0
    # the uniform start is SnookerChain itself, bit for bit
    a, b = sk.snooker_chain(8, 5), sk.SnookerChain(8, 5)
    a.sweep(3)
    b.sweep(3)
    np.testing.assert_array_equal(a.forces, b.forces)
    with pytest.raises(InvalidInputError, match="start: expected wheel amplitudes giving forces > 0"):
        sk.snooker_chain(8, 0, 10 * far["tau"])


def test_slow_series_shape_and_values():
    chain = sk.snooker_chain(7, 2)
    s = sk.slow_series(chain, n_records=5, every=3)
    assert s["names"] == sk.SLOW_NAMES[:-1]
    assert s["values"].shape == (5, len(sk.SLOW_NAMES) - 1) and s["m2"].shape == (5, sk.DEFAULT_M2_GRID.size)
    np.testing.assert_array_equal(s["sweeps"], [3, 6, 9, 12, 15])
    assert np.all(np.isfinite(s["values"])) and s["cpu_s"] >= 0
    # the last record is the chain's current state
    f = chain.forces
    np.testing.assert_allclose(s["values"][-1, :5], sk.slow_mode_matrix(chain.geometry) @ f)
    pa, pb = sk.half_distance_pairs(chain.geometry)
    assert pa.size > 0
    # pairs are translates by round(7/2) = 4 diameters (8 radii) with equal orientation
    mid = sk.bond_midpoints(chain.geometry)
    np.testing.assert_allclose(np.linalg.norm(mid[pb] - mid[pa], axis=1), 8.0)
    np.testing.assert_allclose(s["values"][-1, 5], np.mean((f[pa] - 1) * (f[pb] - 1)))
    from forcechains.network import sweep_on_grid
    gs = sweep_on_grid(chain.network(), sk.DEFAULT_M2_GRID)
    assert s["values"][-1, 6] == gs.f_span[0]
    np.testing.assert_array_equal(s["m2"][-1], gs.m2[0])


def _ar1(a, n, rng, chains=1):
    x = np.empty((chains, n))
    noise = rng.normal(size=(chains, n))
    x[:, 0] = noise[:, 0] / np.sqrt(1 - a * a)
    for t in range(1, n):
        x[:, t] = a * x[:, t - 1] + noise[:, t]
    return x


def test_tau_estimate_recovers_ar1_and_flags_short_runs():
    rng = np.random.default_rng(4)
    a = 0.9  # tau_int = (1 + a) / (1 - a) = 19 records
    long = sk.tau_estimate(_ar1(a, 40_000, rng, chains=2), every=5)
    assert long["tau"] == pytest.approx(5 * 19, rel=0.15) and long["tau_bm"] == pytest.approx(5 * 19, rel=0.25)
    assert abs(long["tau"] - 95) < 3 * long["tau_err"]
    assert long["reliable"] and long["length_over_tau"] > 1000
    short = sk.tau_estimate(_ar1(0.99, 2_000, rng), every=1)  # tau = 199, run = 10 tau
    assert not short["reliable"] and short["length_over_tau"] < 50
    coarse = sk.tau_estimate(rng.normal(size=4000), every=10)  # white at the record spacing
    assert not coarse["resolved"] and not coarse["reliable"]
    with pytest.raises(InvalidInputError, match="series: expected at least 4 values per chain, got 3"):
        sk.tau_estimate([[1.0, 2.0, 3.0]])


def test_growth_exponent_of_a_power_law():
    n = np.array([10.0, 20.0, 40.0])
    fit = sk.growth_exponent(n, 3.0 * n ** 2.5, 0.05 * 3.0 * n ** 2.5)
    assert fit["z"] == pytest.approx(2.5) and fit["A"] == pytest.approx(3.0)
    assert 0 < fit["z_err"] < 0.2


def test_two_starts_converge_to_the_same_means():
    u = [sk.equilibration_series(6, 1500, 2, np.random.SeedSequence([1, c]), "uniform") for c in range(2)]
    f = [sk.equilibration_series(6, 1500, 2, np.random.SeedSequence([2, c]), "far") for c in range(2)]
    assert f[0]["far"]["start_value"] > 0.2
    an = sk.equilibration_analysis(u, f)
    obs = an["observables"]
    assert set(obs) == set(sk.SLOW_NAMES)
    for name, v in obs.items():
        assert abs(v["diff_sigma"]) < 4, name
    lr = obs["lr_bottom"]
    assert lr["start_sigma"] > 2  # the far start is far in its mode ...
    assert lr["relax"] < 1000  # ... and relaxes within the run
    assert an["burn_in_ok"] and an["recommended_burn_in"] == pytest.approx(20 * an["tau_max"])


def test_bench_equilibration_table_and_json(tmp_path, capsys):
    import json

    from forcechains.cli import main

    out = tmp_path / "eq.json"
    rc = main(["bench", "snooker", "--equilibration", "--rows", "6", "7", "--sweeps", "300", "--every", "1",
               "--chains", "1", "--json", str(out)])
    assert rc == 0
    text = capsys.readouterr().out
    assert "recommended burn-in = 20 tau_max" in text and "tau = A n^z" in text
    data = json.loads(out.read_text())
    rows = data["equilibration"]
    assert [r["n"] for r in rows] == [6, 7] and rows[0]["sweeps"] == 300
    assert rows[0]["study_3000_ok"] in ("yes", "no", "unknown")
    assert {f["observable"] for f in data["fits"]} == set(sk.SLOW_NAMES)
    assert data["detail"]["6"]["recommended_burn_in"] == pytest.approx(20 * data["detail"]["6"]["tau_max"])
    assert {"command", "date", "machine", "version"} <= set(data["meta"])
