"""The explorer's state and views without a browser: selections, bad files, colour and width rules."""
from __future__ import annotations

import h5py
import numpy as np
import pytest

from forcechains.explorer.colours import PALETTE, cluster_colours
from forcechains.explorer.state import ExplorerState
from forcechains.explorer.views import bond_columns, collapse_data, step_columns
from forcechains.records import ContactNetwork


def test_missing_file_gives_message_not_exception(tmp_path):
    s = ExplorerState(str(tmp_path / "nope.h5"))
    assert s.ensemble is None
    assert s.message == f"input: expected an existing file, got {str(tmp_path / 'nope.h5')!r}"


def test_foreign_and_garbage_files(tmp_path):
    foreign = tmp_path / "foreign.h5"
    with h5py.File(foreign, "w") as f:
        f.attrs["schema"] = "gsd"
    garbage = tmp_path / "garbage.h5"
    garbage.write_bytes(b"not hdf5" * 100)
    s = ExplorerState(str(foreign))
    assert "got schema 'gsd'" in s.message
    assert s.load(str(garbage)) is False
    assert "expected a forcechains HDF5 file" in s.message and "garbage.h5" in s.message


def test_empty_store_says_what_is_missing(tmp_path):
    from forcechains.io import open_store

    path = tmp_path / "empty.h5"
    with open_store(path, "a"):
        pass
    s = ExplorerState(str(path))
    assert s.message.endswith("expected packings or m2 tables, got neither")


def test_cluster_colours_rules():
    labels = np.array([-1, 0, 0, 3, 1, -1, 1, 2, 0])
    c = cluster_colours(labels)
    assert c.dtype == np.int32
    np.testing.assert_array_equal(c == 0, labels < 0)  # below threshold
    np.testing.assert_array_equal(c == 1, labels == 0)  # the largest cluster (most bonds)
    assert np.all(c[labels > 0] >= 2) and c.max() < len(PALETTE)
    assert c[4] == c[6]  # one cluster, one colour
    # the colour of a cluster does not depend on the other clusters
    np.testing.assert_array_equal(cluster_colours(np.array([0, 0, 0, 5]))[3], cluster_colours(np.array([0, 0, 0, 0, 5, 5, 9]))[5])
    np.testing.assert_array_equal(cluster_colours(np.full(4, -1)), 0)


def test_bond_columns_width_proportional_to_force_and_branch_used():
    net = ContactNetwork(
        n_nodes=3, i=[0, 1, 0], j=[1, 2, 2], force=[2.0, 1.0, 3.0],
        branch=[[1.0, 0.0], [0.0, 1.0], [-0.5, 0.5]],
        positions=[[0.0, 0.0], [1.0, 0.0], [9.5, 0.5]], radii=[0.5, 0.5, 0.5], box=[10.0, 10.0], periodic=True,
    )
    cols = bond_columns(net, scale=2.0)
    np.testing.assert_array_equal(cols["bond"], [1, 0, 2])  # weakest drawn first
    np.testing.assert_allclose(cols["w"], 2.0 * np.array([1.0, 2.0, 3.0]) / 2.0)
    # the wrapped bond 0-2 is drawn along its minimum-image branch, not across the cell
    assert cols["x1"][2] == pytest.approx(-0.5) and cols["y1"][2] == pytest.approx(0.5)


def test_step_and_collapse_columns():
    c = step_columns([3.0, 2.0, 1.0], [0.0, 0.5, 0.2])
    np.testing.assert_array_equal(c["f"], [0.0, 1.0, 2.0, 3.0])
    np.testing.assert_array_equal(c["m2"], [0.2, 0.5, 0.0, 0.0])
    x = np.array([0.3, 0.1, -1.0, 2.0])
    y = np.array([1.0, 2.0, 3.0, 4.0])
    points, lines = collapse_data(x, y, 0.1 * y, np.array([0, 0, 1, 1]), 2)
    np.testing.assert_array_equal(points["x"], [0.1, 0.3, -1.0, 2.0])  # sorted in x within each size
    np.testing.assert_allclose(points["hi"] - points["lo"], [0.4, 0.2, 0.6, 0.8])
    np.testing.assert_array_equal(lines["ys"][1], [3.0, 4.0])


@pytest.fixture(scope="module")
def small_ensemble(tmp_path_factory):
    from forcechains.data import build_ensemble

    path = tmp_path_factory.mktemp("state") / "e.h5"
    return build_ensemble(path, sets=({"law": "hertz", "pressure": 1e-2, "polydispersity": 0.2},),
                          n_particles=128, count=3, levels=2, seed=5)


def test_selection_follows_file(small_ensemble):
    from forcechains.network import LabelIndex

    s = ExplorerState(str(small_ensemble))
    assert s.message == ""
    assert s.sample == 0 and s.param.sample.objects == [0, 1, 2]
    assert s.param.level.objects == [0, 1]
    s.level = 1
    assert s.param.piece.objects == [0, 1]
    s.piece = 1
    net = s.network()
    assert not net.periodic
    colours, summary, kept = s.clusters_at(0.8)
    li = LabelIndex(net)
    assert summary == li.summary(0.8)
    np.testing.assert_array_equal(colours, cluster_colours(li.labels(0.8)))
    assert kept == int(np.count_nonzero(net.force / net.force.mean() > 0.8))
    s.level = 0
    assert s.piece == 0 and s.network().periodic
    assert s.size_index() == len(s.table().sizes) - 1


def _after_step(f_points, values, f):
    """The value Bokeh's step(mode="after") draws at f: point i holds on [f_i, f_(i+1))."""
    return np.asarray(values)[np.searchsorted(f_points, f, side="right") - 1]


def test_drawn_sample_step_equals_m2_on_grid(small_ensemble):
    from forcechains.network import m2_on_grid

    s = ExplorerState(str(small_ensemble))
    sw = s.sample_sweep()
    c = step_columns(sw.thresholds, sw.observable())
    t = np.sort(sw.thresholds)
    between = np.concatenate(([0.5 * t[0]], 0.5 * (t[:-1] + t[1:]), [t[-1] + 1.0]))
    expected = m2_on_grid(sw, between)
    assert np.count_nonzero(np.diff(expected)) > 3  # the curve really steps
    np.testing.assert_array_equal(_after_step(c["f"], c["m2"], between), expected)


def test_app_cli_refuses_bad_port(capsys):
    from forcechains.cli import main

    assert main(["app", "--port", "70000", "--no-show"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["forcechains: error: --port: expected an integer <= 65535, got 70000"]


def test_default_ensemble_is_readable():
    from forcechains.data import default_ensemble

    import h5py

    path = default_ensemble(progress=False)
    s = ExplorerState(path)
    assert s.message == ""
    # the full study (docs/reproduce.md): 8 MD sets with one 10,000-grain packing each, 14 tables
    assert len(s.ensemble.packing_sets) == 8 and set(s.ensemble.packing_sets) < set(s.ensemble.tables)
    assert len(s.ensemble.tables) == 14
    assert all(len(s.ensemble.tables[n].sizes) == 5 for n in s.ensemble.packing_sets)
    with h5py.File(path, "r") as f:  # the first screen starts at the stored estimate of the package's analysis
        est = dict(f[f"estimates/{s.set_name}"].attrs)
    assert (s.phi, s.nu, s.f_c) == pytest.approx((est["phi"], est["nu"], est["f_c"]))


def test_app_check_mode(capsys, tmp_path):
    from forcechains.cli import main

    assert main(["app", "--check"]) == 0
    out = capsys.readouterr().out
    assert "clusters" in out and "S = " in out
    # the collapse line names the estimator's shape family and its S, as the page does
    from forcechains import fss, scaling
    from forcechains.data import SHIPPED
    from forcechains.explorer.state import ExplorerState

    s = ExplorerState(str(SHIPPED))
    table = s.table()
    label, idx = fss.collapse_family(table)
    want = scaling.quality(fss.subset(table, idx), s.phi, s.nu, s.f_c, x_max=s.x_max)
    ns = ", ".join(f"{n:.0f}" for n in table.sizes[idx])
    assert f"{label}, {len(idx)} of {len(table.sizes)} sizes, N = {ns}; S = {want:.4g}" in out
    assert main(["app", str(tmp_path / "missing.h5"), "--check"]) == 2
    assert "expected an existing file" in capsys.readouterr().err


def test_force_histograms_of_a_set():
    import numpy as np

    from forcechains.data import default_ensemble

    s = ExplorerState(default_ensemble(progress=False))
    edges, density, n = s.ensemble.force_histogram(s.set_name, np.linspace(0, 6, 61))
    assert n == 1 and np.sum(density * np.diff(edges)) == pytest.approx(1.0, abs=1e-3)  # F/<F> < 6 for all bonds
    assert s.ensemble.force_histogram(s.set_name, np.linspace(0, 6, 61), component="tangential") is None  # frictionless


def test_bad_file_after_good_file_clears_the_views(small_ensemble, tmp_path):
    from forcechains.explorer.app import Explorer

    app = Explorer(str(small_ensemble))
    assert app.bonds is not None and app.packing_pane.visible
    missing = str(tmp_path / "missing.h5")
    app.open(missing)
    assert app.state.ensemble is None and app.bonds is None and not app.packing_pane.visible
    assert app.alert.visible and app.alert.object == f"input: expected an existing file, got {missing!r}"
    assert len(app.m2_data["sample_f"]) == 0 and app.collapse_pane.object is None
    app.state.threshold = 1.1  # must not touch the forgotten file
    assert app.alert.object == f"input: expected an existing file, got {missing!r}"
    app.open(str(small_ensemble))  # and a good file opens again
    assert app.bonds is not None and not app.alert.visible


def test_fit_is_forgotten_on_load_and_a_stale_result_dropped(small_ensemble):
    from forcechains.explorer.app import Explorer
    from forcechains.data import default_ensemble

    app = Explorer(str(default_ensemble(progress=False)))
    s = app.state
    request = s.fit_request()
    fit = s.run_fit(request=request)
    app._finish_fit(request, fit, None, 0, 0.1)
    assert s.fit is fit and s.phi == pytest.approx(float(fit.phi)) and "auto-fit" in app.fit_pane.object
    other = next(n for n in s.param.set_name.objects if n != s.set_name)
    s.set_name = other  # another set: the fit of the first one is forgotten (its stored estimate shows)
    assert s.fit is None and "auto-fit" not in app.fit_pane.object
    assert "stored estimate" in app.fit_pane.object or app.fit_pane.object == ""
    phi = s.phi
    app._finish_fit(request, fit, None, 0, 0.1)  # a fit started on the first set finishes now
    assert s.fit is None and s.phi == phi and "dropped" in app.fit_pane.object
    assert not app.fit_button.disabled
    request = s.fit_request()
    app._finish_fit(request, s.run_fit(request=request), None, 0, 0.1)
    assert s.fit is not None
    app.open(str(small_ensemble))  # another file: forgotten, and a late result is dropped
    assert s.fit is None and app.fit_pane.object == ""
    app._finish_fit(request, fit, None, 0, 0.1)
    assert s.fit is None and "dropped" in app.fit_pane.object


def test_unexpected_error_in_a_fit_thread_is_shown(small_ensemble, capsys):
    import threading

    from forcechains.explorer.app import Explorer

    app = Explorer(str(small_ensemble))
    finished = threading.Event()
    app._finish_fit = lambda *a, _f=app._finish_fit: (_f(*a), finished.set())

    def broken(**kwargs):
        raise ZeroDivisionError("division by zero\nsecond line")

    app.state.run_fit = broken  # an unexpected failure inside the library call
    app._start_fit(None)
    assert finished.wait(30)
    assert app.fit_pane.object == "fit failed: ZeroDivisionError: division by zero"
    assert not app.fit_button.disabled
    err = capsys.readouterr().err
    assert "Traceback" in err and "forcechains app: error: ZeroDivisionError: division by zero" in err


class _Queue:
    """A preparer that runs nothing until told: stands in for the app's background thread."""

    def __init__(self):
        self.jobs = []

    def __call__(self, work, done):
        self.jobs.append((work, done))

    def finish(self, k):
        work, done = self.jobs[k]
        done(work(), None)


def test_preparation_in_background_drops_stale_results(small_ensemble):
    q = _Queue()
    s = ExplorerState(preparer=q)
    s.load(str(small_ensemble))
    assert len(q.jobs) == 1 and not s.ready and not s.prepared  # sample 0 is being prepared
    q.finish(0)
    assert s.ready and s.prepared and s.network().n_nodes == 128
    s.sample = 1
    s.sample = 2  # switched again before sample 1 was ready
    assert len(q.jobs) == 3 and not s.ready
    q.finish(1)  # the result for sample 1 arrives late: dropped
    assert not s.ready and not s.prepared
    q.finish(2)
    assert s.ready and s.prepared and s.label_index() is s.ensemble.label_index(s.set_name, 2, 0, 0)
    s.level = 1  # a new piece is prepared too; a failure becomes the message
    work, done = q.jobs[-1]
    done(None, "input: something went wrong")
    assert s.message == "input: something went wrong" and not s.prepared


def test_explorer_draws_only_prepared_selections(small_ensemble):
    from forcechains.explorer.app import Explorer

    app = Explorer(str(small_ensemble))  # no server: prepared here, drawn once
    q = _Queue()
    app.state.preparer = q
    drawn = app._drawn
    app.state.sample = 1
    assert app._drawn == drawn and "preparing" in app.preparing.object  # old drawing stays, marked
    q.finish(0)
    assert app._drawn[2] == 1 and app.preparing.object == ""
    assert app.packing.bonds.data["bond"].shape[0] == app.state.network().n_contacts


def _sliders(app):
    """Every FloatSlider of the page that is made from a state parameter, with that parameter."""
    s = app.state
    return [(app.f_slider, "threshold"), (app.phi_slider, "phi"), (app.nu_slider, "nu"), (app.fc_slider, "f_c"),
            (app.xmax_slider, "x_max"), (app.u_phi, "phi"), (app.u_nu, "nu")], s


def test_slider_ranges_are_the_parameters_softbounds(small_ensemble):
    from forcechains.explorer.app import Explorer

    app = Explorer(str(small_ensemble))
    sliders, s = _sliders(app)
    for widget, name in sliders:
        p = s.param[name]
        assert (widget.start, widget.end) == p.get_soft_bounds(), name
        assert widget.step == p.step, name
        lo, hi = p.bounds
        assert lo is None or widget.start >= lo, name
        assert hi is None or widget.end <= hi, name
    # the threshold's range follows the drawn sample's strongest bond; a fit outside the range widens it
    net = s.network()
    assert app.f_slider.end == round(max(1.0, min(float(net.force.max() / net.force.mean()), 8.0)), 2)
    s.show_value("nu", 7.3)
    assert s.nu == 7.3 and s.param.nu.softbounds == (0.3, 9.2)
    assert s.param.phi.softbounds == (0.0, 2.0)  # the class's ranges are untouched
    s.show_value("phi", -0.55)
    for widget, name in sliders:
        assert (widget.start, widget.end) == s.param[name].get_soft_bounds(), name
    assert ExplorerState.param.nu.softbounds == (0.3, 5.0)


def _with_estimates(src, dst, estimates):
    import shutil

    shutil.copy(src, dst)
    with h5py.File(dst, "a") as f:
        for name, attrs in estimates.items():
            g = f.require_group(f"estimates/{name}")
            for k, v in attrs.items():
                g.attrs[k] = v
    return dst


def test_stored_estimates_seed_the_collapse(tmp_path):
    """A file with /estimates/<table>: the sliders start there and the fit panel says so; the
    universal collapse starts with every table that has one."""
    from forcechains.data import DEFAULT_SETS, build_ensemble
    from forcechains.explorer.app import Explorer

    SHIPPED = build_ensemble(tmp_path / "two_sets.h5", sets=DEFAULT_SETS, n_particles=300, count=3, levels=3, seed=1)
    plain = Explorer(str(SHIPPED))
    first, second = plain.state.param.set_name.objects[:2]
    est = {"phi": 0.83, "nu": 1.41, "f_c": 1.37, "x_max": 1.5, "source": "forcechains.fss.analyse, 200 bootstrap"}
    path = _with_estimates(SHIPPED, tmp_path / "with_estimates.h5", {first: est})
    app = Explorer(str(path))
    s = app.state
    assert s.set_name == first and s.estimate == est
    assert (s.phi, s.nu, s.f_c, s.x_max) == (0.83, 1.41, 1.37, 1.5)
    assert (app.phi_slider.value, app.nu_slider.value, app.fc_slider.value, app.xmax_slider.value) == (0.83, 1.41, 1.37, 1.5)
    assert "stored estimate of the package's analysis" in app.fit_pane.object
    assert "forcechains.fss.analyse, 200 bootstrap" in app.fit_pane.object
    assert s.universal_sets == [first, second]  # one table has an estimate: all tables, as without any
    # the other set has none: f_c starts at its m2 peak, as before, and the panel no longer claims an estimate
    s.set_name = second
    assert s.estimate is None and app.fit_pane.object == ""
    table = s.table()
    assert s.f_c == pytest.approx(float(table.f[int(np.argmax(table.m2[-1]))]))
    # without the group: unchanged behaviour (defaults and the m2 peak)
    assert plain.state.estimate is None and plain.fit_pane.object == ""
    assert (plain.state.phi, plain.state.nu, plain.state.x_max) == (0.89, 1.5, 2.0)
    # estimates for both tables: the universal collapse shows those
    both = _with_estimates(SHIPPED, tmp_path / "both.h5", {first: est, second: {**est, "f_c": 1.2, "nu": 9.0}})
    s2 = ExplorerState(str(both))
    assert s2.universal_sets == [first, second] and s2.message == ""
    s2.set_name = second
    assert s2.nu == 9.0 and s2.param.nu.softbounds[1] >= 9.0 and s2.f_c == 1.2


def test_stored_estimate_with_missing_attributes_is_reported(tmp_path):
    from forcechains.data import SHIPPED

    path = _with_estimates(SHIPPED, tmp_path / "bad.h5", {"hertz_p1e-02_d0.20_n2000": {"phi": 0.8, "source": "x"}})
    s = ExplorerState(str(path))
    assert s.ensemble is None
    assert "expected /estimates/hertz_p1e-02_d0.20_n2000 with finite float attributes" in s.message


def test_a_collapse_step_sends_one_update_per_shared_source(small_ensemble):
    """Every size of the collapse draws from two shared sources (lines with the error bars, and
    points): a slider step sends one column update to each, only the columns it changes (a phi
    step the y columns, a nu or f_c step the x columns), whatever the number of sizes; while the
    tab is hidden nothing is sent, and showing the tab sends the missed update."""
    from bokeh.document import Document
    from bokeh.models import ColumnDataSource

    from forcechains.explorer.app import TABS, Explorer

    app = Explorer(str(small_ensemble))  # no server: the sample is prepared here
    doc = Document()
    app.template().server_doc(doc)  # renders the HoloViews panes into the document
    assert len(app.state.table().sizes) >= 2  # more sizes than sources
    fig = next(m for m in doc.models if getattr(m, "name", None) == "collapse" and hasattr(m, "legend"))
    assert fig.xaxis[0].axis_label.startswith("x = (f − f_c)") and fig.yaxis[0].axis_label.startswith("y = N^(−φ)")
    entries = [(item.label.value, {type(r.glyph).__name__ for r in item.renderers}) for item in fig.legend[0].items]
    assert entries == [(f"N = {n:.0f}", {"MultiLine", "Scatter"}) for n in app.state.table().sizes]  # line and points
    events = []
    doc.on_change(events.append)

    def source_updates():
        return [e for e in events if isinstance(getattr(e, "model", None), ColumnDataSource)]

    app._tabs.active = TABS.index("collapse")
    for name, step, columns in (("phi", 0.005, {"ys", "y"}), ("nu", 0.01, {"xs", "x"}), ("f_c", 0.005, {"xs", "x"})):
        events.clear()
        setattr(app.state, name, getattr(app.state, name) + step)
        updates = source_updates()
        assert sorted(e.model.name for e in updates) == ["collapse_lines", "collapse_points"], name
        assert {c for e in updates for c in e.cols} == columns, name
    app._tabs.active = TABS.index("packing")
    events.clear()
    app.state.phi += 0.005
    assert source_updates() == []
    app._tabs.active = TABS.index("collapse")
    assert sorted(e.model.name for e in source_updates()) == ["collapse_lines", "collapse_points"]


def _family_table_file(path):
    """A tables-only file: one table whose halving sizes are three shape families (open 1:1, open
    2:1, periodic 1:1), each m2 = N^phi g(x) with its own scaling function g."""
    from forcechains.io.sweeps import write_m2_tables
    from forcechains.records import M2Table

    phi, nu, f_c = 0.9, 1.4, 1.3
    f = np.linspace(0.5, 2.5, 81)
    sizes = np.array([400.0, 800.0, 1600.0, 3200.0, 6400.0])
    aspect, periodic = np.array([1.0, 2.0, 1.0, 2.0, 1.0]), np.array([False, False, False, False, True])
    shape = {(1.0, False): (1.0, 0.0), (2.0, False): (1.6, 0.4), (1.0, True): (0.6, -0.3)}  # height, offset
    m2 = np.empty((5, f.size))
    for q, n in enumerate(sizes):
        h, x0 = shape[(aspect[q], bool(periodic[q]))]
        m2[q] = n ** phi * h * np.exp(-((f - f_c) * n ** (0.5 / nu) - x0) ** 2 / 8)
    tables = [M2Table(f=f, sizes=sizes, m2=c * m2, m2_err=0.02 * c * m2 + 1e-9, set_name=name, aspect=aspect,
                      periodic=periodic) for name, c in (("three_families", 1.0), ("three_families_b", 2.0))]
    write_m2_tables(path, tables)
    return path, (phi, nu, f_c)


def test_collapse_draws_and_scores_the_estimators_family(tmp_path):
    """S, the drawn collapse, the CSV and the universal collapse use fss.collapse_family's sizes;
    'show all sizes' adds the others, marked, and leaves S alone."""
    from bokeh.document import Document

    from forcechains import fss, scaling
    from forcechains.explorer.app import TABS, Explorer

    path, (phi, nu, f_c) = _family_table_file(tmp_path / "families.h5")
    app = Explorer(str(path))
    s = app.state
    s.param.update(phi=phi, nu=nu, f_c=f_c, x_max=2.0)
    table = s.table()
    label, idx = fss.collapse_family(table)
    assert (s.family().label, s.family().index.tolist()) == (label, idx.tolist()) == ("open 2:1", [1, 3])
    want = scaling.quality(fss.subset(table, idx), phi, nu, f_c, x_max=2.0)
    assert s.quality()[0] == want < 0.1  # the family collapses
    assert scaling.quality(table, phi, nu, f_c, x_max=2.0) > 10  # the families mixed do not
    assert set(s.collapsed()[3].tolist()) == {1, 3}
    doc = Document()
    app.template().server_doc(doc)
    app._tabs.active = TABS.index("collapse")

    def legend():
        fig = [m for m in doc.models if getattr(m, "name", None) == "collapse" and hasattr(m, "legend")][-1]
        return [item.label.value for item in fig.legend[0].items]
    assert legend() == ["N = 800", "N = 3200"]
    assert "open 2:1, 2 of 5 sizes" in app.collapse_note.object
    assert f"S = {want:.4g}" in app.quality_pane.object and "of the open 2:1 family" in app.quality_pane.object
    assert len(app._collapsed_csv().getvalue().splitlines()) == 2 + 2 * len(table.f)
    s.all_sizes = True
    assert legend() == ["N = 400 (not in fit)", "N = 800", "N = 1600 (not in fit)", "N = 3200", "N = 6400 (not in fit)"]
    assert s.quality()[0] == want and f"S = {want:.4g}" in app.quality_pane.object
    assert "not in S or the fit" in app.collapse_note.object
    assert len(app._collapsed_csv().getvalue().splitlines()) == 2 + table.m2.size
    # the universal collapse draws and scores each table's family too
    assert s.universal_sets == ["three_families", "three_families_b"]
    assert [len(p[0]) for p in s.universal_points()] == [2 * len(table.f)] * 2
    assert s.universal_quality() == {"three_families": want, "three_families_b": pytest.approx(want)}


def test_a_table_without_a_family_of_two_sizes_shows_every_size(small_ensemble):
    """Each halving level of a 2-level ensemble is its own shape family: every size is drawn and
    in S (as scaling.quality of the whole table), and the page says the families are mixed."""
    from forcechains import scaling
    from forcechains.explorer.app import Explorer

    app = Explorer(str(small_ensemble))
    s = app.state
    fam = s.family()
    assert fam.label is None and fam.index.tolist() == list(range(len(s.table().sizes)))
    assert s.quality()[0] == scaling.quality(s.table(), s.phi, s.nu, s.f_c, x_max=s.x_max)
    assert "no shape family holds 2 sizes" in app.collapse_note.object
