"""Bokeh figures of the explorer and the column data they show, built from library records.

The figures are built once per selection; a slider step then replaces only the columns that
change (the bond colour index for the threshold, x/y for the collapse), which is what keeps the
browser redraw cheap (measured by `forcechains bench app`). No Panel import here.

Units: lengths in the mean radius R (axes x/R, y/R); thresholds and forces in units of the
sample's own mean normal force <F>; m2 dimensionless (cluster sizes are numbers of bonds).
"""
from __future__ import annotations

import numpy as np
from bokeh.core.property.validation import without_property_validation
from bokeh.models import (BoxAnnotation, CDSView, ColumnDataSource, IndexFilter, Legend, LegendItem, LinearColorMapper,
                          Range1d, Span)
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

    def __init__(self, width=620, backend="canvas"):
        self.width = width
        self.fig = _figure(
            "packing", width=width, height=width, output_backend=backend, match_aspect=True,
            x_range=Range1d(0, 1), y_range=Range1d(0, 1), x_axis_label="x / R̄", y_axis_label="y / R̄",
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
        self.fig.quad(left="left", right="right", bottom="bottom", top="top", source=self.outline, fill_alpha=0,
                      line_color="#555555", line_dash="dashed")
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
        pad = 0.04 * max(lx, ly)
        self.fig.height = max(200, int(round(self.width * (ly + 2 * pad) / (lx + 2 * pad))))
        self.fig.x_range.update(start=-pad, end=lx + pad, reset_start=-pad, reset_end=lx + pad)
        self.fig.y_range.update(start=-pad, end=ly + pad, reset_start=-pad, reset_end=ly + pad)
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


# ---------------------------------------------------------------------- m2(f) and P(F)
def m2_figure(width=520, height=330, backend="canvas"):
    """m2(f): the sample's curve, the set's mean with its error band, a marker at f."""
    fig = _figure("m2", width=width, height=height, output_backend=backend,
                 x_axis_label="f / ⟨F⟩", y_axis_label="m₂(f)  (largest cluster excluded, per bond)")
    fig.toolbar.logo = None
    src = {
        "band": ColumnDataSource({"f": [], "lo": [], "hi": []}, name="m2_band"),
        "mean": ColumnDataSource({"f": [], "m2": []}, name="m2_mean"),
        "sample": ColumnDataSource({"f": [], "m2": []}, name="m2_sample"),
    }
    fig.varea("f", "lo", "hi", source=src["band"], fill_color="#3b528b", fill_alpha=0.25,
              legend_label="ensemble mean ± s.e.")
    fig.line("f", "m2", source=src["mean"], line_color="#3b528b", line_width=2, legend_label="ensemble mean")
    fig.step("f", "m2", source=src["sample"], mode="after", line_color="#d62728", line_width=1.5,
             legend_label="this sample")
    marker = Span(location=1.0, dimension="height", line_color="#111111", line_dash="dashed", line_width=1.5,
                  level="overlay")  # moving it repaints only the overlay layer
    fig.add_layout(marker)
    fig.legend.location = "top_right"
    fig.legend.label_text_font_size = "9pt"
    return fig, src, marker


def hist_figure(width=520, height=260, backend="canvas"):
    """P(F/<F>) of the set (and P(|F_t|/<F>) for frictional sets), log scale, the threshold marked."""
    fig = _figure("pf", width=width, height=height, output_backend=backend, y_axis_type="log",
                  x_axis_label="F / ⟨F⟩", y_axis_label="P(F / ⟨F⟩)")
    fig.toolbar.logo = None
    src = ColumnDataSource({"left": [], "right": [], "top": [], "bottom": []}, name="pf_hist")
    tan = ColumnDataSource({"left": [], "right": [], "top": [], "bottom": []}, name="pf_tangential")
    fig.quad(left="left", right="right", top="top", bottom="bottom", source=src,
             fill_color="#21918c", fill_alpha=0.6, line_color="#21918c", legend_label="normal F / ⟨F⟩")
    fig.quad(left="left", right="right", top="top", bottom="bottom", source=tan,
             fill_color="#e5a000", fill_alpha=0.45, line_color="#e5a000", legend_label="tangential |F_t| / ⟨F⟩")
    fig.legend.location = "top_right"
    fig.legend.label_text_font_size = "9pt"
    marker = Span(location=1.0, dimension="height", line_color="#111111", line_dash="dashed", line_width=1.5,
                  level="overlay")  # moving it repaints only the overlay layer
    fig.add_layout(marker)
    return fig, {"normal": src, "tangential": tan}, marker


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
def collapse_figure(sizes, width=620, height=430, backend="canvas"):
    """N^-phi m2 against (f - f_c) N^(1/(2 nu)) for every size.

    Two sources whatever the number of sizes (fewer messages per slider step): `collapse_points`
    (x, y, lo, hi and a fixed colour per point, drawn as error bars and markers) and
    `collapse_lines` (one row per size). Returns (figure, points source, lines source, window box).
    """
    fig = _figure("collapse", width=width, height=height, output_backend=backend,
                 x_range=Range1d(-1, 1), y_range=Range1d(0, 1),
                 x_axis_label="x = (f − f_c) · N^(1/(2ν))   [f in ⟨F⟩]",
                 y_axis_label="y = N^(−φ) · m₂")
    fig.toolbar.logo = None
    window = BoxAnnotation(left=-1, right=1, fill_color="#ffe08a", fill_alpha=0.25, line_alpha=0)
    fig.add_layout(window)
    points = ColumnDataSource({"x": [], "y": [], "lo": [], "hi": [], "colour": []}, name="collapse_points")
    lines = ColumnDataSource({"xs": [], "ys": [], "colour": []}, name="collapse_lines")
    fig.segment("x", "lo", "x", "hi", source=points, line_color="colour", line_alpha=0.5)
    line_r = fig.multi_line("xs", "ys", source=lines, line_color="colour", line_width=1.2)
    fig.scatter("x", "y", source=points, size=3.5, color="colour")
    fig.add_layout(Legend(items=[LegendItem(label=f"N = {n:.0f}", renderers=[line_r], index=q)
                                 for q, n in enumerate(sizes)], location="top_right", label_text_font_size="9pt"))
    return fig, points, lines, window


def collapse_data(x, y, dy, size_index, n_sizes):
    """(points columns, lines columns) of the library's `collapsed(...)` output, sorted in x per size."""
    xs, ys, lo, hi, colour = [], [], [], [], []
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
        colour.extend([SIZE_COLOURS[q % len(SIZE_COLOURS)]] * a.size)
    cat = (lambda v: np.concatenate(v) if v else np.empty(0))  # noqa: E731
    return ({"x": cat(xs), "y": cat(ys), "lo": cat(lo), "hi": cat(hi), "colour": colour},
            {"xs": xs, "ys": ys, "colour": [SIZE_COLOURS[q % len(SIZE_COLOURS)] for q in range(n_sizes)]})


SET_COLOURS = ["#1f77b4", "#d62728", "#2ca02c", "#ff7f0e", "#9467bd", "#8c564b", "#e377c2", "#17becf"]


def universal_figure(names, width=620, height=430, backend="canvas"):
    """B N^-phi m2 against A (f - f_c) N^(1/(2 nu)) for several tables (paper Fig. 3).

    Per table one colour, a points source `universal_<q>` (x, y, lo, hi) and a lines source
    `universal_lines_<q>` (one row per size). Returns (figure, [(points, lines)], window box).
    """
    fig = _figure("universal", width=width, height=height, output_backend=backend,
                 x_range=Range1d(-1, 1), y_range=Range1d(0, 1),
                 x_axis_label="A · (f − f_c) · N^(1/(2ν))   [f in ⟨F⟩]", y_axis_label="B · N^(−φ) · m₂")
    fig.toolbar.logo = None
    window = BoxAnnotation(left=-1, right=1, fill_color="#ffe08a", fill_alpha=0.25, line_alpha=0)
    fig.add_layout(window)
    sources, items = [], []
    for q, name in enumerate(names):
        c = SET_COLOURS[q % len(SET_COLOURS)]
        points = ColumnDataSource({"x": [], "y": [], "lo": [], "hi": []}, name=f"universal_{q}")
        lines = ColumnDataSource({"xs": [], "ys": []}, name=f"universal_lines_{q}")
        fig.segment("x", "lo", "x", "hi", source=points, line_color=c, line_alpha=0.35)
        fig.multi_line("xs", "ys", source=lines, line_color=c, line_width=1.0, line_alpha=0.8)
        r = fig.scatter("x", "y", source=points, size=3.5, color=c)
        items.append(LegendItem(label=name, renderers=[r]))
        sources.append((points, lines))
    fig.add_layout(Legend(items=items, location="top_right", label_text_font_size="9pt", click_policy="hide"))
    return fig, sources, window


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
