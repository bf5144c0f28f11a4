"""Collapse quality, fit, universal fit and the collapse CLI (forcechains.scaling, cli/collapse)."""
import json

import numpy as np
import pytest

from forcechains import scaling
from forcechains.bench.collapse import synthetic_table
from forcechains.cli import main
from forcechains.errors import InvalidInputError
from forcechains.records import M2Table


def naive_quality(table, phi, nu, f_c, x_max, err_floor=scaling.ERR_FLOOR):
    """Houdayer-Hartmann S written out point by point, as the definition reads."""
    n = table.sizes[:, None]
    x = (table.f[None, :] - f_c) * n ** (0.5 / nu)
    y = table.m2 * n ** (-phi)
    err = np.maximum(table.m2_err, err_floor * table.m2)
    err = np.array([np.where(e > 0, e, e[e > 0].min()) for e in err])
    dy = err * n ** (-phi)
    terms = []
    for i in range(x.shape[0]):
        for j in range(x.shape[1]):
            if abs(x[i, j]) > x_max:
                continue
            nbr = []
            for i2 in range(x.shape[0]):
                if i2 == i:
                    continue
                for j2 in range(x.shape[1] - 1):
                    last = j2 == x.shape[1] - 2
                    bracket = x[i2, j2] <= x[i, j] < x[i2, j2 + 1] or (last and x[i, j] == x[i2, j2 + 1])
                    if bracket and abs(x[i2, j2]) <= x_max and abs(x[i2, j2 + 1]) <= x_max:
                        nbr += [(x[i2, j2], y[i2, j2], dy[i2, j2]), (x[i2, j2 + 1], y[i2, j2 + 1], dy[i2, j2 + 1])]
                        break
            if not nbr:
                continue
            xs, ys, ds = map(np.array, zip(*nbr))
            w = 1 / ds**2
            design = np.stack([np.ones_like(xs), xs], axis=1)
            cov = np.linalg.inv(design.T @ (w[:, None] * design))
            coef = cov @ design.T @ (w * ys)
            v = np.array([1.0, x[i, j]])
            terms.append((y[i, j] - v @ coef) ** 2 / (dy[i, j] ** 2 + v @ cov @ v))
    return float(np.mean(terms))


@pytest.fixture(scope="module")
def exact():
    return synthetic_table(samples=0, sizes=(500, 2000, 8000), f=np.linspace(0.3, 2.3, 241))


@pytest.fixture(scope="module")
def noisy():
    return synthetic_table(samples=80, sizes=(1000, 4000, 16000), f=np.linspace(0.5, 2.1, 161), rng=3)


def test_quality_matches_naive_definition(noisy):
    # f_c off the f grid: at x exactly shared by two sizes either bracketing pair is valid
    for params in ((0.9, 1.4, 1.3037), (0.8, 1.1, 1.3312), (1.0, 2.0, 1.2543)):
        for x_max in (1.0, 3.0):
            assert scaling.quality(noisy, *params, x_max=x_max) == pytest.approx(naive_quality(noisy, *params, x_max), rel=1e-9)


def test_quality_small_at_truth_large_away(exact):
    # noiseless data with 1 % errors: S at the truth is the linear-interpolation error only
    at_truth = scaling.quality(exact, 0.9, 1.4, 1.3)
    assert at_truth < 0.3
    for wrong in ((0.95, 1.4, 1.3), (0.9, 1.7, 1.3), (0.9, 1.4, 1.32)):
        assert scaling.quality(exact, *wrong) > 100 * at_truth


def test_zero_errors_are_floored():
    t = synthetic_table(samples=0, sizes=(500, 2000), f=np.linspace(0.3, 2.3, 81))
    zero = M2Table(f=t.f, sizes=t.sizes, m2=t.m2, m2_err=np.zeros_like(t.m2))
    s = scaling.quality(zero, 0.9, 1.4, 1.3)
    assert np.isfinite(s) and s > 0
    # the floor is ERR_FLOOR * m2, i.e. a table with exactly those errors
    floored = M2Table(f=t.f, sizes=t.sizes, m2=t.m2, m2_err=scaling.ERR_FLOOR * t.m2)
    assert s == pytest.approx(scaling.quality(floored, 0.9, 1.4, 1.3))


def test_bad_input_one_line_errors(exact):
    one = M2Table(f=exact.f, sizes=exact.sizes[:1], m2=exact.m2[:1], m2_err=exact.m2_err[:1])
    with pytest.raises(InvalidInputError, match=r"table: expected at least 2 sizes.*got 1 size"):
        scaling.quality(one, 0.9, 1.4, 1.3)
    with pytest.raises(InvalidInputError, match=r"table: expected at least 2 sizes"):
        scaling.fit_collapse(exact, drop_smallest=2)
    with pytest.raises(InvalidInputError, match=r"x_max: expected a window .* got none for x_max=1"):
        scaling.quality(exact, 0.9, 1.4, 10.0, x_max=1.0)
    with pytest.raises(InvalidInputError, match=r"nu: expected a finite number in \(0"):
        scaling.quality(exact, 0.9, -1.0, 1.3)
    with pytest.raises(InvalidInputError, match=r"table: expected an M2Table"):
        scaling.fit_collapse({"f": 1})
    zero = M2Table(f=exact.f, sizes=exact.sizes, m2=np.zeros_like(exact.m2), m2_err=np.zeros_like(exact.m2))
    with pytest.raises(InvalidInputError, match=r"m2: expected a non-zero m2"):
        scaling.quality(zero, 0.9, 1.4, 1.3)


def test_collapsed_points(exact):
    x, y, dy, idx = scaling.collapsed(exact, 0.9, 1.4, 1.3)
    assert x.shape == y.shape == dy.shape == idx.shape == (exact.m2.size,)
    q = 2
    n = exact.sizes[q]
    sel = idx == q
    np.testing.assert_allclose(x[sel], (exact.f - 1.3) * n ** (1 / 2.8))
    np.testing.assert_allclose(y[sel], exact.m2[q] / n**0.9)


@pytest.mark.parametrize("window", [dict(), dict(height=0.5)])
def test_fit_recovers_exact_scaling(exact, window):
    fit = scaling.fit_collapse(exact, systematics=False, **window)
    assert fit.phi == pytest.approx(0.9, abs=0.01)
    assert fit.nu == pytest.approx(1.4, abs=0.03)
    assert fit.f_c == pytest.approx(1.3, abs=0.003)
    assert fit.quality < 0.3 and fit.n_points >= 10
    assert np.isnan(fit.phi_err) and fit.error_kind == "none"


def test_fit_with_bootstrap_and_systematics_is_deterministic(noisy):
    a = scaling.fit_collapse(noisy, bootstrap=12, rng=5)
    b = scaling.fit_collapse(noisy, bootstrap=12, rng=5)
    assert a.to_dict() == b.to_dict()
    assert a.error_kind == "groups" and a.bootstrap.shape == (12, 3)
    assert 0 < a.nu_err < 0.5 and 0 < a.phi_err < 0.2 and 0 < a.f_c_err < 0.05
    # one central row + windows + one more size dropped
    assert a.scan.shape == (1 + len(scaling.WINDOW_FACTORS) + 1, 7)
    assert np.isfinite(a.nu_sys_window) and np.isfinite(a.nu_sys_sizes)
    d = a.to_dict()
    for key in ("phi", "phi_err", "nu", "nu_err", "fc", "fc_err", "quality", "window", "phi_sys", "nu_sys", "fc_sys"):
        assert key in d
    assert json.loads(json.dumps(d)) == d


def test_parametric_bootstrap_without_samples(noisy):
    plain = M2Table(f=noisy.f, sizes=noisy.sizes, m2=noisy.m2, m2_err=noisy.m2_err)
    fit = scaling.fit_collapse(plain, bootstrap=8, systematics=False, rng=1)
    assert fit.error_kind == "parametric" and fit.bootstrap.shape[0] == 8


def test_joint_resampling_of_shared_units():
    f = np.linspace(0.0, 1.0, 3)
    # two sizes made of the same two units: a replica must pick the same units at both sizes
    samples = (np.array([[1.0] * 3, [3.0] * 3]), np.array([[10.0] * 3, [30.0] * 3]))
    t = M2Table(f=f, sizes=np.array([1.0, 2.0]), m2=np.array([[2.0] * 3, [20.0] * 3]), m2_err=np.ones((2, 3)),
                samples=samples, groups=(np.array([0, 1]), np.array([0, 1])))
    gen, kind = scaling._replicas(t, 0, 50, np.random.default_rng(0))
    assert kind == "groups"
    for r in gen:
        assert r[3] == pytest.approx(10 * r[0])


def test_universal_fit_recovers_amplitudes():
    f1 = np.linspace(0.3, 2.3, 161)
    f2 = np.linspace(0.5, 2.5, 161)
    t1 = synthetic_table(samples=0, sizes=(500, 2000, 8000), f=f1, set_name="one")
    t2 = synthetic_table(samples=0, sizes=(700, 3000, 9000), f=f2, f_c=1.5, amp_x=1.7, amp_y=0.6, set_name="two")
    u = scaling.fit_universal([t1, t2])
    assert u.phi == pytest.approx(0.9, abs=0.01) and u.nu == pytest.approx(1.4, abs=0.04)
    np.testing.assert_allclose(u.f_c, [1.3, 1.5], atol=0.004)
    np.testing.assert_allclose(u.amp_x, [1.0, 1.7], rtol=0.04)
    np.testing.assert_allclose(u.amp_y, [1.0, 0.6], rtol=0.04)
    d = u.to_dict()
    assert [s["set"] for s in d["sets"]] == ["one", "two"]
    with pytest.raises(InvalidInputError, match="tables: expected a list of at least 2"):
        scaling.fit_universal([t1])
    other = M2Table(f=t2.f, sizes=t2.sizes, m2=t2.m2, m2_err=t2.m2_err, variant="mean_s2_over_clusters")
    with pytest.raises(InvalidInputError, match="tables: expected one m2 definition"):
        scaling.fit_universal([t1, other])


def _write_csv(path, tables, with_set=False):
    lines = ["N,f,m2,m2_err" + (",set" if with_set else "")]
    for t in tables:
        for q, n in enumerate(t.sizes):
            for j, fv in enumerate(t.f):
                lines.append(f"{float(n)!r},{float(fv)!r},{float(t.m2[q, j])!r},{float(t.m2_err[q, j])!r}" + (f",{t.set_name}" if with_set else ""))
    path.write_text("\n".join(lines) + "\n")
    return str(path)


def test_cli_collapse_csv_json(tmp_path, exact, capsys):
    path = _write_csv(tmp_path / "t.csv", [exact])
    assert main(["collapse", path, "--json", "--bootstrap", "4", "--no-systematics"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["phi"] == pytest.approx(0.9, abs=0.01) and out["nu"] == pytest.approx(1.4, abs=0.03)
    assert out["fc"] == pytest.approx(1.3, abs=0.003)
    assert out["error_kind"] == "parametric" and out["window"] == scaling.DEFAULT_X_MAX and out["window_kind"] == "x"
    for key in ("phi_err", "nu_err", "fc_err", "quality", "phi_sys", "nu_sys", "fc_sys"):
        assert key in out


def test_cli_collapse_sets_use_universal_fit(tmp_path, capsys):
    t1 = synthetic_table(samples=0, sizes=(500, 2000, 8000), f=np.linspace(0.3, 2.3, 121), set_name="a")
    t2 = synthetic_table(samples=0, sizes=(500, 2000, 8000), f=np.linspace(0.3, 2.3, 121), f_c=1.4, amp_y=0.5, set_name="b")
    path = _write_csv(tmp_path / "sets.csv", [t1, t2], with_set=True)
    assert main(["collapse", path, "--json", "--bootstrap", "4"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert [s["set"] for s in out["sets"]] == ["a", "b"]
    assert out["sets"][1]["B"] == pytest.approx(0.5, rel=0.05)


@pytest.mark.parametrize("content, message", [
    ("N,f,m2\n1,0.5,1\n", "missing m2_err"),
    ("N,f,m2,m2_err\n1000,0.5,abc,0.1\n", "line 2: m2: expected a number, got 'abc'"),
    ("N,f,m2,m2_err\n1000,0.5,nan,0.1\n", "line 2: m2: expected a finite number"),
    ("N,f,m2,m2_err\n1000,0.5,1.0\n", "line 2: m2_err: expected a number"),
    ("N,f,m2,m2_err\n1000,0.5,1.0,0.1\n1000,0.6,1.0,0.1\n", "table: expected at least 2 sizes"),
    ("", "empty file"),
])
def test_cli_bad_tables_exit_2(tmp_path, capsys, content, message):
    path = tmp_path / "bad.csv"
    path.write_text(content)
    assert main(["collapse", str(path)]) == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1


def test_cli_window_without_data_exit_2(tmp_path, exact, capsys):
    path = _write_csv(tmp_path / "t.csv", [exact])
    assert main(["collapse", path, "--window", "1e-6", "--bootstrap", "0", "--collapse-only"]) == 2
    err = capsys.readouterr().err
    assert "window" in err and err.count("\n") == 1
    # the full analysis runs what it can and says why the collapse could not
    assert main(["collapse", path, "--window", "1e-6", "--bootstrap", "8", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    col = [e for e in out["estimators"] if e["name"] == "collapse"]
    assert col and all(not e["available"] and "window" in e["reason"] for e in col)
    assert out["converged"] is False and out["collapse"] is None
    assert main(["collapse", str(tmp_path / "nope.csv")]) == 2
    assert "expected an existing file, got" in capsys.readouterr().err


def test_correction_to_scaling_recovers_amplitude(exact):
    c = 1 + 3.0 * exact.sizes[:, None] ** -0.4
    corrected = M2Table(f=exact.f, sizes=exact.sizes, m2=exact.m2 * c, m2_err=exact.m2_err * c)
    naive = scaling.fit_collapse(corrected, systematics=False)
    fit = scaling.fit_collapse(corrected, systematics=False, omega=0.8)
    assert abs(naive.phi - 0.9) > 0.03  # the naive fit is visibly biased
    assert fit.phi == pytest.approx(0.9, abs=0.01) and fit.nu == pytest.approx(1.4, abs=0.03)
    assert fit.correction == pytest.approx(3.0, rel=0.1) and fit.omega == 0.8
    with pytest.raises(InvalidInputError, match="omega: expected a finite number in \\(0"):
        scaling.fit_collapse(corrected, omega=-1.0)


def test_fc_range_ignores_samples_that_never_span(exact):
    # one sample of the largest size never spans (NaN): the f_c search must stay local, not the whole grid
    spans = tuple(np.array([1.29, 1.31, 1.30]) for _ in exact.sizes)
    clean = M2Table(f=exact.f, sizes=exact.sizes, m2=exact.m2, m2_err=exact.m2_err, f_span=spans)
    holed = M2Table(f=exact.f, sizes=exact.sizes, m2=exact.m2, m2_err=exact.m2_err,
                    f_span=spans[:-1] + (np.array([1.29, np.nan, 1.31, 1.30]),))
    lo, hi, _ = scaling._fc_range(holed, 0)
    assert (lo, hi) == scaling._fc_range(clean, 0)[:2]
    assert exact.f[0] < lo < 1.3 < hi < exact.f[-1]


def test_universal_bootstrap_replicas_restart_from_a_local_grid(noisy):
    f2 = np.linspace(0.7, 2.3, 161)
    other = synthetic_table(samples=80, sizes=(1000, 4000, 16000), f=f2, f_c=1.5, amp_x=1.7, amp_y=0.6, rng=4,
                            set_name="two")
    u = scaling.fit_universal([noisy, other], bootstrap=4, rng=1)
    assert u.bootstrap.shape[0] == 4 and np.isfinite(u.nu_err) and u.nu_err > 0
    # the restart point is never worse than the central fit on the replica, and it moves for some replica
    tables = [noisy, other]
    data = scaling._Curves(tables, 0, scaling.ERR_FLOOR)
    phi, a = u.phi, 0.5 / u.nu
    p = np.concatenate([[phi, a], u.f_c, np.log(u.amp_x[1:]), np.log(u.amp_y[1:])])
    steps = np.concatenate([[0.05, 0.03], [0.02, 0.02], np.full(2, 0.1)])
    gens = [scaling._replicas(t, 0, 6, np.random.default_rng(7))[0] for t in tables]
    owner = data.owner
    moved = 0
    for parts in zip(*gens):
        m2 = np.concatenate(parts)
        start = scaling._joint_local_start(data, m2, 2, 0, scaling.DEFAULT_X_MAX, None, p, steps)
        _, _, fc, ax, by = scaling._unpack(p, 2, 0)
        mask = np.abs(data.x(a, fc[owner], ax[owner])) <= scaling.DEFAULT_X_MAX

        def s(q):
            t, c = data.sum_quality(m2, q[0], q[1], fc[owner], ax[owner], by[owner], scaling.DEFAULT_X_MAX, mask)
            return t / c
        assert s(start) <= s(p)
        moved += not np.array_equal(start, p)
    assert moved > 0


def test_fit_stays_in_the_search_boxes_on_a_small_noisy_ensemble(tmp_path):
    # A small ensemble (6 packings of 600 grains, 4 sizes) like the one that once sent the polish
    # to nu = 12.6 and f_c = 2.6, in the tail where m2 ~ 0 collapses trivially.
    from forcechains import io
    from forcechains.data import build_ensemble
    from forcechains.scaling import NU_BOX, PHI_BOX, _fc_range

    path = build_ensemble(tmp_path / "small.h5", sets=({"law": "hertz", "pressure": 1e-2, "polydispersity": 0.2},),
                          n_particles=600, count=6, levels=4, seed=2006)
    with io.open_store(path) as f:
        table = io.read_tables(f)["hertz_p1e-02_d0.20_n600"]
    fit = scaling.fit_collapse(table, bootstrap=0, systematics=False)
    lo, hi, _ = _fc_range(table, 0)
    assert NU_BOX[0] <= fit.nu <= NU_BOX[1] and PHI_BOX[0] <= fit.phi <= PHI_BOX[1]
    assert lo <= fit.f_c <= hi


def _scipy_nelder_mead(fn, x0, steps):
    """The reference: scipy's Nelder-Mead with the polish's simplex and stopping rules."""
    from scipy.optimize import minimize

    n = len(x0)
    simplex = np.vstack([x0] + [x0 + np.eye(n)[i] * steps[i] for i in range(n)])
    res = minimize(fn, x0, method="Nelder-Mead", options=dict(
        initial_simplex=simplex, xatol=scaling._NM_XATOL, fatol=scaling._NM_FATOL,
        maxiter=scaling._NM_ITERATIONS * n, maxfev=scaling._NM_EVALUATIONS * n))
    return res.x, res.fun


@pytest.mark.parametrize("omega, shift", [(None, False), (1.5, False), (1.5, True), ("joint", False)])
def test_numba_nelder_mead_follows_scipy(noisy, omega, shift):
    """The polish kernel takes scipy's Nelder-Mead steps: the same minimum of the same objective."""
    if omega == "joint":  # two sets: phi, a, two f_c, log A and log B of the second set
        other = synthetic_table(samples=80, sizes=(1000, 4000, 16000), f=np.linspace(0.5, 2.1, 161), rng=4)
        data = scaling._Curves([noisy, other], 0, scaling.ERR_FLOOR)
        obj = scaling._Objective(data, data.m2, scaling.DEFAULT_X_MAX, data.height_mask(0.3), 10, ref=0)
        x0, steps = np.array([0.85, 0.33, 1.25, 1.28, 0.1, -0.1]), np.array([0.05, 0.02, 0.02, 0.02, 0.1, 0.1])
    else:
        data = scaling._Curves([noisy], 0, scaling.ERR_FLOOR)
        obj = scaling._Objective(data, data.m2, scaling.DEFAULT_X_MAX, data.height_mask(0.3), 10, omega, (0.5, 2.0), shift)
        x0 = np.array([0.85, 0.33, 1.25] + ([0.1] if omega else []) + ([0.0] if shift else []))
        steps = np.array([0.05, 0.02, 0.02] + ([0.5] if omega else []) + ([0.5] if shift else []))
    x, s = obj.minimise(x0, steps)
    x_ref, s_ref = _scipy_nelder_mead(obj, x0, steps)
    assert np.isfinite(s) and s < obj(x0)
    np.testing.assert_allclose(x, x_ref, rtol=0, atol=1e-9)
    assert s == pytest.approx(s_ref, rel=1e-12)
