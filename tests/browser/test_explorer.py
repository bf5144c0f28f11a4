"""The explorer in a real headless chromium, checked against the library's own numbers."""
from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
from playwright.sync_api import expect

from bokeh_js import column, filter_indices, non_background_fraction, slider_value, source_length
from conftest import ROOT, goto_app, js_errors

expect.set_options(timeout=60_000)  # first redraws on a loaded 2-core box can take seconds


def _network(path, level=0, piece=0):
    """The library's contact network of the first packing of the file's first set."""
    from forcechains.contacts import find_contacts
    from forcechains.io import open_store, read_packings
    from forcechains.subsystems import halve

    with open_store(path) as f:
        _, _, packing = next(read_packings(f))
    network = find_contacts(packing)
    return network if level == 0 else halve(network, levels=level + 1)[level][piece]


def _table(path):
    from forcechains.explorer.ensemble import load

    ens = load(path)
    return ens.tables[next(iter(ens.packing_sets))]


def test_loads_with_library_numbers(page, served, ensemble_file, console, artifacts):
    from forcechains.network import LabelIndex

    requests = []
    page.on("request", lambda r: requests.append(r.url))
    goto_app(page, served.url)
    network = _network(ensemble_file)
    assert source_length(page, "bonds") == network.n_contacts
    assert source_length(page, "disks") == network.n_nodes
    f = slider_value(page, "f-slider")
    summary = LabelIndex(network).summary(f)
    expect(page.locator(".n-clusters")).to_have_text(str(summary["n_clusters"]))
    expect(page.locator(".info")).to_contain_text(f"largest: {summary['s_max']} bonds")
    png = page.locator(".packing-pane").screenshot(path=artifacts / "packing_view.png")
    assert non_background_fraction(png) > 0.3, "packing canvas looks blank"
    assert not js_errors(console), console
    assert all(u.startswith(("http://127.0.0.1", "blob:", "data:")) for u in requests), requests  # offline


def test_threshold_slider_recolours_to_library_clusters(page, served, ensemble_file, console, artifacts):
    from forcechains.explorer.colours import cluster_colours
    from forcechains.network import LabelIndex

    goto_app(page, served.url)
    network = _network(ensemble_file)
    index = LabelIndex(network)
    before = column(page, "bonds", "c")
    f0 = slider_value(page, "f-slider")
    page.locator(".f-slider .noUi-handle").focus()
    for _ in range(15):  # 15 steps of 0.01 <F>, keyboard as a user does
        page.keyboard.press("ArrowRight")
    f = slider_value(page, "f-slider")
    assert f == pytest.approx(f0 + 0.15, abs=1e-9)
    expect(page.locator(".info")).to_contain_text(f"f = {f:.3f}")
    summary = index.summary(f)
    expect(page.locator(".n-clusters")).to_have_text(str(summary["n_clusters"]))
    drawn = np.empty(network.n_contacts, np.int64)
    drawn[column(page, "bonds", "bond")] = column(page, "bonds", "c")
    labels = index.labels(f)
    np.testing.assert_array_equal(drawn, cluster_colours(labels))
    kept = network.force / network.force.mean() > f
    assert np.count_nonzero(drawn) == np.count_nonzero(kept)
    # the coloured layer draws exactly the bonds with F > f (rows of the force-sorted source)
    np.testing.assert_array_equal(np.sort(column(page, "bonds", "bond")[filter_indices(page, "kept_bonds")]),
                                  np.flatnonzero(kept))
    assert not np.array_equal(before, column(page, "bonds", "c"))
    page.screenshot(path=artifacts / "after_threshold.png")
    assert not js_errors(console), console


def test_subsystem_piece_selection(page, served, ensemble_file):
    goto_app(page, served.url)
    page.locator(".level-select select").select_option("2")
    page.locator(".piece-select select").select_option("3")
    piece = _network(ensemble_file, level=2, piece=3)
    page.wait_for_function("n => [...Bokeh.documents[0].all_models].filter(m => m.renderers).flatMap(f => f.renderers)"
                           ".some(r => r.data_source && r.data_source.name == 'bonds' && r.data_source.get_length() == n)",
                           arg=piece.n_contacts)
    assert source_length(page, "disks") == piece.n_nodes
    expect(page.locator(".size-note")).to_contain_text(f"open piece, {piece.n_nodes} grains")


def test_m2_view(page, served, ensemble_file, artifacts, console):
    from forcechains.network import m2_on_grid, sweep

    goto_app(page, served.url)
    page.get_by_text("m2(f) and P(F)", exact=True).click()
    sample = sweep(_network(ensemble_file))
    # the sample's curve arrives once the sample is prepared in the background
    page.wait_for_function("""() => [...Bokeh.documents[0].all_models]
        .some(m => m.name == 'm2_sample' && m.data && m.get_length() > 0)""")
    # the drawn step (mode "after": point i holds on [f_i, f_(i+1))) between thresholds = m2_on_grid
    f_drawn, m2_drawn = np.asarray(column(page, "m2_sample", "f")), np.asarray(column(page, "m2_sample", "m2"))
    t = np.sort(sample.thresholds)
    between = np.concatenate(([0.5 * t[0]], 0.5 * (t[:-1] + t[1:]), [t[-1] + 1.0]))
    drawn = m2_drawn[np.searchsorted(f_drawn, between, side="right") - 1]
    np.testing.assert_allclose(drawn, m2_on_grid(sample, between))
    table = _table(ensemble_file)
    np.testing.assert_allclose(column(page, "m2_mean", "m2"), table.m2[-1])
    assert source_length(page, "pf_hist") > 5
    page.wait_for_timeout(300)
    png = page.screenshot(path=artifacts / "m2_view.png")
    assert non_background_fraction(png) > 0.05
    assert not js_errors(console), console


def test_phi_slider_changes_quality(page, served, ensemble_file, console, artifacts):
    from forcechains.scaling import quality

    goto_app(page, served.url)
    page.get_by_text("Collapse", exact=True).click()
    table = _table(ensemble_file)
    s0 = page.locator(".s-value").inner_text()
    page.locator(".phi-slider .noUi-handle").focus()
    for _ in range(4):
        page.keyboard.press("ArrowRight")
    phi, nu, f_c, x_max = (slider_value(page, c) for c in ("phi-slider", "nu-slider", "fc-slider", "xmax-slider"))
    expected = quality(table, phi, nu, f_c, x_max=x_max)
    expect(page.locator(".s-value")).to_have_text(f"S = {expected:.4g}")
    assert page.locator(".s-value").inner_text() != s0
    page.wait_for_timeout(300)
    page.screenshot(path=artifacts / "collapse_view_packings.png")
    assert not js_errors(console), console


def test_autofit_equals_cli_collapse(page, served, percolation_file, artifacts, console):
    """The app's auto-fit (in a background thread) lands where `forcechains collapse` (the full
    finite-size-scaling analysis) does."""
    cli = subprocess.run([sys.executable, "-m", "forcechains", "collapse", str(percolation_file), "--json",
                          "--bootstrap", "5"], cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert cli.returncode == 0, cli.stderr
    want = json.loads(cli.stdout)
    goto_app(page, served.url)
    page.locator(".file-input input").fill(str(percolation_file))
    page.get_by_role("button", name="Open").click()
    expect(page.locator(".info")).to_contain_text("no packings")
    page.get_by_text("Collapse", exact=True).click()
    expect(page.locator(".s-value")).to_contain_text("S = ")
    page.locator(".bootstrap-input input").fill("5")
    page.locator(".bootstrap-input input").press("Enter")
    page.locator(".fit-button button").click()
    expect(page.locator(".fit-running")).to_be_visible()
    expect(page.locator(".fit-done")).to_be_visible(timeout=600_000)
    got = {k: slider_value(page, c) for k, c in (("phi", "phi-slider"), ("nu", "nu-slider"), ("fc", "fc-slider"))}
    for key in ("phi", "nu", "fc"):
        assert got[key] == pytest.approx(want[key], rel=1e-9, abs=1e-12), (key, got, want)
    expect(page.locator(".fit-result")).to_contain_text(f"{want['phi']:.4f} ± {want['phi_err']:.3f}")
    page.wait_for_timeout(300)
    png = page.screenshot(path=artifacts / "collapse_view.png")
    assert non_background_fraction(png) > 0.05
    assert not js_errors(console), console


def test_csv_export(page, served, ensemble_file):
    goto_app(page, served.url)
    page.get_by_text("Collapse", exact=True).click()
    with page.expect_download() as info:
        page.locator(".csv-download").click()
    text = open(info.value.path()).read().splitlines()
    table = _table(ensemble_file)
    assert text[1] == "N,f,x,y,dy"
    assert len(text) == 2 + table.m2.size


def test_universal_fit_equals_cli(page, served, artifacts, console, tmp_path_factory):
    """Two parameter sets (a small ensemble, under the served data directory): the app's universal
    analysis = `forcechains collapse`."""
    from forcechains.data import DEFAULT_SETS, build_ensemble

    SHIPPED = build_ensemble(tmp_path_factory.mktemp("two_sets") / "two_sets.h5", sets=DEFAULT_SETS,
                             n_particles=2000, count=6, levels=4, seed=2006)

    cli = subprocess.run([sys.executable, "-m", "forcechains", "collapse", str(SHIPPED), "--json", "--bootstrap", "4"],
                         cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert cli.returncode == 0, cli.stderr
    want = json.loads(cli.stdout)
    goto_app(page, served.url)
    page.locator(".file-input input").fill(str(SHIPPED))
    page.get_by_role("button", name="Open").click()
    expect(page.locator(".size-note")).to_contain_text("2000 grains")
    page.get_by_text("Universal collapse", exact=True).click()
    expect(page.locator(".u-quality")).to_contain_text("live S per table")
    page.locator(".ubootstrap-input input").fill("4")
    page.locator(".ubootstrap-input input").press("Enter")
    page.locator(".ufit-button button").click()
    expect(page.locator(".ufit-done")).to_be_visible(timeout=600_000)
    assert slider_value(page, "uphi-slider") == pytest.approx(want["collapse_phi"], rel=1e-9)
    assert slider_value(page, "unu-slider") == pytest.approx(want["collapse_nu"], rel=1e-9)
    expect(page.locator(".ufit-result")).to_contain_text(f"ν = {want['nu']:.4f} ± {want['nu_total_err']:.3f}")
    expect(page.locator(".u-joint")).to_have_text(f"{want['quality']:.4g}")
    page.wait_for_timeout(300)
    page.screenshot(path=artifacts / "universal_view.png")
    assert not js_errors(console), console


def test_png_export_of_collapse(page, served):
    """The toolbar's save tool downloads the current collapse figure as a PNG."""
    goto_app(page, served.url)
    page.get_by_text("Collapse", exact=True).click()
    expect(page.locator(".s-value")).to_contain_text("S = ")
    with page.expect_download() as info:
        page.locator(".collapse-pane .bk-tool-icon-save").click()
    assert info.value.suggested_filename == "forcechains_collapse.png"
    data = open(info.value.path(), "rb").read()
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    assert non_background_fraction(data) > 0.02


def test_first_screen_of_the_shipped_default(page, served, artifacts, console):
    """The shipped default (the full study): the collapse starts at the stored estimate of the
    package's analysis and draws and scores the shape family that the estimator collapses
    (fss.collapse_family), with its S; screenshot first_screen.png."""
    import h5py

    from forcechains import fss, scaling
    from forcechains.data import SHIPPED
    from forcechains.explorer.ensemble import load

    goto_app(page, served.url)
    page.locator(".file-input input").fill(str(SHIPPED))
    page.get_by_role("button", name="Open").click()
    expect(page.locator(".size-note")).to_contain_text("10000 grains", timeout=300_000)
    page.get_by_text("Collapse", exact=True).click()
    expect(page.locator(".s-value")).to_contain_text("S = ", timeout=120_000)
    expect(page.locator(".fit-result")).to_contain_text("stored estimate")
    with h5py.File(SHIPPED, "r") as f:
        ests = {name: dict(g.attrs) for name, g in f["estimates"].items()}
    got = (slider_value(page, "phi-slider"), slider_value(page, "nu-slider"), slider_value(page, "fc-slider"))
    names = [n for n, e in ests.items() if got == pytest.approx((e["phi"], e["nu"], e["f_c"]), rel=1e-9)]
    assert names, got
    # the collapse drawn and scored is that of the shape family the package's estimator collapses
    table = load(SHIPPED).tables[names[0]]
    label, idx = fss.collapse_family(table)
    assert 2 <= len(idx) < len(table.sizes)  # the shipped halving tables mix families: the view must choose
    est = ests[names[0]]
    want = scaling.quality(fss.subset(table, idx), est["phi"], est["nu"], est["f_c"], x_max=est["x_max"])
    expect(page.locator(".s-value")).to_have_text(f"S = {want:.4g}")
    expect(page.locator(".quality")).to_contain_text(f"of the {label} family")
    expect(page.locator(".family")).to_have_text(f"{label}, {len(idx)} of {len(table.sizes)} sizes")
    legend = [f"N = {n:.0f}" for n in table.sizes[idx]]
    page.wait_for_function("""([name, want, title]) => {
        const p = [...Bokeh.documents[0].all_models].filter(m => m.name == name && m.center).pop();
        const lg = p && p.center.find(c => 'items' in c && 'click_policy' in c);
        return lg != null && JSON.stringify(lg.items.map(i => i.label.value)) == JSON.stringify(want)
            && p.title.text.includes(title); }""", arg=["collapse", legend, f"{names[0]} · {label} family"],
        timeout=60_000)
    page.wait_for_timeout(500)
    png = page.screenshot(path=artifacts / "first_screen.png", full_page=True)
    assert non_background_fraction(png) > 0.05
    print("first screen:", page.locator(".s-value").inner_text(), got)
    assert not js_errors(console), console
