"""The explorer page: Panel widgets, layout and callbacks over `state` and `views`.

`forcechains app [FILE]` serves `create_app` with Panel's server (cli/app.py);
`panel serve apps/explorer.py --args FILE [--data-dir DIR]` runs `serve_session` once per browser
session. The page's file box opens only files under the data directory (access.DataRoot). With
no FILE it opens the default ensemble shipped in forcechains/data/default_ensemble.h5 (rebuilt
once into the user cache only if that file is missing). Query arguments: `?backend=webgl` draws
with WebGL instead of the canvas (faster on a real GPU, slower on a headless box).

The page is a Panel BootstrapTemplate; four views share the controls in its sidebar: the packing
(a Bokeh figure: disks at their radii, bonds of width proportional to F, bonds with F > f
coloured by cluster, the largest black), m2(f) with P(F), the finite-size-scaling collapse with
the Houdayer-Hartmann quality S and an auto-fit, and the universal collapse (HoloViews elements,
rendered once per selection; a slider step or sample switch assigns new columns to the Bokeh
sources HoloViews made, see views.Live). Slider ranges and steps come from ExplorerState's params.
Units: f, f_c in units of the sample's own mean normal force <F>; lengths in the mean radius.
"""
from __future__ import annotations

import html

import io
import math
import os
import sys
import threading
import time
import traceback

import holoviews as hv
import numpy as np
import panel as pn

from ..errors import ForceChainsError, InvalidInputError
from . import views
from .access import DataRoot
from .ensemble import HIST_BINS
from .state import ExplorerState

pn.extension(notifications=False)
SIDEBAR_WIDTH = 330

TIMING = os.environ.get("FORCECHAINS_APP_TIMING") == "1"  # `forcechains bench app` reads these lines
TABS = ("packing", "m2", "collapse", "universal")  # the views' tabs, in order
DEFAULT_BOOTSTRAP = 20


def _log_error(message):
    print(f"forcechains app: error: {message}", file=sys.stderr, flush=True)


def _timing(what, t0):
    if TIMING:
        print(f"APP_TIMING {what} {1000 * (time.perf_counter() - t0):.2f} ms {time.time():.3f}", flush=True)


class Slider(pn.widgets.FloatSlider):
    """The explorer's FloatSlider: a change from the browser is processed at once, as one message back.

    Panel waits 50 ms (`_debounce`) before processing a change to gather the ones that follow;
    a key press sends `value` and `value_throttled` in two messages, and the second then costs
    one more cheap pass, while the wait was half of the collapse's 100 ms budget. A slider
    change does not count as busy (`_busy__ignore`): the page has no busy indicator, and
    updating the process-wide busy counter cost about a third of Panel's share of a step. All
    that the change redraws (the redraw, the other tab's slider over the same parameter, the
    text) goes to the browser in one message (`pn.io.hold`). With FORCECHAINS_APP_TIMING=1 it
    prints the server's whole processing time (the `input` line read by `forcechains bench app`).
    """

    _debounce = 0
    _busy__ignore = ["value", "value_throttled"]

    def _process_events(self, events):
        t0 = time.perf_counter()
        try:
            with pn.io.hold():
                super()._process_events(events)
        finally:
            _timing("input", t0)


class LiveText:
    """Text that a slider step rewrites (the S value, the packing's numbers): a Bokeh Div of fixed
    height in a Panel Bokeh pane, `object` its HTML as for a Panel HTML pane.

    Setting the Div's text is one property change; a Panel HTML pane recomputes its styles and
    properties at every update (~5 ms of a collapse step on the server, measured). The height is
    fixed (longer text scrolls) because a text that wraps onto another line changes the height of
    the tab, which resizes and repaints every figure in the tabs, the hidden 10,000-grain packing
    included (~2 s in headless Chromium, measured).
    """

    def __init__(self, css_class, height):
        from bokeh.models import Div

        self.div = Div(text="", css_classes=[css_class], sizing_mode="stretch_width", height=height,
                       styles={"overflow-y": "auto"})
        self.pane = pn.pane.Bokeh(self.div, sizing_mode="stretch_width", height=height)

    @property
    def object(self):
        return self.div.text

    @object.setter
    def object(self, text):
        if text != self.div.text:
            self.div.text = text


class Explorer:
    """One browser session: the state, its widgets, figures and callbacks."""

    def __init__(self, path=None, backend="canvas", root=None):
        self.backend = backend
        self._doc = pn.state.curdoc  # this session's document: background results are applied on it
        self.state = ExplorerState(root=root, preparer=self._prepare_in_background)
        s = self.state
        self._drawn = None  # the selection the packing and m2 views show
        self._tabs = None  # the page's pn.Tabs (None before the page is built: every view is drawn)
        self._stale = set()  # views whose redraw waits until their tab is shown (see _shown)
        self.alert = pn.pane.Alert("", alert_type="danger", visible=False, css_classes=["fc-error"],
                                   sizing_mode="stretch_width")
        self.file_input = pn.widgets.TextInput(label="Ensemble file (HDF5)", value=str(path or ""), width=280,
                                               css_classes=["file-input"])
        self.open_button = pn.widgets.Button(label="Open", button_type="primary", width=80)
        self.open_button.on_click(self._on_open)

        self.set_select = pn.widgets.Select.from_param(s.param.set_name, label="Parameter set", width=280)
        self.sample_select = pn.widgets.Select.from_param(s.param.sample, label="Sample (packing)", width=280)
        self.level_select = pn.widgets.Select.from_param(s.param.level, label="Subsystem level (2^level open pieces)",
                                                         width=280, css_classes=["level-select"])
        self.piece_select = pn.widgets.Select.from_param(s.param.piece, label="Piece", width=280,
                                                         css_classes=["piece-select"])
        self.f_slider = self._slider(s.param.threshold, label="f / ⟨F⟩ (keep F > f)", width=280,
                                     css_classes=["f-slider"])
        self.size_note = pn.pane.HTML("", width=280, css_classes=["size-note"])
        self.preparing = pn.pane.HTML("", width=280, height=22, css_classes=["fc-preparing"])
        self.info = LiveText("info", height=48)  # fixed: a text change must not re-lay out the packing figure
        self.packing = views.PackingFigure(backend=backend)
        # Visibility is toggled on a wrapper: toggling it on the Bokeh pane makes Panel copy the
        # figure's (template-styled) properties back into the pane, which fails on its stylesheets.
        self.packing_bokeh = pn.pane.Bokeh(self.packing.fig, sizing_mode="stretch_both", min_height=400)
        self.packing_pane = pn.Column(self.packing_bokeh, css_classes=["packing-pane"], visible=False,
                                      sizing_mode="stretch_both", min_height=400)
        self.bonds = None
        self._bonds_of = None

        # m2(f) and P(F): HoloViews overlays rendered once; a sample or set switch assigns the new
        # columns to their Bokeh sources (views.Live), a threshold step moves the markers' Spans.
        self.m2_data = views.empty_m2()
        self.pf_data = views.empty_hist()
        self._marker_spans = []  # the Bokeh Spans of the markers, one per figure (and per page showing it)
        self._pf_of, self._pf_note = None, []  # (file, set) of the P(F) shown, its line in m2_note
        self._steps = {}  # id(LabelIndex) -> (LabelIndex, step-curve vertices), filled off the event loop
        self.m2_pane = pn.pane.HoloViews(self._m2_plot(), sizing_mode="stretch_width", css_classes=["m2-pane"])
        self.pf_pane = pn.pane.HoloViews(self._pf_plot(), sizing_mode="stretch_width", css_classes=["pf-pane"])
        self.m2_note = pn.pane.HTML("", css_classes=["m2-note"], sizing_mode="stretch_width")

        self.phi_slider = self._slider(s.param.phi, label="φ", width=240, css_classes=["phi-slider"])
        self.nu_slider = self._slider(s.param.nu, label="ν", width=240, css_classes=["nu-slider"])
        self.fc_slider = self._slider(s.param.f_c, label="f_c / ⟨F⟩", width=240, css_classes=["fc-slider"])
        self.xmax_slider = self._slider(s.param.x_max, label="window |x| ≤ x_max", width=240,
                                        css_classes=["xmax-slider"])
        self.quality_pane = LiveText("quality", height=44)
        self.fit_button = pn.widgets.Button(label="Auto-fit (library fit + bootstrap)", button_type="success",
                                            css_classes=["fit-button"], width=260)
        self.bootstrap = pn.widgets.IntInput(label="bootstrap resamples", value=DEFAULT_BOOTSTRAP, start=2, end=1000,
                                             width=140, css_classes=["bootstrap-input"])
        self.fit_button.on_click(self._start_fit)
        self.fit_pane = pn.pane.HTML("", css_classes=["fit-result"], sizing_mode="stretch_width")
        self.csv_download = pn.widgets.FileDownload(callback=self._collapsed_csv, filename="collapse.csv",
                                                    label="Download collapsed table (CSV)", button_type="default",
                                                    width=260, css_classes=["csv-download"])
        self.collapse_pane = pn.pane.HoloViews(None, css_classes=["collapse-pane"], sizing_mode="stretch_width")
        self.collapse_live = None  # the Bokeh models of the collapse shown (rendered once per table and sizes drawn)
        self._collapse_build = None  # (table, indices of the sizes drawn) of the collapse shown
        self.collapse_note = pn.pane.HTML("", sizing_mode="stretch_width", css_classes=["collapse-note"])
        self.all_sizes_box = pn.widgets.Checkbox.from_param(s.param.all_sizes, label="show all sizes (the others "
                                                            "are not in S or the fit)", css_classes=["all-sizes"])

        self._build_universal_widgets()

        s.param.watch(self._on_selection, ["set_name", "sample", "level", "piece"])
        s.param.watch(self._on_universal, ["phi", "nu", "f_c", "x_max", "amplitudes"])
        s.param.watch(self._rebuild_universal, ["universal_sets"])
        s.param.watch(self._on_threshold, ["threshold"])
        s.param.watch(self._on_collapse, ["phi", "nu", "f_c", "x_max", "all_sizes"])
        s.param.watch(self._on_message, ["message"])
        s.param.watch(self._on_fit_reset, ["fit", "estimate"])
        s.param.watch(self._on_ready, ["ready"])
        if path:
            self.open(path)

    @staticmethod
    def _slider(parameter, **kw):
        """A FloatSlider over a parameter: its range is the parameter's softbounds, its step the
        parameter's step, and it follows the softbounds when the state widens them (Panel follows
        only `bounds`)."""
        widget = Slider.from_param(parameter, **kw)
        owner, name = parameter.owner, parameter.name

        def follow(event):
            start, end = owner.param[name].get_soft_bounds()
            widget.param.update(start=start, end=end)
        owner.param.watch(follow, [name], what="softbounds")
        return widget

    def _marker(self):
        """The dashed threshold line (hv.VLine). A threshold step moves the Bokeh Span HoloViews made
        for it in place (a re-render of the whole overlay through HoloViews costs ~50 ms with the
        sample's 20k-step curve)."""
        def keep(plot, element):
            span = plot.handles.get("glyph")
            if span is not None and span not in self._marker_spans:
                self._marker_spans.append(span)
        return hv.VLine(float(self.state.threshold)).opts(color="#111111", line_dash="dashed", line_width=1.5,
                                                         hooks=[keep])

    def _m2_plot(self):
        """The m2(f) overlay for the current data (self.m2_data), with a new Live for its models."""
        self.m2_live = views.Live()
        xr, yr = views.m2_ranges(self.m2_data)
        return (views.m2_element(self.m2_data, self.m2_live) * self._marker()).opts(hv.opts.Overlay(**views._common(
            "m2", self.backend, self.m2_live, height=340, xlabel="f / ⟨F⟩",
            ylabel="m₂(f)  (largest cluster excluded, per bond)", legend_position="top_right", xlim=xr, ylim=yr)))

    def _pf_plot(self):
        self.pf_live = views.Live()
        return (views.hist_element(self.pf_data, self.pf_live) * self._marker()).opts(hv.opts.Overlay(**views._common(
            "pf", self.backend, self.pf_live, height=280, logy=True, xlabel="F / ⟨F⟩", ylabel="P(F / ⟨F⟩)",
            legend_position="top_right")))

    # ------------------------------------------------------------------ file
    def _on_open(self, event):
        # Button events run outside the Bokeh document lock; the redraw touches raw Bokeh models,
        # so it is scheduled as a document callback (which holds the lock).
        doc = pn.state.curdoc
        path = self.file_input.value
        if doc is None:
            self.open(path)
        else:
            doc.add_next_tick_callback(lambda: self.open(path))

    def open(self, path):
        t0 = time.perf_counter()
        self._drawn = self._pf_of = None
        try:
            ok = self.state.load(path)
        except ForceChainsError as exc:  # e.g. a piece of the file that cannot be read
            self.state.clear(str(exc))
            ok = False
        with pn.io.hold():  # on failure this empties the views: nothing of the previous file stays
            self._rebuild_all()
        if not ok:
            self.state.message = self.state.message or "input: the file could not be opened"
        _timing("open", t0)

    def _on_message(self, *events):
        msg = self.state.message
        self.alert.object = msg
        self.alert.visible = bool(msg)
        if msg:
            self._set_loading(False)
            _log_error(msg)

    def _guard(self, fn, *args):
        """Run a redraw; a library error becomes a message in the page and the terminal."""
        try:
            return fn(*args)
        except ForceChainsError as exc:
            self.state.message = str(exc)

    def _rebuild_all(self):
        self._draw_selection()
        self._guard(self._rebuild_collapse)
        self._guard(self._rebuild_universal)

    # ------------------------------------------------------------------ background preparation
    def _prepare_in_background(self, work, done):
        """The state's preparer: `work()` in a thread, `done(result, error)` on this session's document.

        A sample's contacts, pieces and LabelIndex take ~0.5 s at 10,000 grains; off the event
        loop they stall neither this session's other controls nor any other session.
        """
        if self._doc is None:  # no server (--check, unit tests): here and now
            try:
                result, err = work(), None
            except ForceChainsError as exc:
                result, err = None, str(exc)
            done(result, err)
            return
        self._set_loading(True)

        def prepare():
            result = work()
            self._step_curve(result[1] if result else None)  # the m2 step curve, off the event loop too
            return result
        _in_background("forcechains-prepare", self._doc, prepare, lambda result, err, wall: done(result, err))

    def _step_curve(self, li):
        """The vertices of the sample's m2 step curve for LabelIndex `li` (cached per LabelIndex)."""
        if li is None or getattr(li, "sweep", None) is None:
            return None
        hit = self._steps.get(id(li))
        if hit is not None and hit[0] is li:
            return hit[1]
        sweep = li.sweep
        step = views.step_columns(sweep.thresholds, sweep.observable())
        cols = views.steps_post(step["f"], step["m2"])
        self._steps = {k: v for k, v in list(self._steps.items())[-7:]}  # a few samples' worth
        self._steps[id(li)] = (li, cols)
        return cols

    def _set_loading(self, on):
        # A line of text of fixed size: `loading` on the Bokeh panes, or showing a hidden spinner,
        # re-lays out the page and its 10,000-disk figure in the browser (seconds per switch, measured).
        self.preparing.object = "<i class='fc-preparing-on'>⏳ preparing the sample…</i>" if on else ""

    def _on_ready(self, *events):
        if self.state.ready:
            self._draw_selection()

    def _draw_selection(self):
        """Redraw the packing and m2 views for the selection once it is prepared (else show it loading)."""
        s = self.state
        if not s.prepared:
            self._set_loading(True)
            return
        key = self._selection_key()
        if key == self._drawn:
            self._set_loading(False)
            return
        t0 = time.perf_counter()
        with pn.io.hold(self._doc):
            self._drawn = key
            self._guard(self._rebuild_packing)
            if self._shown("m2"):  # the sample's 20k-step curve is sent when the tab is shown
                self._guard(self._rebuild_m2)
            self._set_loading(False)
        _timing("selection", t0)

    # ------------------------------------------------------------------ packing view
    def _on_selection(self, *events):
        if self.state.ensemble is None:
            return
        if any(e.name == "set_name" for e in events):
            with pn.io.hold():
                self._guard(self._rebuild_collapse)
        self._draw_selection()

    def _rebuild_packing(self):
        s = self.state
        if not s.has_packing:
            self.packing_pane.visible = False
            self.size_note.object = ""
            self.info.object = ("<i>no file open</i>" if s.ensemble is None else
                                "<i>no packings for this set in the file (m2 tables only): see the other views</i>")
            self.bonds = None
            return
        network = s.network()
        colours, _, _ = s.clusters_at()
        self.packing.show(network, colours, f"{s.set_name} · packing {s.sample} · level {s.level} piece {s.piece}")
        self.bonds = self.packing.bonds
        self._bonds_of = self._selection_key()
        mean = float(network.force.mean()) if network.n_contacts else 1.0
        top = float(network.force.max() / mean) if network.n_contacts else 1.0
        s.param.threshold.softbounds = (0.0, round(max(1.0, min(top, 8.0)), 2))  # the slider follows
        kind = "periodic cell" if network.periodic else "open piece"
        self.size_note.object = (f"<small>this sample: {kind}, {network.n_nodes} grains, N = {network.n_contacts} bonds,"
                                 f" ⟨F⟩ = {mean:.4g} (force units of the file)</small>")
        self.packing_pane.visible = True
        self._on_threshold()

    def _selection_key(self):
        s = self.state
        return (s.path, s.set_name, s.sample, s.level, s.piece)

    def _on_threshold(self, *events):
        s = self.state
        if self.bonds is None or not s.has_packing or self._bonds_of != self._selection_key():
            return  # nothing drawn, or drawn for another piece whose redraw is on its way
        t0 = time.perf_counter()
        with pn.io.hold():
            self._move_markers()
            if not self._shown("packing"):
                return
            try:
                colours, summary, kept = s.clusters_at()
            except ForceChainsError as exc:
                s.message = str(exc)
                return
            network = s.network()
            self.packing.set_colours(colours)
            self.info.object = views.info_html(summary, s.threshold, network.n_contacts, kept,
                                               self._f_span())
        _timing("threshold", t0)

    def _move_markers(self):
        """The threshold markers of m2(f) and P(F), moved in place (when their tab is shown: a
        hidden figure repaints too, in the browser, and delayed the packing's paint)."""
        if self._shown("m2", "marker"):
            for span in self._marker_spans:
                span.location = float(self.state.threshold)

    # ------------------------------------------------------------------ which views are drawn
    def _shown(self, view, part=None):
        """Whether `view` (one of TABS) is on screen; if not, `part` (default: the whole view) is
        marked stale and redrawn when the tab is shown. Before the page exists (--check, tests
        without a browser) every view is shown."""
        if self._tabs is None or TABS[self._tabs.active] == view:
            return True
        self._stale.add(part or view)
        return False

    def _on_tab(self, event):
        """A tab was shown: redraw what its view missed while hidden."""
        view = TABS[event.new]
        parts = {view, "marker"} & self._stale if view == "m2" else {view} & self._stale
        if not parts:
            return
        self._stale -= parts
        t0 = time.perf_counter()
        with pn.io.hold(self._doc):
            if view == "packing":
                self._on_threshold()
            elif view == "m2":
                if "m2" in parts:
                    if self.state.prepared and self._drawn == self._selection_key():
                        self._guard(self._rebuild_m2)
                    else:
                        self._stale.add("m2")  # drawn with the selection once it is prepared
                self._move_markers()
            elif view == "collapse":
                self._on_collapse()
            else:
                self._on_universal()
        _timing(f"tab_{view}", t0)

    def _f_span(self):
        return float(self.state.sample_sweep().f_span)

    # ------------------------------------------------------------------ m2 and P(F)
    def _rebuild_m2(self):
        s = self.state
        notes = []
        data = views.empty_m2()
        if s.has_packing:
            cols = self._step_curve(s.label_index())
            if cols is None:
                sweep = s.sample_sweep()
                step = views.step_columns(sweep.thresholds, sweep.observable())
                cols = views.steps_post(step["f"], step["m2"])
            data.update(sample_f=cols["f"], sample_m2=cols["m2"])
        table = s.table()
        if table is None:
            notes.append(s.ensemble.no_sweeps_message if s.ensemble is not None else "")
        else:
            q = s.size_index()
            q = len(table.sizes) - 1 if q is None else q
            m, e = table.m2[q], table.m2_err[q]
            data.update(f=table.f, m2=m, lo=m - e, hi=m + e)
            n_samples = "?" if table.samples is None else table.samples[q].shape[0]
            notes.append(f"ensemble: set {table.set_name}, size N = {table.sizes[q]:.0f} bonds, {n_samples} samples")
        pf_key = (s.path, s.set_name, s.ensemble is not None)
        if pf_key == self._pf_of:
            hist = None  # the same set's histogram is shown
            notes.extend(self._pf_note)
        elif s.ensemble is not None and s.set_name in s.ensemble.packing_sets:
            edges, density, n_pack = s.ensemble.force_histogram(s.set_name, HIST_BINS)
            tangential = s.ensemble.force_histogram(s.set_name, HIST_BINS, component="tangential")
            hist = views.hist_data(edges, density, None if tangential is None else tangential[1])
            notes.append(f"P(F/⟨F⟩) below: set {s.set_name}, {n_pack} packings")
            self._pf_note = notes[-1:]
        else:
            hist = views.empty_hist()
            self._pf_note = []
        self._pf_of = pf_key
        self._show_m2(data, hist)
        self.m2_note.object = "<br>".join(notes)

    def _show_m2(self, data, hist):
        """Assign the m2 and P(F) columns to the rendered sources (one assignment each), or, before
        the panes are rendered, give them new overlays holding the data."""
        self.m2_data = data
        live = self.m2_live
        if not live.ready:
            self.m2_pane.object = self._m2_plot()
        else:
            live.set_data("m2_sample", {"f": data["sample_f"], "m2": data["sample_m2"]})
            live.set_data("m2_mean", {"f": data["f"], "m2": data["m2"]})
            live.set_data("m2_band", views.band_columns(data["f"], data["lo"], data["hi"]))
            xr, yr = views.m2_ranges(data)
            live.set_ranges(xr, yr)
        if hist is None:
            return
        self.pf_data = hist
        live = self.pf_live
        if not live.ready:
            self.pf_pane.object = self._pf_plot()
            return
        live.set_data("pf_hist", hist["normal"])
        live.set_data("pf_tangential", hist["tangential"])
        edges = np.concatenate([hist["normal"]["left"], hist["normal"]["right"]])
        live.set_ranges((float(edges.min()), float(edges.max())) if edges.size else None, hist["ylim"])

    # ------------------------------------------------------------------ the collapse
    def _rebuild_collapse(self):
        """A new collapse overlay (its legend and colours) for the selected set's table."""
        s = self.state
        table = s.table()
        if table is None:
            self.collapse_pane.object = None
            self.collapse_live = self._collapse_build = None
            self.collapse_note.object = s.ensemble.no_sweeps_message if s.ensemble else ""
            self.quality_pane.object = ""
            return
        self._collapse_build = None
        self.collapse_note.object = ""
        self._on_collapse()

    def _collapse_plot(self, frame):
        """The collapse overlay of `frame` (rendered once by the pane; self.collapse_live gets its models)."""
        s = self.state
        table, drawn = self._collapse_build
        fam = s.family(table)
        in_fit = np.isin(drawn, fam.index)
        shown = "all sizes, families mixed" if fam.label is None else (
            f"{fam.label} family" if in_fit.all() else f"all sizes, S of the {fam.label} family")
        live = self.collapse_live = views.Live()
        return views.collapse_element(
            frame, table.sizes[drawn], "x = (f − f_c) · N^(1/(2ν))   [f in ⟨F⟩]", "y = N^(−φ) · m₂", live=live,
            colours=[views.size_colour(q) for q in drawn], in_fit=in_fit).opts(hv.opts.Overlay(**views._common(
                "collapse", self.backend, live, height=480, legend_position="top_right",
                title=f"collapse · {table.set_name} · {shown} · m₂ = N^φ M((f − f_c) N^(1/(2ν)))")))

    def _family_html(self, table, drawn):
        """The line above the collapse: which sizes are drawn and which of them S and the fit use."""
        fam = self.state.family(table)
        n = len(table.sizes)
        self.all_sizes_box.disabled = fam.label is not None and len(fam.index) == n  # one family: nothing to add
        ns = ", ".join(f"{v:.0f}" for v in table.sizes[fam.index])
        if fam.label is None:
            return (f"<b class='family'>{html.escape(fam.describe(n))}</b>: S mixes shape families whose scaling "
                    "functions differ; the package's estimator needs 2 sizes of one family.")
        head = f"<b class='family'>{html.escape(fam.describe(n))}</b> (N = {ns})"
        why = ("the shape family the package's estimator collapses (<code>fss.collapse_family</code>); S, its "
               "window and the auto-fit's collapse use these sizes")
        if len(fam.index) == n:
            return f"{head}: {why}."
        if len(drawn) == len(fam.index):
            return f"Shown: {head}, {why}."
        others = "; ".join(f"{lab}: N = " + ", ".join(f"{v:.0f}" for v in table.sizes[idx])
                           for lab, idx in fam.families if lab != fam.label)
        return (f"Shown: all {n} sizes. In S and the fit: {head}, {why}. Dashed, open markers: the other "
                f"families ({html.escape(others)}), not in S or the fit.")

    def _collapse_frame(self):
        s = self.state
        x, y, dy, idx = s.collapsed()
        drawn = s.drawn_sizes()
        return views.collapse_frame(x, y, dy, np.searchsorted(drawn, idx), len(drawn), s.x_max)

    def _on_collapse(self, *events):
        s = self.state
        table = s.table()
        if table is None or not self._shown("collapse"):
            return
        drawn = s.drawn_sizes()
        build = self._collapse_build
        if build is None or build[0] is not table or not np.array_equal(build[1], drawn):
            # another table (a set switch seeds the sliders before the selection watcher runs) or other sizes
            self._collapse_build = (table, drawn)
            self.collapse_live = None
            self.collapse_note.object = self._family_html(table, drawn)
        t0 = time.perf_counter()
        try:
            frame = self._collapse_frame()
        except ForceChainsError as exc:
            s.message = str(exc)
            return
        quality, why = s.quality()
        with pn.io.hold(self._doc):
            if self.collapse_live is not None and self.collapse_live.ready:
                views.collapse_update(self.collapse_live, frame, len(drawn))
            else:  # not rendered yet: a new overlay holding the frame (HoloViews renders it once)
                self.collapse_pane.object = self._collapse_plot(frame)
            fam = s.family(table)
            of = "every size" if fam.label is None else f"the {fam.label} family"
            text = f"S = {quality:.4g}" if math.isfinite(quality) else f"S undefined: {why}"
            self.quality_pane.object = (
                f"<b class='s-value'>{text}</b> &nbsp; (Houdayer–Hartmann quality of {of} in the window "
                f"|x| ≤ {s.x_max:.3g}; S ≈ 1 for a perfect collapse) &nbsp; φ = {s.phi:.4f}, ν = {s.nu:.4f}, "
                f"f_c = {s.f_c:.4f} ⟨F⟩"
            )
        _timing("collapse", t0)

    def _start_fit(self, event):
        s = self.state
        if s.table() is None:
            self.fit_pane.object = "no table to fit"
            return
        doc = pn.state.curdoc
        k = max(int(self.bootstrap.value or 0), 2)  # the estimators' errors need a bootstrap
        self.fit_button.disabled = True
        self.fit_pane.object = f"<i class='fit-running'>fitting φ, ν, f_c with {k} bootstrap resamples…</i>"
        request = s.fit_request()  # the file, set and table of this click, whatever is selected later
        _in_background("forcechains-fit", doc, lambda: s.run_fit(bootstrap=k, request=request),
                       lambda fit, err, wall: self._finish_fit(request, fit, err, k, wall))

    def _finish_fit(self, request, fit, err, bootstrap, wall):
        """Show a finished fit, unless the file or set changed while it ran (then drop it)."""
        s = self.state
        self.fit_button.disabled = False
        if not s.is_current(request):
            self.fit_pane.object = (f"<i>auto-fit of set {request[1]} dropped: the file or set changed while it ran</i>")
            return
        if err:
            self.fit_pane.object = f"fit failed: {err}"
            _log_error(err)
            return
        s.apply_fit(fit)  # widens the sliders' softbounds to hold the result
        self.fit_pane.object = _fit_html(fit, bootstrap, wall)

    def _on_fit_reset(self, *events):
        if self.state.fit is None and "fit-running" not in str(self.fit_pane.object):
            self.fit_pane.object = _estimate_html(self.state.estimate)

    # ------------------------------------------------------------------ the universal collapse
    def _build_universal_widgets(self):
        s = self.state
        self.u_sets = pn.widgets.MultiChoice.from_param(s.param.universal_sets, label="Tables in the universal collapse",
                                                        sizing_mode="stretch_width", css_classes=["u-sets"])
        self.u_phi = self._slider(s.param.phi, label="φ (common)", width=240, css_classes=["uphi-slider"])
        self.u_nu = self._slider(s.param.nu, label="ν (common)", width=240, css_classes=["unu-slider"])
        self.u_adjust = pn.widgets.Select(label="Adjust the table", options=[], width=300, css_classes=["u-adjust"])
        self.u_fc = Slider(label="its f_c / ⟨F⟩", start=0.0, end=4.0, step=0.005, value=1.0, width=240,
                           css_classes=["ufc-slider"])
        self.u_a = Slider(label="its A (x scale)", start=0.05, end=5.0, step=0.01, value=1.0, width=240,
                          css_classes=["ua-slider"])
        self.u_b = Slider(label="its B (y scale)", start=0.05, end=5.0, step=0.01, value=1.0, width=240,
                          css_classes=["ub-slider"])
        self.u_fit_button = pn.widgets.Button(label="Universal fit (library, background)", button_type="success",
                                              width=280, css_classes=["ufit-button"])
        self.u_fit_button.on_click(self._start_universal_fit)
        self.u_bootstrap = pn.widgets.IntInput(label="bootstrap resamples", value=DEFAULT_BOOTSTRAP, start=2, end=1000,
                                               width=140, css_classes=["ubootstrap-input"])
        self.u_quality = LiveText("u-quality", height=88)
        self.u_fit_pane = pn.pane.HTML("", sizing_mode="stretch_width", css_classes=["ufit-result"])
        self.u_note = pn.pane.HTML("", sizing_mode="stretch_width", css_classes=["u-note"])
        self.u_pane = pn.pane.HoloViews(None, css_classes=["universal-pane"], sizing_mode="stretch_width")
        self.u_box = pn.Column(self.u_pane, sizing_mode="stretch_width", visible=False)  # visibility: see packing_pane
        self.u_build = self.u_live = None  # the tables of the universal collapse shown, its Bokeh models
        self._u_syncing = False
        self.u_adjust.param.watch(lambda e: self._sync_amplitude_sliders(), "value")
        for w, key in ((self.u_fc, "f_c"), (self.u_a, "A"), (self.u_b, "B")):
            w.param.watch(lambda e, key=key: self._on_amplitude_slider(key, e.new), "value")

    def _sync_amplitude_sliders(self):
        name = self.u_adjust.value
        if not name:
            return
        f_c, a, b = self.state.amplitude(name)
        self._u_syncing = True
        try:
            for w, v in ((self.u_fc, f_c), (self.u_a, a), (self.u_b, b)):
                if v > w.end:
                    w.end = float(np.ceil(v * 1.25 * 10) / 10)
                if v < w.start:
                    w.start = float(np.floor(v * 10) / 10)
                w.value = float(v)
        finally:
            self._u_syncing = False

    def _on_amplitude_slider(self, key, value):
        if self._u_syncing or not self.u_adjust.value:
            return
        self.state.set_amplitude(self.u_adjust.value, **{key: float(value)})

    def _rebuild_universal(self, *events):
        s = self.state
        names = list(s.universal_sets)
        self.u_adjust.options = names
        if names and self.u_adjust.value not in names:
            self.u_adjust.value = names[0]
        if len(names) < 2 or s.ensemble is None:
            self.u_pane.object = None
            self.u_box.visible = False
            self.u_build = self.u_live = None
            self.u_note.object = ("choose at least two tables (parameter sets or other sources in the file) "
                                  "for the universal collapse")
            self.u_quality.object = ""
            return
        self._sync_amplitude_sliders()
        self.u_build, self.u_live = names, None
        self.u_note.object = ""
        self.u_box.visible = True
        self._on_universal()

    def _universal_plot(self, frame):
        live = self.u_live = views.Live()
        return views.universal_element(
            frame, self.u_build, "A · (f − f_c) · N^(1/(2ν))   [f in ⟨F⟩]", "B · N^(−φ) · m₂", live=live).opts(
            hv.opts.Overlay(**views._common("universal", self.backend, live, height=480, title="universal collapse",
                                            legend_position="top_right")))

    def _universal_frame(self):
        s = self.state
        tables = []
        for (x, y, dy, idx), table in zip(s.universal_points(), s.universal_tables()):
            tables.append(views.collapse_data(x, y, dy, idx, len(s.family(table).index)))
        merged = {k: np.concatenate([p[k] for p, _ in tables]) for k in ("x", "lo", "hi")}
        return {"tables": tables, "x_max": s.x_max, "range": views.collapse_view_range(merged, s.x_max)}

    def _on_universal(self, *events):
        s = self.state
        if self.u_build is None or s.ensemble is None or not self._shown("universal"):
            return
        t0 = time.perf_counter()
        try:
            frame = self._universal_frame()
            q = s.universal_quality()
        except ForceChainsError as exc:
            s.message = str(exc)
            return
        with pn.io.hold(self._doc):
            if self.u_live is not None and self.u_live.ready:
                views.universal_update(self.u_live, frame)
            else:  # not rendered yet: a new overlay holding the frame (HoloViews renders it once)
                self.u_pane.object = self._universal_plot(frame)
            joint = s.universal_fit.quality if s.universal_fit is not None else math.nan
            self.u_quality.object = (
                "live S per table (of its shape family, in its own window |x| ≤ x_max / A): "
                + ", ".join(f"{n} ({self._family_label(n)}): <b>{v:.4g}</b>" for n, v in q.items())
                + (f"<br>joint S of the last universal fit: <b class='u-joint'>{joint:.4g}</b>" if math.isfinite(joint) else "")
            )
        _timing("universal", t0)

    def _family_label(self, name):
        """'open 2:1, 2 of 5 sizes' for table `name` of the open file."""
        table = self.state.ensemble.tables[name]
        fam = self.state.family(table)
        return "all sizes, no family of 2" if fam.label is None else fam.describe(len(table.sizes))

    def _start_universal_fit(self, event):
        s = self.state
        if len(s.universal_sets) < 2:
            self.u_fit_pane.object = "choose at least two tables"
            return
        doc = pn.state.curdoc
        k = max(int(self.u_bootstrap.value or 0), 2)  # every table's own analysis needs a bootstrap
        self.u_fit_button.disabled = True
        self.u_fit_pane.object = (f"<i class='ufit-running'>analysing every table ({k} bootstrap) and fitting common φ, ν "
                                  "and per-table f_c, A, B…</i>")
        request = s.universal_request()

        def done(analysis, err, wall):
            self.u_fit_button.disabled = False
            if not s.is_current_universal(request):
                self.u_fit_pane.object = "<i>universal fit dropped: the file or tables changed while it ran</i>"
                return
            if err:
                self.u_fit_pane.object = f"fit failed: {err}"
                _log_error(err)
                return
            fit = analysis.fit
            s.apply_universal(analysis)  # widens the sliders' softbounds to hold the result
            self._sync_amplitude_sliders()
            own = {n: a for n, a in zip(fit.set_names, analysis.per_set)}
            rows = "".join(
                f"<tr><td>{n}</td><td>{fit.f_c[q]:.4f}</td><td>{fit.amp_x[q]:.3f}</td><td>{fit.amp_y[q]:.3f}</td>"
                f"<td>{own[n].nu:.3f} ± {own[n].total('nu'):.3f}</td></tr>"
                for q, n in enumerate(fit.set_names))
            verdict = ("converged" if analysis.converged else
                       "<b>not converged</b>: " + "; ".join(html.escape(d) for d in analysis.diagnostics))
            self.u_fit_pane.object = (
                f"<span class='ufit-done'>universal analysis ({k} bootstrap, {wall:.1f} s; as "
                f"<code>forcechains collapse</code>):</span> the tables' own exponents combined: "
                f"φ = <b>{analysis.phi:.4f}</b> ± {analysis.total('phi'):.3f}, ν = <b>{analysis.nu:.4f}</b> ± "
                f"{analysis.total('nu'):.3f}. {verdict}. Joint collapse (on the sliders): φ = {fit.phi:.4f}, "
                f"ν = {fit.nu:.4f}, S = {fit.quality:.3g}"
                f"<table><tr><th>table</th><th>f_c</th><th>A</th><th>B</th><th>ν alone</th></tr>{rows}</table>")

        _in_background("forcechains-universal-fit", doc, lambda: s.run_universal_fit(bootstrap=k, request=request),
                       done)

    def _collapsed_csv(self):
        """The drawn collapse as CSV: N, f, x, y, dy per point; the comment line names the sizes in S."""
        s = self.state
        buf = io.StringIO()
        table = s.table()
        if table is None:
            return buf
        x, y, dy, idx = (np.asarray(a) for a in s.collapsed())
        k = len(table.f)
        f = np.tile(table.f, len(x) // k) if len(x) % k == 0 else np.full(len(x), np.nan)
        fam = s.family(table)
        in_s = "all sizes" if fam.label is None else f"{fam.label} family"
        buf.write(f"# set={table.set_name} phi={s.phi:.6g} nu={s.nu:.6g} f_c={s.f_c:.6g} x_max={s.x_max:.6g} "
                  f"S over the {in_s}: N=" + ";".join(f"{v:.6g}" for v in table.sizes[fam.index]) + "\n")
        buf.write("N,f,x,y,dy\n")
        for q, xv, yv, dv, fv in zip(idx, x, y, dy, f):
            buf.write(f"{table.sizes[int(q)]:.6g},{fv:.6g},{xv:.10g},{yv:.10g},{dv:.6g}\n")
        buf.seek(0)
        return buf

    # ------------------------------------------------------------------ layout
    def sidebar(self):
        return [
            self.file_input, self.open_button,
            self.set_select, self.sample_select, self.level_select, self.piece_select, self.preparing,
            pn.layout.Divider(), self.f_slider, self.size_note,
        ]

    def tabs(self):
        packing_tab = pn.Column(self.info.pane, self.packing_pane, name="Packing", sizing_mode="stretch_both")
        m2_tab = pn.Column(self.m2_note, self.m2_pane, self.pf_pane, name="m2(f) and P(F)", sizing_mode="stretch_width")
        collapse_tab = pn.Column(
            pn.Row(pn.Column(self.phi_slider, self.nu_slider), pn.Column(self.fc_slider, self.xmax_slider)),
            self.quality_pane.pane,
            pn.Row(self.fit_button, self.bootstrap, self.csv_download),
            self.fit_pane, self.collapse_note, self.all_sizes_box, self.collapse_pane, name="Collapse",
            sizing_mode="stretch_width",
        )
        universal_tab = pn.Column(
            self.u_sets,
            pn.Row(pn.Column(self.u_phi, self.u_nu), pn.Column(self.u_adjust, self.u_fc),
                   pn.Column(self.u_a, self.u_b)),
            pn.Row(self.u_fit_button, self.u_bootstrap), self.u_fit_pane, self.u_quality.pane, self.u_note, self.u_box,
            name="Universal collapse", sizing_mode="stretch_width",
        )
        tabs = pn.Tabs(packing_tab, m2_tab, collapse_tab, universal_tab, css_classes=["views"], dynamic=False,
                       sizing_mode="stretch_both")
        # From now on a view whose tab is hidden is not redrawn until it is shown (_shown): a collapse
        # step does not redraw the universal collapse, a threshold step does not repaint m2(f).
        tabs.param.watch(self._on_tab, "active")
        self._tabs = tabs
        return tabs

    def layout(self):
        """The page without a template (a plain Column): for notebooks and embedding."""
        return pn.Column(self.alert, pn.Row(pn.Column("### forcechains explorer", *self.sidebar(), width=SIDEBAR_WIDTH),
                                            self.tabs(), sizing_mode="stretch_both"), sizing_mode="stretch_both")

    def template(self, title="forcechains explorer"):
        """The served page: Panel's BootstrapTemplate, controls in the sidebar, the views in the main area.

        Everything it loads comes from the Panel server (Bootstrap's design has no web fonts, unlike
        Fast's and Material's, which fetch Google Fonts): the page works offline.
        """
        return pn.template.BootstrapTemplate(
            title=title, sidebar=self.sidebar(), main=[self.alert, self.tabs()], sidebar_width=SIDEBAR_WIDTH,
            header_background="#3b528b",
            # no busy spinner: it sent two messages around every slider step and cost the server
            # as much as the collapse update itself (measured, docs/app.md)
            busy_indicator=None)


def _in_background(name, doc, run, finish):
    """Run `run()` in a daemon thread, then `finish(result, error message or None, wall seconds)`.

    Any exception becomes a one-line message (an unexpected one is logged with its traceback to
    the terminal); `finish` is always scheduled on the session's document (which holds the Bokeh
    lock), or called directly without one. A session closed meanwhile is only logged.
    """
    def work():
        t0 = time.perf_counter()
        try:
            result, err = run(), None
        except ForceChainsError as exc:
            result, err = None, str(exc)
        except Exception as exc:  # a bug must not leave the button disabled and the page silent
            traceback.print_exc(file=sys.stderr)
            result, err = None, f"{type(exc).__name__}: {exc}".splitlines()[0]
        wall = time.perf_counter() - t0
        try:
            if doc is None:
                finish(result, err, wall)
            else:
                doc.add_next_tick_callback(lambda: finish(result, err, wall))
        except Exception as exc:
            _log_error(f"{name}: result not shown ({type(exc).__name__}: {exc})")

    threading.Thread(target=work, daemon=True, name=name).start()


def _fit_html(fit, bootstrap, wall):
    """An fss.Analysis in words: the combined estimate with its errors, the verdict and why."""
    def pm(name, q):
        value, stat, total = getattr(fit, q), getattr(fit, f"{q}_stat"), fit.total(q)
        if not np.isfinite(value):
            return f"{name}: no estimate"
        e = "" if not np.isfinite(stat) else f" ± {stat:.3f}"
        t = "" if not np.isfinite(total) else f" (total ± {total:.3f})"
        return f"{name} = <b>{value:.4f}</b>{e}{t}"

    verdict = "converged" if fit.converged else "<b>not converged</b>: " + "; ".join(html.escape(d) for d in fit.diagnostics)
    versus = ", ".join(f"ν {c['reference']:.4g} at {c['sigma']:.1f}σ" for c in fit.compare
                       if c.get("quantity") == "nu" and c.get("sigma") is not None and np.isfinite(c["sigma"]))
    return (
        f"<span class='fit-done'>auto-fit: the finite-size-scaling analysis ({bootstrap} bootstrap resamples, "
        f"{wall:.1f} s; as <code>forcechains collapse</code>):</span> "
        + ", ".join([pm("φ", "phi"), pm("ν", "nu"), pm("f_c", "fc")])
        + f". {verdict}." + (f" {versus}." if versus else "")
    )


def _estimate_html(est):
    """The fit panel's line about a stored estimate (file group /estimates/<table>), '' without one."""
    if not est:
        return ""
    return (f"<span class='fit-stored'>stored estimate of the package's analysis "
            f"(<i>{html.escape(est['source'])}</i>, in the file's /estimates):</span> "
            f"φ = <b>{est['phi']:.4f}</b>, ν = <b>{est['nu']:.4f}</b>, f_c = <b>{est['f_c']:.4f}</b> ⟨F⟩, "
            f"window x_max = {est['x_max']:.3g}; the sliders start there.")


def default_path():
    """The embedded default ensemble (generated and cached on first use)."""
    from ..data import default_ensemble

    return default_ensemble()


def data_root(path=None, data_dir=None):
    """The page's DataRoot: `data_dir`, else FILE's directory, else the cwd; FILE and the shipped ensemble open too."""
    from ..data import SHIPPED

    return DataRoot.for_file(path, data_dir, allowed=(SHIPPED,))


def create_app(path=None, backend="canvas", root=None):
    """The explorer for `path` (None: the default ensemble) as a Panel template; the page opens files under `root`."""
    root = data_root(path) if root is None else root
    if path is None:
        try:
            path = default_path()
            root.allowed.add(os.path.realpath(path))
        except ForceChainsError as exc:
            _log_error(exc)
            path = ""
    return Explorer(path, backend=backend, root=root).template()


def _session_args():
    """(FILE or None, --data-dir or None, backend) of `panel serve ... --args [FILE] [--data-dir DIR]` and `?backend=`."""
    args = [a for a in sys.argv[1:] if a]
    data_dir = None
    if "--data-dir" in args:
        k = args.index("--data-dir")
        if k + 1 >= len(args):
            raise InvalidInputError("--data-dir: expected a directory, got none")
        data_dir = args.pop(k + 1)
        args.pop(k)
    q = pn.state.session_args or {}
    backend = q.get("backend", [b"canvas"])[0].decode()
    return (args[0] if args else None), data_dir, (backend if backend in ("canvas", "webgl", "svg") else "canvas")


def serve_session():
    """Make this browser session's explorer servable: the body of a `panel serve` script."""
    path, data_dir, backend = _session_args()
    create_app(path, backend=backend, root=data_root(path, data_dir)).servable()
