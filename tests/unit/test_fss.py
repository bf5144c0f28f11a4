"""The finite-size-scaling analysis (forcechains.fss): estimators, drift, combination, CLI."""
import dataclasses
import json

import numpy as np
import pytest

from forcechains import fss, scaling
from forcechains.bench.collapse import scaling_function
from forcechains.cli import main
from forcechains.errors import InvalidInputError
from forcechains.io.sweeps import write_m2_tables
from forcechains.records import M2Table
from forcechains.sources.percolation import percolation_table


@pytest.fixture(scope="module")
def perc():
    return percolation_table("triangular", (8, 12, 16, 24), 150, seed=5, f_grid=np.linspace(0.8, 1.9, 111))


@pytest.fixture(scope="module")
def analysis(perc):
    return fss.analyse(perc, bootstrap=24, rng=1, compare=["4/3", "1.6"], corrections=False)


def test_power_fits_recover_a_known_correction_to_scaling():
    n = np.array([500.0, 1000, 2000, 4000, 8000, 16000])
    kappa, omega, amp, corr = 0.375, 1.5, 0.8, -8.0
    y = amp * n ** -kappa * (1 + corr * n ** (-omega / 2))
    e = 0.01 * y
    k, coef, chi2, dof = fss._power_fits(n, y, e, np.zeros(6, np.int64), "power", omega, -1.0)
    assert k[0] == pytest.approx(kappa, abs=1e-4) and chi2[0] < 1e-6 and dof == 3
    assert coef[0, 0] == pytest.approx(amp, rel=1e-3) and coef[0, 1] / coef[0, 0] == pytest.approx(corr, rel=1e-2)
    naive, _, chi_naive, _ = fss._power_fits(n, y, e, np.zeros(6, np.int64), "power", None, -1.0)
    assert abs(naive[0] - kappa) > 0.01  # without the correction the exponent is biased
    # y = f_c + b N^-kappa: the offset form gives f_c and kappa
    f = 1.3 + 0.4 * n ** -0.375
    k, coef, _, _ = fss._power_fits(n, f, np.full(6, 1e-5), np.zeros(6, np.int64), "offset")
    assert k[0] == pytest.approx(0.375, abs=1e-3) and coef[0, 0] == pytest.approx(1.3, abs=1e-5)


def test_model_average_weighs_by_akaike_and_spreads_the_models():
    models = [dict(value=1.0, stat=0.1, aic=2.0), dict(value=2.0, stat=0.2, aic=2.0 + 2 * np.log(3)),
              dict(value=9.0, stat=0.1, aic=np.nan)]  # the last one has no degree of freedom
    value, stat, sys, w = fss._model_average(models)
    assert w == pytest.approx([0.75, 0.25, 0.0])
    assert value == pytest.approx(1.25) and stat == pytest.approx(np.sqrt(0.75 * 0.01 + 0.25 * 0.04))
    assert sys == pytest.approx(np.sqrt(0.75 * 0.25 ** 2 + 0.25 * 0.75 ** 2))
    assert np.isnan(fss._model_average([dict(value=1.0, stat=np.nan, aic=1.0)])[0])


def test_estimators_use_every_size_that_their_law_describes():
    # an observable that is an exact power law beyond noise: the smallest sizes are not thrown away
    n = np.array([500.0, 1000, 2000, 4000, 8000, 16000])
    rng = np.random.default_rng(4)
    base = 0.5 * n ** 0.45

    class Obs:
        def __init__(self, y):
            self.peak_height = y

    central = Obs(base * (1 + 0.01 * rng.standard_normal(6)))
    reps = [Obs(central.peak_height * (1 + 0.01 * rng.standard_normal(6))) for _ in range(200)]
    table = M2Table(f=np.arange(3.0), sizes=n, m2=np.ones((6, 3)), m2_err=np.ones((6, 3)))
    spec = next(sp for sp in fss._specs(1.0) if sp.name == "peak_height")
    (est,) = fss._run_spec(spec, table, np.zeros(6, np.int64), central, reps)
    weights = [r["weight"] for r in est.drift if r.get("form") == "power law"]
    assert weights[0] == max(weights) and sum(weights) == pytest.approx(1.0)
    assert est.value == pytest.approx(0.45, abs=3 * est.total) and est.stat < 0.01
    # a slow correction (small omega) mimics a change of exponent: its move is part of the error
    moves = [abs(c["value"] - est.value) for c in est.corrections if c["accepted"]]
    assert moves and est.sys >= max(moves) > est.stat
    # a size far off the law moves the weight to the ranges without it
    central.peak_height = central.peak_height * np.array([1.3, 1, 1, 1, 1, 1])
    (est,) = fss._run_spec(spec, table, np.zeros(6, np.int64), central, reps)
    weights = [r["weight"] for r in est.drift if r.get("form") == "power law"]
    assert weights[0] < 1e-6 and est.value == pytest.approx(0.45, abs=3 * est.total)


@pytest.mark.timeout(300)
def test_synthetic_table_with_a_known_correction_is_covered():
    # m2 = N^phi M(x + N^-1/2)(1 + 2 N^-1/2): seeds 21 ... 26 all lie within 1.5 total sigma (one runs here)
    from forcechains.bench.collapse import synthetic_table

    truth = dict(phi=0.9, nu=1.4, fc=1.3)
    grid = np.linspace(0.5, 2.1, 161)
    noiseless = synthetic_table(sizes=(1000, 16000), samples=0, f=grid, omega=1.0, correction=2.0)
    plain = synthetic_table(sizes=(1000, 16000), samples=0, f=grid)
    assert noiseless.m2[0].max() / plain.m2[0].max() == pytest.approx(1 + 2.0 / np.sqrt(1000))
    for seed in (22,):
        table = synthetic_table(sizes=(1000, 2000, 4000, 8000, 16000), samples=200, rng=seed, spread=0.6, f=grid,
                                omega=1.0, correction=2.0, shift_correction=1.0)
        a = fss.analyse(table, bootstrap=30, rng=0)
        for q, exact in truth.items():
            assert abs(getattr(a, q) - exact) <= 2 * a.total(q), (seed, q, getattr(a, q), a.total(q))


def test_collapse_with_amplitude_and_shift_corrections_recovers_them():
    f = np.linspace(0.3, 2.3, 401)
    sizes = np.array([500.0, 1000, 2000, 4000, 8000, 16000])
    phi, nu, fc, omega, c, d = 0.9, 1.4, 1.3, 1.0, 2.0, 3.0
    x = (f[None, :] - fc) * sizes[:, None] ** (0.5 / nu) + d * sizes[:, None] ** (-omega / 2)
    m2 = sizes[:, None] ** phi * scaling_function(x) * (1 + c * sizes[:, None] ** (-omega / 2))
    table = M2Table(f=f, sizes=sizes, m2=m2, m2_err=0.01 * m2)
    fit = scaling.fit_collapse(table, systematics=False, omega=omega, shift=True)
    assert fit.phi == pytest.approx(phi, abs=0.01) and fit.nu == pytest.approx(nu, abs=0.03)
    assert fit.f_c == pytest.approx(fc, abs=0.003)
    assert fit.correction == pytest.approx(c, rel=0.15) and fit.shift == pytest.approx(d, rel=0.15)
    with pytest.raises(InvalidInputError, match="shift"):
        scaling.fit_collapse(table, shift=True)


def test_analysis_reports_every_estimator(analysis):
    d = analysis.to_dict()
    names = {(e["name"], e["quantity"]) for e in d["estimators"]}
    assert {("span_width", "nu"), ("span_slope", "nu"), ("span_shift", "fc"), ("span_crossing", "fc"),
            ("peak_height", "phi"), ("span_mass", "phi"), ("collapse", "nu"), ("collapse", "phi"),
            ("collapse", "fc")} <= names
    for e in d["estimators"]:
        assert (e["available"] and e["error"] > 0) or e["reason"], e
    for q in ("phi", "nu", "fc"):
        assert np.isfinite(d[q]) and d[f"{q}_total_err"] >= d[f"{q}_err"] > 0
        assert d[f"{q}_total_err"] == pytest.approx(np.hypot(d[f"{q}_err"], d[f"{q}_sys"]))
    # the drift: every contiguous size range of the collapse, with its errors
    assert [(r["n_min"], r["n_max"]) for r in d["drift"]][:3] == [(192.0, 1728.0), (432.0, 1728.0), (768.0, 1728.0)]
    assert d["compare"][0]["reference"] == pytest.approx(4 / 3)
    assert d["compare"][0]["sigma"] == pytest.approx(abs(d["nu"] - 4 / 3) / d["nu_total_err"])
    assert isinstance(d["converged"], bool) and (d["converged"] == (not d["diagnostics"]))


def test_analysis_is_deterministic(perc, analysis):
    again = fss.analyse(perc, bootstrap=24, rng=1, compare=["4/3", "1.6"], corrections=False)
    assert again.to_dict() == analysis.to_dict()


def test_final_estimate_combines_the_available_estimators(analysis):
    for q in ("phi", "nu", "fc"):
        use = [e for e in analysis.estimates if e.quantity == q and e.ok]
        w = np.array([1 / e.total ** 2 for e in use])
        assert getattr(analysis, q) == pytest.approx(np.sum(w * [e.value for e in use]) / w.sum())
        assert analysis.total(q) >= min(e.total for e in use) - 1e-12  # correlated: never below the best


def test_table_without_spanning_data_says_why(perc):
    bare = M2Table(f=perc.f, sizes=perc.sizes, m2=perc.m2, m2_err=perc.m2_err, samples=perc.samples, groups=perc.groups)
    a = fss.analyse(bare, bootstrap=8, corrections=False)
    span = [e for e in a.estimates if e.name.startswith("span_")]
    assert span and all(not e.ok and "spanning" in e.reason for e in span)
    assert any(e.ok for e in a.estimates if e.name == "peak_height")


def test_span_mass_reads_phi_through_hyperscaling(perc, analysis):
    (e,) = [e for e in analysis.estimates if e.name == "span_mass"]
    assert e.ok and e.quantity == "phi"
    # the spanning cluster's mean mass grows as N^{(1 + phi)/2}: on the table's own two largest sizes
    mass = [np.nanmean(s) for s in perc.s_span[-2:]]
    pair = 2 * np.log(mass[1] / mass[0]) / np.log(perc.sizes[-1] / perc.sizes[-2]) - 1
    two = [r for r in e.drift if r.get("form") == "power law" and r["n_min"] == perc.sizes[-2]]
    assert two[0]["value"] == pytest.approx(pair, rel=1e-6)
    without = dataclasses.replace(perc, s_span=None)
    a = fss.analyse(without, bootstrap=8, corrections=False)
    (e,) = [e for e in a.estimates if e.name == "span_mass"]
    assert not e.ok and "s_span" in e.reason


def test_table_of_means_is_never_converged(perc):
    means = M2Table(f=perc.f, sizes=perc.sizes, m2=perc.m2, m2_err=perc.m2_err)
    a = fss.analyse(means, bootstrap=6, corrections=False)
    assert not a.converged and any("per-sample" in m for m in a.diagnostics)
    ok = {(e.name, e.quantity) for e in a.estimates if e.ok}
    assert {("peak_height", "phi"), ("collapse", "nu")} <= ok and not any(n.startswith("span_") for n, _ in ok)


def test_bad_input(perc):
    with pytest.raises(InvalidInputError, match="at least 2 sizes"):
        fss.analyse(fss.subset(perc, [2]))
    with pytest.raises(InvalidInputError, match="4/3"):
        fss.parse_reference("four thirds")
    assert fss.parse_reference("4/3") == pytest.approx(4 / 3)


def test_subset_keeps_every_per_size_field(perc):
    sub = fss.subset(perc, [1, 3])
    assert sub.sizes.tolist() == [perc.sizes[1], perc.sizes[3]]
    assert np.array_equal(sub.samples[1], perc.samples[3]) and np.array_equal(sub.f_span[0], perc.f_span[1])
    assert np.array_equal(sub.m2, perc.m2[[1, 3]]) and np.array_equal(sub.aspect, perc.aspect[[1, 3]])
    assert sub.periodic.tolist() == [True, True]


def test_split_units_gives_disjoint_ensembles_that_add_up(perc):
    parts = fss.split_units(perc, 3)
    for q in range(perc.sizes.shape[0]):
        groups = [p.groups[q] for p in parts]
        assert sum(g.size for g in groups) == perc.groups[q].size
        assert len(set(np.concatenate(groups).tolist())) == perc.groups[q].size  # disjoint, all used
        # the parts' means, weighted by their samples, give the whole table's mean
        mean = sum(p.m2[q] * p.samples[q].shape[0] for p in parts) / perc.samples[q].shape[0]
        assert np.allclose(mean, perc.m2[q])
        assert np.array_equal(np.sort(np.concatenate([p.f_span[q] for p in parts])), np.sort(perc.f_span[q]))
        assert np.array_equal(np.sort(np.concatenate([p.s_span[q] for p in parts])), np.sort(perc.s_span[q]))
    assert parts[0].aspect.tolist() == perc.aspect.tolist()
    with pytest.raises(InvalidInputError, match="parts"):
        fss.split_units(perc, 151)


def test_cli_json_and_text(tmp_path, perc, capsys):
    path = str(tmp_path / "perc.h5")
    write_m2_tables(path, perc)
    assert main(["collapse", path, "--json", "--bootstrap", "8", "--compare", "4/3", "1.6"]) == 0
    out = json.loads(capsys.readouterr().out)
    for key in ("phi", "nu", "fc", "phi_total_err", "nu_total_err", "fc_total_err", "converged", "estimators",
                "drift", "compare", "quality", "collapse"):
        assert key in out
    assert [c["reference"] for c in out["compare"]] == pytest.approx([4 / 3, 1.6])
    assert main(["collapse", path, "--bootstrap", "8", "--compare", "4/3"]) == 0
    text = capsys.readouterr().out
    assert "final estimate" in text and "span_width" in text and "total sigma away" in text
    assert main(["collapse", path, "--compare", "x"]) == 2
    assert "compare" in capsys.readouterr().err


def test_few_independent_units_are_not_converged(perc):
    few = M2Table(f=perc.f, sizes=perc.sizes, m2=perc.m2, m2_err=perc.m2_err, samples=perc.samples,
                  groups=tuple(np.arange(s.shape[0]) % 5 for s in perc.samples), f_span=perc.f_span)
    a = fss.analyse(few, bootstrap=8, corrections=False)
    assert not a.converged and any("only 5 independent units" in m for m in a.diagnostics)


def test_two_sizes_are_never_converged(perc):
    a = fss.analyse(fss.subset(perc, [2, 3]), bootstrap=8, corrections=False)
    assert not a.converged and any("only 2 sizes" in m for m in a.diagnostics)


def test_collapse_only_says_when_shapes_are_mixed(tmp_path, perc, capsys):
    import dataclasses

    mixed = dataclasses.replace(perc, periodic=np.array([False, True, False, True]))
    path = str(tmp_path / "mixed.h5")
    write_m2_tables(path, mixed)
    assert main(["collapse", path, "--collapse-only", "--bootstrap", "2", "--json"]) == 0
    notes = json.loads(capsys.readouterr().out)["notes"]
    assert notes and "mix shape families" in notes[0]


def test_merge_pools_sizes_of_one_shape_and_keeps_units_apart(perc):
    a, b = fss.subset(perc, [0, 1, 2]), fss.subset(perc, [1, 2, 3])
    merged = fss.merge([a, b], "series")
    assert merged.set_name == "series"
    assert np.allclose(merged.sizes, perc.sizes)  # sizes 1 and 2 pooled: equal N, equal shape
    for q, n in enumerate([1, 2, 2, 1]):
        assert merged.samples[q].shape[0] == n * perc.samples[q].shape[0]
    units_a, units_b = set(a.groups[1].tolist()), set(merged.groups[1].tolist()) - set(a.groups[1].tolist())
    assert units_a and units_b and units_a.isdisjoint(units_b)  # b's units got an offset
    assert np.allclose(merged.m2[1], perc.m2[1])  # the same samples twice: the same mean
    # an open copy of size 3 is another family: not pooled with the periodic size 3
    open3 = dataclasses.replace(fss.subset(perc, [3]), periodic=np.array([False]), sizes=perc.sizes[3:] * 0.98)
    m = fss.merge([perc, open3], "s")
    assert len(m.sizes) == len(perc.sizes) + 1 and sorted(m.periodic.tolist()) == [False] + [True] * len(perc.sizes)


def test_merge_keeps_tables_without_groups_apart(perc):
    bare = dataclasses.replace(perc, groups=None)
    m = fss.merge([bare, bare], "x")
    assert all(len(set(g.tolist())) == g.shape[0] for g in m.groups)  # every sample its own unit


def test_merge_refuses_tables_it_cannot_pool(perc):
    with pytest.raises(InvalidInputError, match="per-sample"):
        fss.merge([perc, M2Table(f=perc.f, sizes=perc.sizes, m2=perc.m2, m2_err=perc.m2_err)], "x")
    other = M2Table(f=perc.f[:-1], sizes=perc.sizes, m2=perc.m2[:, :-1], m2_err=perc.m2_err[:, :-1],
                    samples=tuple(s[:, :-1] for s in perc.samples), groups=perc.groups)
    with pytest.raises(InvalidInputError, match="threshold grid"):
        fss.merge([perc, other], "x")


def test_universal_analysis_combines_the_sets_own_estimates(perc):
    """Two independent percolation tables: the exponents are the inverse-variance mean of the
    sets' own analyses; the joint collapse gives the amplitudes; the CLI prints the same."""
    other = percolation_table("triangular", (8, 12, 16, 24), 150, seed=6, f_grid=perc.f)
    other = dataclasses.replace(other, set_name="other")
    u = fss.analyse_universal([perc, other], bootstrap=8, rng=1, compare=["4/3"])
    own = [fss.analyse(t, bootstrap=8, rng=1) for t in (perc, other)]
    for q in ("phi", "nu"):
        w = np.array([1 / a.total(q) ** 2 for a in own])
        v = np.array([getattr(a, q) for a in own])
        assert getattr(u, q) == pytest.approx(np.sum(w * v) / w.sum())
        assert u.total(q) >= 1 / np.sqrt(w.sum()) - 1e-12  # widened by the Birge ratio only
    assert u.compare[0]["sigma"] == pytest.approx(abs(u.nu - 4 / 3) / u.total("nu"))
    d = u.to_dict()
    assert d["collapse_nu"] == u.fit.nu and [s["set"] for s in d["sets"]] == [perc.set_name, "other"]
    assert d["sets"][1]["nu_own"] == pytest.approx(own[1].nu)
    with pytest.raises(InvalidInputError, match="at least 2 sets"):
        fss.analyse_universal([perc])
