"""The explorer's plots and the column data they show, built from library records.

The packing view is a plain Bokeh figure (PackingFigure): a threshold step sends only the bond
colour column and the kept-bond indices, which keeps its browser redraw cheap (measured by
`forcechains bench app`). m2(f), P(F), the collapse and the universal collapse are HoloViews
elements (`*_element`), rendered once per selection; a slider step or sample switch then assigns
only the changed columns to their Bokeh sources (`Live`). No Panel import here.

Units: lengths in the mean radius R (axes x/R, y/R); thresholds and forces in units of the
sample's own mean normal force <F>; m2 dimensionless (cluster sizes are numbers of bonds).
"""
from __future__ import annotations

import numpy as np
from bokeh.core.property.validation import without_property_validation
from bokeh.models import CDSView, ColumnDataSource, DataRange1d, IndexFilter, LinearColorMapper
from bokeh.plotting import figure

from .colours import BELOW, PALETTE

SIZE_COLOURS = ["#440154", "#3b528b", "#21918c", "#5ec962", "#e5a000", "#d62728", "#8c564b", "#7f7f7f"]
TOOLS = "pan,wheel_zoom,box_zoom,reset,save"


def _figure(name, **kw):
    """A Bokeh figure whose save tool writes `forcechains_<name>.png` without asking for a name."""
    from bokeh.models import SaveTool

    fig = figure(name=name, tools=TOOLS, **kw)
    fig.select_one(SaveTool).filename = f"forcechains_{name}"
    fig.toolbar.logo = None
    return fig


def bond_width_scale(network, plot_width) -> float:
    """Pixels per unit F/<F>: a bond carrying the mean force is drawn 0.3 mean radii wide (0.4-4 px)."""
    extent = float(np.max(network.box)) if network.box is not None else 1.0
    px_per_length = plot_width / max(extent, 1e-12)
    radius = float(np.mean(network.radii)) if network.radii is not None and network.n_nodes else 1.0
    return float(np.clip(0.3 * radius * px_per_length, 0.4, 4.0))


def bond_columns(network, scale) -> dict:
    """Segment columns of a network's bonds, weakest first so strong chains are drawn on top.

    Bonds across the periodic boundary are drawn from grain i along the minimum-image branch
    vector (so they leave the cell instead of crossing it). `bond` is the bond's index in the
    network, `w` the line width in pixels, proportional to F / <F>.
    """
    mean = float(network.force.mean()) if network.n_contacts else 1.0
    order = np.argsort(network.force, kind="stable")
    pos = network.positions
    x0 = pos[network.i[order]]
    if network.branch is not None:
        x1 = x0 + network.branch[order]
    else:
        x1 = pos[network.j[order]]
    return {
        "x0": x0[:, 0].copy(), "y0": x0[:, 1].copy(), "x1": x1[:, 0].copy(), "y1": x1[:, 1].copy(),
        "w": (scale * network.force[order] / (mean if mean > 0 else 1.0)).astype(np.float32),
        "bond": order.astype(np.int32),
        "c": np.zeros(order.shape[0], dtype=np.int32),
    }


class PackingFigure:
    """The packing view: one figure whose sources are refilled when the selected network changes.

    Disks at their true radii (rattlers white), the cell or piece outline dashed, bonds as
    segments of width proportional to F / <F>, coloured by the column `c` (see colours.cluster_colours).
    """

    def __init__(self, width=800, backend="canvas"):
        self.width = width  # nominal: the bond widths are scaled for it; the figure fills its pane
        self.fig = _figure(
            "packing", sizing_mode="stretch_both", min_width=300, min_height=300, output_backend=backend,
            match_aspect=True, x_range=DataRange1d(range_padding=0.04), y_range=DataRange1d(range_padding=0.04),
            x_axis_label="x / R̄", y_axis_label="y / R̄",
        )
        self.fig.grid.visible = False
        self.fig.toolbar.logo = None
        self.disks = ColumnDataSource({"x": [], "y": [], "r": [], "fill": []}, name="disks")
        self.outline = ColumnDataSource({"left": [0.0], "right": [1.0], "bottom": [0.0], "top": [1.0]}, name="outline")
        cols = ("x0", "y0", "x1", "y1", "w")
        self.background = ColumnDataSource({k: [] for k in cols}, name="bonds_all")
        self.bonds = ColumnDataSource({k: [] for k in cols + ("bond", "c")}, name="bonds")
        self.kept = IndexFilter(indices=[], name="kept_bonds")
        self.fig.circle("x", "y", radius="r", source=self.disks, fill_color="fill", line_color="#a8a8a8",
                        line_width=0.6)
        box = self.fig.quad(left="left", right="right", bottom="bottom", top="top", source=self.outline, fill_alpha=0,
                            line_color="#555555", line_dash="dashed")
        # the view is the cell or piece outline (padded), at equal scales in x and y whatever the pane's shape
        self.fig.x_range.renderers = self.fig.y_range.renderers = [box]
        self.fig.segment("x0", "y0", "x1", "y1", source=self.background, line_width="w", line_cap="round",
                         line_color=BELOW)
        cmap = LinearColorMapper(palette=PALETTE, low=-0.5, high=len(PALETTE) - 0.5)
        # The bonds with F > f are drawn on the overlay layer through an index filter: a threshold
        # step then sends the colour column and the kept indices and repaints only that layer, not
        # the disks and grey bonds of the primary layer (measured by `forcechains bench app`).
        self.cmap = cmap
        self.coloured = self._coloured_renderer(self.bonds, self.kept)

    def _coloured_renderer(self, source, kept):
        return self.fig.segment("x0", "y0", "x1", "y1", source=source, view=CDSView(filter=kept), line_width="w",
                                line_cap="round", line_color={"field": "c", "transform": self.cmap}, level="overlay")

    # Bokeh checks a list property item by item in Python (~40 ms for 20k kept-bond indices, with
    # the GIL held, stalling every session); the arrays set here are int32/float numpy by construction.
    @without_property_validation
    def show(self, network, colours, title=""):
        """Refill every source for `network`, with the bond colours (network order) already set.

        The colours come with the data: a source whose colour column is uniform for a moment
        (all 'below f') and then changes length trips BokehJS's uniform-vector shortcut.
        """
        box = network.box if network.box is not None else np.ptp(network.positions, axis=0)
        lx, ly = float(box[0]), float(box[1])
        rattler = network.rattler if network.rattler is not None else np.zeros(network.n_nodes, bool)
        self.disks.data = {"x": network.positions[:, 0], "y": network.positions[:, 1], "r": network.radii,
                           "fill": np.where(rattler, "#ffffff", "#efefef")}
        self.outline.data = {"left": [0.0], "right": [lx], "bottom": [0.0], "top": [ly]}
        cols = bond_columns(network, bond_width_scale(network, self.width))
        self.background.data = {k: cols[k] for k in ("x0", "y0", "x1", "y1", "w")}
        c = np.asarray(colours, np.int32)[cols["bond"]]
        cols["c"] = c
        # A new source, filter and renderer for a new network: BokehJS caches per-renderer
        # visuals and filter masks at the old length, and refilling them in place can paint
        # once with mismatched lengths (seen as console errors when switching files).
        self.bonds = ColumnDataSource(cols, name="bonds")
        self.kept = IndexFilter(indices=np.flatnonzero(c).astype(np.int32), name="kept_bonds")
        old = self.coloured
        self.coloured = self._coloured_renderer(self.bonds, self.kept)
        self.fig.renderers = [r for r in self.fig.renderers if r is not old]
        self.fig.title.text = title

    @without_property_validation
    def set_colours(self, colours):
        """Send only the colour column and the kept indices (`colours` per bond, network order; 0 = F <= f)."""
        c = np.asarray(colours, np.int32)[self.bonds.data["bond"]]
        self.bonds.data["c"] = c
        self.kept.indices = np.flatnonzero(c).astype(np.int32)


def info_html(summary, f, n_bonds, kept, f_span=None) -> str:
    """The numbers beside the packing: clusters, largest size, m2, spanning."""
    spans = bool(summary.get("spans", False))
    span = "yes" if spans else "no"
    if f_span is not None and np.isfinite(f_span):
        span += f" (f_span = {f_span:.3f} ⟨F⟩)"
    return (
        f"<b>f = {f:.3f} ⟨F⟩</b> &nbsp; bonds kept (F &gt; f): {kept} of N = {n_bonds}<br>"
        f"clusters: <b class='n-clusters'>{int(summary['n_clusters'])}</b> &nbsp; "
        f"largest: <b>{int(summary['s_max'])}</b> bonds &nbsp; "
        f"m2 = <b>{float(summary['m2']):.4g}</b> &nbsp; spanning: <b>{span}</b>"
    )


def hist_columns(edges, density) -> dict:
    """Quad columns of a histogram on a log axis (empty bins dropped)."""
    edges = np.asarray(edges, float)
    density = np.asarray(density, float)
    keep = density > 0
    floor = density[keep].min() / 10 if keep.any() else 1e-6
    return {"left": edges[:-1][keep], "right": edges[1:][keep], "top": density[keep],
            "bottom": np.full(int(keep.sum()), floor)}


def step_columns(thresholds, m2) -> dict:
    """A sweep's m2 at its (decreasing) thresholds as an increasing-f curve for step mode "after".

    Point i holds from f[i] to f[i+1]. Between two thresholds the kept bonds (F > f) are those of
    the upper threshold's step, so each value moves one point left of its threshold; below the
    weakest bond the last step holds from f = 0, and at or above the strongest bond m2 = 0
    (as forcechains.network.m2_on_grid).
    """
    t = np.asarray(thresholds, float)[::-1]
    v = np.asarray(m2, float)[::-1]
    if t.size == 0:
        return {"f": t, "m2": v}
    f = np.concatenate(([min(0.0, t[0])], t))
    return {"f": f, "m2": np.concatenate((v, [0.0]))}


# ---------------------------------------------------------------------- the collapse
def collapse_data(x, y, dy, size_index, n_sizes):
    """(points columns, lines columns) of the library's `collapsed(...)` output, sorted in x per size.

    `size_index`: per point its size's position 0 .. n_sizes - 1 among the sizes drawn.
    """
    xs, ys, lo, hi = [], [], [], []
    for q in range(n_sizes):
        sel = size_index == q
        a, b, d = x[sel], y[sel], dy[sel]
        if a.size > 1 and np.any(np.diff(a) < 0):  # x = (f - f_c) N^(1/(2 nu)) is already increasing in f
            o = np.argsort(a, kind="stable")
            a, b, d = a[o], b[o], d[o]
        xs.append(a)
        ys.append(b)
        lo.append(b - d)
        hi.append(b + d)
    cat = (lambda v: np.concatenate(v) if v else np.empty(0))  # noqa: E731
    return {"x": cat(xs), "y": cat(ys), "lo": cat(lo), "hi": cat(hi)}, {"xs": xs, "ys": ys}


def size_colour(q):
    """The colour of size q of a table (its index in table.sizes): a size keeps it whichever sizes are drawn."""
    return SIZE_COLOURS[q % len(SIZE_COLOURS)]


SET_COLOURS = ["#1f77b4", "#d62728", "#2ca02c", "#ff7f0e", "#9467bd", "#8c564b", "#e377c2", "#17becf"]


def collapse_view_range(points, x_max, factor=2.5):
    """(x0, x1, y0, y1): the window widened by `factor`, y fitted to the points inside it."""
    x0, x1 = -factor * x_max, factor * x_max
    inside = (points["x"] >= x0) & (points["x"] <= x1)
    ys = np.concatenate([points["lo"][inside], points["hi"][inside]])
    ys = ys[np.isfinite(ys)]
    if ys.size == 0:
        return x0, x1, 0.0, 1.0
    lo, hi = float(ys.min()), float(ys.max())
    pad = 0.05 * (hi - lo) if hi > lo else max(abs(hi), 1e-12) * 0.1
    return x0, x1, lo - pad, hi + pad


# ---------------------------------------------------------------------- HoloViews views
# m2(f), P(F), the collapse and the universal collapse are HoloViews elements (bokeh backend),
# rendered once (per table, per choice of tables) by a Panel HoloViews pane. Hooks give the Bokeh
# figures and sources stable names (tests and `forcechains bench app` find them by name), the save
# tool a file name, and record the figure, sources and glyphs in a `Live` registry: a slider step
# or a sample switch then assigns the new columns to those Bokeh sources directly, as the plain
# Bokeh views did. Going through HoloViews (DynamicMap + Pipe) cost ~450-600 ms of server time per
# collapse slider step (measured by `forcechains bench app`, see docs/app.md).
import holoviews as hv  # noqa: E402
import holoviews.plotting.bokeh  # noqa: E402,F401  (registers the bokeh backend for .opts)

hv.Store.set_current_backend("bokeh")


class Live:
    """The Bokeh models HoloViews made for one rendered plot, by key: figures, sources, glyphs.

    Filled by the hooks at render time (a pane rendered again, e.g. on another page of the same
    session, adds its models too: every update goes to all of them).
    """

    def __init__(self):
        self.figures, self.sources, self.glyphs = [], {}, {}
        self._shared = {}  # (figure id, key) -> the shared source of that figure
        self._sent = {}  # source id -> the columns it holds (what the browser has)
        self._legend = {}  # figure id -> [(label, renderer)]: renderers to add to the legend entry `label`

    def _add(self, table, key, model):
        if model is not None:
            items = table.setdefault(key, [])
            if all(m is not model for m in items):
                items.append(model)

    @property
    def ready(self):
        return bool(self.figures)

    def set_data(self, key, data):
        """Replace source `key`'s columns in one assignment (one message per source)."""
        for src in self.sources.get(key, ()):
            src.data = data

    def shared_source(self, fig, key, columns):
        """The source `key` of figure `fig`, made from `columns` when the first element asks for it."""
        src = self._shared.get((fig.id, key))
        if src is None:
            src = self._shared[(fig.id, key)] = ColumnDataSource(dict(columns), name=key)
            self._sent[src.id] = dict(columns)
            self._add(self.sources, key, src)
        return src

    def set_columns(self, key, columns):
        """Send only the columns of source `key` whose values changed (one ColumnDataChanged event
        per source, naming those columns; nothing when none changed)."""
        for src in self.sources.get(key, ()):
            sent = self._sent.setdefault(src.id, {})
            changed = {k: v for k, v in columns.items() if not _same_column(v, sent.get(k))}
            if changed:
                src.data.update(changed)
                sent.update(changed)

    def set_ranges(self, x=None, y=None, reset=True):
        for fig in self.figures:
            for rng, v in ((fig.x_range, x), (fig.y_range, y)):
                if v is not None and (rng.start, rng.end) != tuple(v):
                    kw = dict(start=v[0], end=v[1])
                    if reset:
                        kw.update(reset_start=v[0], reset_end=v[1])
                    rng.update(**kw)

    def set_glyph(self, key, **props):
        for g in self.glyphs.get(key, ()):
            g.update(**props)


def _same_column(a, b):
    if b is None:
        return False
    if isinstance(a, list) or isinstance(b, list):
        return (isinstance(a, list) and isinstance(b, list) and len(a) == len(b)
                and all(_same_column(u, v) for u, v in zip(a, b)))
    a, b = np.asarray(a), np.asarray(b)
    return a.shape == b.shape and np.array_equal(a, b, equal_nan=a.dtype.kind == "f" and b.dtype.kind == "f")


def figure_hook(name, backend="canvas", live=None):
    """HoloViews hook: figure `name`, output backend, no logo, the save tool writes forcechains_<name>.png."""
    from bokeh.models import SaveTool

    def hook(plot, element):
        fig = plot.state
        fig.name = name
        fig.output_backend = backend
        fig.toolbar.logo = None
        for tool in fig.select(SaveTool):
            tool.filename = f"forcechains_{name}"
        if live is not None and all(f is not fig for f in live.figures):
            live.figures.append(fig)
        if live is not None:  # lines drawn from a shared source join their size's legend entry (shared_hook)
            extra = live._legend.get(fig.id, ())
            for legend in fig.legend:
                for item in legend.items:
                    label = getattr(item.label, "value", item.label)
                    add = [r for lab, r in extra if lab == label and r not in item.renderers]
                    if add:
                        item.renderers = add + list(item.renderers)
    return hook


def shared_hook(key, columns, rows, live, legend=None):
    """HoloViews hook: the element's glyph draws from its figure's shared source `key` (Live.shared_source,
    made from `columns`), only the `rows` of this element (an IndexFilter); `legend`: the label of the
    legend entry the glyph joins (HoloViews leaves Paths out of the legend).

    Several elements then share one source, so an update sends one event per source, not per element.
    """
    rows = np.asarray(rows, dtype=np.int32)

    def hook(plot, element):
        renderer, fig = plot.handles.get("glyph_renderer"), plot.state
        if renderer is None:
            return
        src = live.shared_source(fig, key, columns)
        renderer.data_source = src
        renderer.view = CDSView(filter=IndexFilter(indices=rows))
        if legend is not None:
            live._legend.setdefault(fig.id, []).append((legend, renderer))
    return hook


def source_hook(name, live=None):
    """HoloViews hook: the element's ColumnDataSource is called `name` (and is recorded in `live`)."""
    def hook(plot, element):
        src = plot.handles.get("source")
        if src is not None and src.name != name:
            src.name = name
        if live is not None:
            live._add(live.sources, name, src)
    return hook


def glyph_hook(name, live):
    """HoloViews hook: record the element's glyph (e.g. the BoxAnnotation of a VSpan) in `live`."""
    def hook(plot, element):
        live._add(live.glyphs, name, plot.handles.get("glyph"))
    return hook


def _common(name, backend, live=None, **kw):
    return dict(hooks=[figure_hook(name, backend, live)], responsive=True, framewise=True, tools=[],
                default_tools=["pan", "wheel_zoom", "box_zoom", "reset", "save"], active_tools=["pan", "wheel_zoom"],
                show_grid=False, **kw)


def steps_post(f, y):
    """The vertices of a step curve held from f[i] to f[i+1] (as HoloViews' interpolation='steps-post')."""
    f, y = np.asarray(f, float), np.asarray(y, float)
    if f.size < 2:
        return {"f": f, "m2": y}
    xs = np.empty(2 * f.size - 1)
    ys = np.empty(2 * f.size - 1)
    xs[0::2], xs[1::2] = f, f[1:]
    ys[0::2], ys[1::2] = y, y[:-1]
    return {"f": xs, "m2": ys}


def m2_element(data, live=None):
    """m2(f): the set's mean ± s.e. (Area, Curve) and the sample's sweep as a step curve.

    `data["sample_f"]`, `data["sample_m2"]`: the step curve's vertices (steps_post of step_columns),
    drawn as a plain Curve so that a sample switch can assign them to the source `m2_sample`.
    """
    band = hv.Area({"f": data["f"], "lo": data["lo"], "hi": data["hi"]}, "f", ["lo", "hi"],
                   label="ensemble mean ± s.e.").opts(color="#3b528b", alpha=0.25, line_alpha=0,
                                                     framewise=True, hooks=[source_hook("m2_band", live)])
    mean = hv.Curve({"f": data["f"], "m2": data["m2"]}, "f", "m2", label="ensemble mean").opts(
        color="#3b528b", line_width=2, framewise=True, hooks=[source_hook("m2_mean", live)])
    sample = hv.Curve({"f": data["sample_f"], "m2": data["sample_m2"]}, "f", "m2", label="this sample").opts(
        color="#d62728", line_width=1.5, framewise=True, hooks=[source_hook("m2_sample", live)])
    return band * mean * sample


def band_columns(f, lo, hi):
    """The m2_band source's polygon (HoloViews' Area as a Patch: along hi, back along lo)."""
    f, lo, hi = (np.asarray(a, float) for a in (f, lo, hi))
    return {"x": np.concatenate([f, f[::-1]]), "y": np.concatenate([hi, lo[::-1]])}


def m2_ranges(data):
    """(x range, y range) of the m2 view: f from 0 to the largest threshold, m2 from 0 to 5% above its top."""
    fs = [np.asarray(data[k], float) for k in ("f", "sample_f")]
    ys = [np.asarray(data[k], float) for k in ("hi", "m2", "sample_m2")]
    fs = np.concatenate(fs)
    ys = np.concatenate(ys)
    fs, ys = fs[np.isfinite(fs)], ys[np.isfinite(ys)]
    x1 = float(fs.max()) if fs.size else 1.0
    y1 = float(ys.max()) if ys.size else 1.0
    x0 = min(0.0, float(fs.min())) if fs.size else 0.0
    y0 = min(0.0, float(ys.min())) if ys.size else 0.0
    return (x0, x1 if x1 > x0 else x0 + 1.0), (y0, 1.05 * y1 if y1 > y0 else y0 + 1.0)


def empty_m2():
    e = np.empty(0)
    return {"f": e, "lo": e, "hi": e, "m2": e, "sample_f": e, "sample_m2": e}


def hist_element(data, live=None):
    """P(F/<F>) on a log scale and P(|F_t|/<F>) when the set has tangential forces, as bars (Rectangles:
    hv.Histogram drops its log-axis bottom column when a DynamicMap updates it); empty bins not drawn."""
    f = hv.Dimension("F", label="F / ⟨F⟩")
    p = hv.Dimension("P", label="P(F / ⟨F⟩)", range=data["ylim"])
    layers = []
    for key, label, colour, alpha in (("normal", "normal F / ⟨F⟩", "#21918c", 0.6),
                                      ("tangential", "tangential |F_t| / ⟨F⟩", "#e5a000", 0.45)):
        c = data[key]
        layers.append(hv.Rectangles((c["left"], c["bottom"], c["right"], c["top"]), [f, p, "x1", "y1"],
                                    label=label).opts(
            color=colour, alpha=alpha, line_color=colour, framewise=True,
            hooks=[source_hook("pf_hist" if key == "normal" else "pf_tangential", live)]))
    return hv.Overlay(layers)


def hist_data(edges, density, tangential=None):
    """Bars of hist_element (hist_columns of each component) and the log axis' range."""
    normal = hist_columns(edges, density)
    tan = hist_columns(edges, np.zeros(len(edges) - 1) if tangential is None else tangential)
    tops = np.concatenate([normal["top"], tan["top"]])
    floor = float(tops.min()) / 10 if tops.size else 1e-6
    top = float(tops.max()) * 2 if tops.size else 1.0
    normal["bottom"] = np.full(normal["top"].shape, floor)
    tan["bottom"] = np.full(tan["top"].shape, floor)
    return {"normal": normal, "tangential": tan, "ylim": (floor, top)}


def empty_hist():
    return hist_data(np.linspace(0.0, 6.0, 2), np.zeros(1))


def _ranged(data, x_label, y_label):
    """x and y Dimensions carrying the frame's view range (with framewise=True HoloViews follows them)."""
    x0, x1, y0, y1 = data["range"]
    return hv.Dimension("x", label=x_label, range=(x0, x1)), hv.Dimension("y", label=y_label, range=(y0, y1))


def error_path(x, lo, hi):
    """Every error bar of the points as one path: (x, lo) -> (x, hi), NaN between bars (one stroke to paint)."""
    n = len(x)
    ex, ey = np.full(3 * n, np.nan), np.full(3 * n, np.nan)
    ex[0::3] = ex[1::3] = x
    ey[0::3], ey[1::3] = lo, hi
    return ex, ey


def collapse_columns(data):
    """The two shared sources of a collapse frame: `lines` (one row per size, then one row holding
    every error bar) and `points` (every point, the sizes one after another)."""
    points, lines = data["points"], data["lines"]
    ex, ey = error_path(points["x"], points["lo"], points["hi"])
    return ({"xs": list(lines["xs"]) + [ex], "ys": list(lines["ys"]) + [ey]},
            {"x": points["x"], "y": points["y"]})


def _size_rows(points, n_sizes):
    """Rows of each size in the points source (contiguous, as collapse_data orders them)."""
    counts = np.bincount(np.asarray(points["size"], int), minlength=n_sizes)[:n_sizes]
    ends = np.cumsum(counts)
    return [np.arange(e - c, e, dtype=np.int32) for c, e in zip(counts, ends)]


def collapse_element(data, sizes, x_label, y_label, name="collapse", live=None, colours=None, in_fit=None):
    """N^-phi m2 against (f - f_c) N^(1/(2 nu)) for the drawn sizes: the window (VSpan), per size a
    line (Path) and its points (Scatter), one colour and one legend entry per size, and the error
    bars of all points (one Path, NaN between bars).

    `sizes`: N of each drawn size; `colours`: their colours (default: SIZE_COLOURS in order);
    `in_fit`: per size whether it is in S and the fit (default all). A size outside it is drawn
    dashed with open markers, its legend entry saying "not in fit".

    All sizes draw from two Bokeh sources (`<name>_lines`, `<name>_points`, see shared_hook), each
    element through an IndexFilter on its rows, so a slider step sends two column updates
    whatever the number of sizes (one source per size made the browser wait for 11 updates).
    Constant colours per element (a colour mapped through a dimension costs a transform per
    update). `data`: collapse_frame's output.
    """
    live = Live() if live is None else live
    xd, yd = _ranged(data, x_label, y_label)
    points, lines = data["points"], data["lines"]
    n = len(sizes)
    colours = [size_colour(q) for q in range(n)] if colours is None else list(colours)
    in_fit = [True] * n if in_fit is None else [bool(v) for v in in_fit]
    labels = [f"N = {size:.0f}" + ("" if fit else " (not in fit)") for size, fit in zip(sizes, in_fit)]
    line_cols, point_cols = collapse_columns(data)
    rows = _size_rows(points, n)
    layers = [hv.VSpan(-data["x_max"], data["x_max"]).opts(color="#ffe08a", alpha=0.25, line_alpha=0,
                                                           hooks=[glyph_hook("window", live)])]
    for q in range(n):
        style = {} if in_fit[q] else {"line_dash": "dashed", "alpha": 0.6}
        layers.append(hv.Path([{"x": lines["xs"][q], "y": lines["ys"][q]}], [xd, yd], label=labels[q]).opts(
            color=colours[q], line_width=1.2, framewise=True,
            hooks=[shared_hook(f"{name}_lines", line_cols, [q], live, legend=labels[q])], **style))
    layers.append(hv.Path([{"x": line_cols["xs"][n], "y": line_cols["ys"][n]}], [xd, yd]).opts(
        color="#777777", line_alpha=0.45, line_width=1, framewise=True,
        hooks=[shared_hook(f"{name}_lines", line_cols, [n], live)]))
    for q in range(n):
        sel = rows[q]
        style = ({"line_alpha": 0} if in_fit[q] else
                 {"fill_alpha": 0, "line_color": colours[q], "line_alpha": 0.8, "line_width": 1})
        layers.append(hv.Scatter((points["x"][sel], points["y"][sel]), xd, yd, label=labels[q]).opts(
            color=colours[q], size=3.5 if in_fit[q] else 4.5, framewise=True,
            hooks=[shared_hook(f"{name}_points", point_cols, sel, live)], **style))
    return hv.Overlay(layers).opts(xlabel=x_label, ylabel=y_label)  # a Path first: its kdims' labels are not used


def collapse_update(live, data, n_sizes, name="collapse"):
    """Send a collapse_frame's changed columns to the two shared sources (a phi step changes only
    the y columns, a nu or f_c step only the x columns), move the window and set the view range."""
    line_cols, point_cols = collapse_columns(data)
    live.set_columns(f"{name}_lines", line_cols)
    live.set_columns(f"{name}_points", point_cols)
    live.set_glyph("window", left=-data["x_max"], right=data["x_max"])
    x0, x1, y0, y1 = data["range"]
    live.set_ranges((x0, x1), (y0, y1))


def collapse_frame(x, y, dy, size_index, n_sizes, x_max):
    """What collapse_element draws, from the library's `collapsed(...)` output (`size_index`: the
    position 0 .. n_sizes - 1 of each point's size among those drawn)."""
    points, lines = collapse_data(np.asarray(x), np.asarray(y), np.asarray(dy), np.asarray(size_index), n_sizes)
    points["size"] = np.repeat(np.arange(n_sizes), [len(a) for a in lines["xs"]])
    return {"points": points, "lines": lines, "x_max": x_max, "range": collapse_view_range(points, x_max)}


def empty_collapse(n_sizes, x_max=1.0):
    e = np.empty(0)
    return collapse_frame(e, e, e, np.empty(0, int), n_sizes, x_max)


def universal_columns(data):
    """The shared sources of a universal frame: `lines` (per table its lines, then one row of its
    error bars) and `points` (every table's points, one table after another)."""
    xs, ys, px, py = [], [], [], []
    for points, lines in data["tables"]:
        ex, ey = error_path(points["x"], points["lo"], points["hi"])
        xs += list(lines["xs"]) + [ex]
        ys += list(lines["ys"]) + [ey]
        px.append(points["x"])
        py.append(points["y"])
    cat = (lambda v: np.concatenate(v) if v else np.empty(0))  # noqa: E731
    return {"xs": xs, "ys": ys}, {"x": cat(px), "y": cat(py)}


def universal_element(data, names, x_label, y_label, live=None):
    """B N^-phi m2 against A (f - f_c) N^(1/(2 nu)) for several tables, one colour per table (paper Fig. 3).

    `data`: per table (points, lines) of collapse_data, x_max, the view range. As in the collapse,
    every table draws from two shared sources (`universal_lines`, `universal_points`).
    """
    live = Live() if live is None else live
    xd, yd = _ranged(data, x_label, y_label)
    line_cols, point_cols = universal_columns(data)
    layers = [hv.VSpan(-data["x_max"], data["x_max"]).opts(color="#ffe08a", alpha=0.25, line_alpha=0,
                                                           hooks=[glyph_hook("window", live)])]
    row = start = 0
    for q, (name, (points, lines)) in enumerate(zip(names, data["tables"])):
        c = SET_COLOURS[q % len(SET_COLOURS)]
        k = len(lines["xs"])
        line_rows = list(range(row, row + k))
        layers.append(hv.Path([{"x": a, "y": b} for a, b in zip(lines["xs"], lines["ys"])], [xd, yd]).opts(
            color=c, line_width=1.0, alpha=0.8, framewise=True,
            hooks=[shared_hook("universal_lines", line_cols, line_rows, live)]))
        layers.append(hv.Path([{"x": line_cols["xs"][row + k], "y": line_cols["ys"][row + k]}], [xd, yd]).opts(
            color=c, line_alpha=0.35, line_width=1, framewise=True,
            hooks=[shared_hook("universal_lines", line_cols, [row + k], live)]))
        row += k + 1
        sel = np.arange(start, start + len(points["x"]), dtype=np.int32)
        start += len(points["x"])
        layers.append(hv.Scatter({"x": points["x"], "y": points["y"]}, xd, yd, label=name).opts(
            color=c, size=3.5, line_alpha=0, framewise=True,
            hooks=[shared_hook("universal_points", point_cols, sel, live)]))
    return hv.Overlay(layers).opts(xlabel=x_label, ylabel=y_label)


def universal_update(live, data):
    """Send a universal frame's changed columns to the two shared sources."""
    line_cols, point_cols = universal_columns(data)
    live.set_columns("universal_lines", line_cols)
    live.set_columns("universal_points", point_cols)
    live.set_glyph("window", left=-data["x_max"], right=data["x_max"])
    x0, x1, y0, y1 = data["range"]
    live.set_ranges((x0, x1), (y0, y1))
