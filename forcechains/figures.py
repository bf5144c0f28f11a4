"""Static figures of `forcechains reproduce`, drawn with HoloViews on the matplotlib backend.

Each function returns a HoloViews object; `save(obj, directory, stem)` writes stem.png and
stem.svg. Units: lengths in mean grain radii R̄ (the packings' unit), forces and thresholds f in
units of the sample's own mean normal force ⟨F⟩, N = number of bonds (docs/science.md).
"""
from __future__ import annotations

import os

import numpy as np

SIZE_COLOURS = ("#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2", "#7f7f7f")
LARGEST = "#d62728"
OTHERS = "#1f3b73"
BACKGROUND = "#c8c8c8"


def _hv():
    import holoviews as hv

    if "matplotlib" not in hv.Store.renderers:
        hv.extension("matplotlib", logo=False)
    return hv


def save(obj, directory, stem, dpi=110) -> list[str]:
    """Write `obj` as <stem>.png and <stem>.svg into `directory`; returns the two paths."""
    hv = _hv()
    paths = []
    for ext in ("png", "svg"):
        path = os.path.join(directory, f"{stem}.{ext}")
        kw = {"dpi": dpi} if ext == "png" else {}
        hv.save(obj, path, backend="matplotlib", fmt=ext, **kw)
        paths.append(path)
    return paths


def _segments(network, bonds):
    """Segment columns of the given bond indices (periodic bonds drawn along the branch vector)."""
    pos = network.positions
    x0 = pos[network.i[bonds]]
    x1 = x0 + network.branch[bonds] if network.branch is not None else pos[network.j[bonds]]
    return {"x0": x0[:, 0], "y0": x0[:, 1], "x1": x1[:, 0], "y1": x1[:, 1]}


def _points_per_unit(network, inches):
    return inches * 72.0 / float(np.max(network.box))


def packing_figure(network, title, inches=7.0, width_per_mean=0.12):
    """Fig. 1: grains (light discs) and bonds as segments of width ∝ F/⟨F⟩ (in mean radii)."""
    hv = _hv()
    from holoviews import dim

    ppu = _points_per_unit(network, inches)
    mean = float(network.force.mean())
    order = np.argsort(network.force, kind="stable")  # strong bonds on top
    seg = _segments(network, order)
    seg["F"] = network.force[order] / mean
    seg["w"] = np.minimum(width_per_mean * ppu * seg["F"], 0.6 * ppu)  # cap at 0.6 mean radii
    lx, ly = network.box
    grains = hv.Points(
        {"x": network.positions[:, 0], "y": network.positions[:, 1], "s": (2 * network.radii * ppu) ** 2 * 0.9},
        kdims=["x", "y"], vdims=["s"],
    ).opts(s=dim("s"), color="#ececec", edgecolor="#b0b0b0", linewidth=0.2)
    bonds = hv.Segments(seg, kdims=["x0", "y0", "x1", "y1"], vdims=["F", "w"]).opts(
        linewidth=dim("w"), color="#111111")
    return (grains * bonds).opts(
        title=title, xlabel="x / R̄", ylabel="y / R̄", xlim=(0, lx), ylim=(0, ly), aspect="equal",
        fig_inches=inches, fontsize={"title": 10, "labels": 11, "ticks": 9},
    )


def clusters_figure(network, thresholds, labels_per_f, names, inches=4.6):
    """Fig. 2: bonds with F > f at three thresholds; the largest cluster in red, the others dark blue."""
    hv = _hv()

    panels = []
    for q, (f, labels, name) in enumerate(zip(thresholds, labels_per_f, names)):
        weak = np.flatnonzero(labels < 0)
        largest = np.flatnonzero(labels == 0)
        other = np.flatnonzero(labels > 0)
        lw = max(0.6, 0.12 * _points_per_unit(network, inches))
        layers = [
            hv.Segments(_segments(network, weak), kdims=["x0", "y0", "x1", "y1"], label="bonds F ≤ f").opts(
                color=BACKGROUND, linewidth=0.4),
            hv.Segments(_segments(network, other), kdims=["x0", "y0", "x1", "y1"], label="other clusters").opts(
                color=OTHERS, linewidth=lw),
            hv.Segments(_segments(network, largest), kdims=["x0", "y0", "x1", "y1"], label="largest cluster").opts(
                color=LARGEST, linewidth=lw * 1.3),
        ]
        lx, ly = network.box
        panel = hv.Overlay(layers).opts(
            title=f"{name}: f = {f:.2f} ⟨F⟩", xlabel="x / R̄", ylabel="y / R̄" if q == 0 else "",
            xlim=(0, lx), ylim=(0, ly), aspect="equal", fig_inches=inches,
            show_legend=(q == len(thresholds) - 1), legend_position="right",
            fontsize={"title": 11, "labels": 11, "ticks": 9, "legend": 9},
        )
        panels.append(panel)
    return hv.Layout(panels).cols(3).opts(sublabel_format="")


def _size_label(table, q):
    n = table.sizes[q]
    shape = ""
    if table.aspect is not None and table.periodic is not None:
        shape = f", {'periodic' if table.periodic[q] else 'open'} {table.aspect[q]:.0f}:1"
    return f"N = {n:.0f} bonds{shape}"


def collapse_figure(md, inches=4.8):
    """Fig. 3: per MD set, m2(f, N) (left) and N^{-φ} m2 against (f − f_c) N^{1/(2ν)} (right).

    md : list of (title, M2Table, phi, nu, fc)
    """
    hv = _hv()

    panels = []
    for row, (title, table, phi, nu, fc) in enumerate(md):
        raw, col = [], []
        x_lo, x_hi = np.inf, -np.inf
        for q in range(table.sizes.shape[0]):
            c = SIZE_COLOURS[q % len(SIZE_COLOURS)]
            label = _size_label(table, q)
            n = table.sizes[q]
            m2 = table.m2[q]
            raw.append(hv.Curve((table.f, m2), "f / ⟨F⟩", "$m_2$", label=label).opts(color=c, linewidth=1.5))
            x = (table.f - fc) * n ** (1.0 / (2.0 * nu))
            y = m2 * n ** (-phi)
            keep = m2 >= 0.05 * m2.max()
            if keep.any():
                x_lo, x_hi = min(x_lo, x[keep].min()), max(x_hi, x[keep].max())
            col.append(hv.Curve((x, y), r"$(f - f_c)\,N^{1/(2\nu)}$", r"$N^{-\phi}\,m_2$", label=label).opts(
                color=c, linewidth=1.5))
        big = table.m2[-1] >= 0.01 * table.m2[-1].max()
        flim = (max(0.0, table.f[big].min() - 0.3), table.f[big].max() + 0.3) if big.any() else (0, 4)
        pad = 0.1 * (x_hi - x_lo) if np.isfinite(x_lo) else 1.0
        xlim = (x_lo - pad, x_hi + pad) if np.isfinite(x_lo) else (None, None)
        font = {"title": 10, "labels": 11, "ticks": 9, "legend": 8}
        panels.append(hv.Overlay(raw).opts(
            title=f"{title}: m2(f, N), uncollapsed", fig_inches=inches, aspect=1.25, show_legend=False,
            fontsize=font, xlim=flim))
        panels.append(hv.Overlay(col).opts(
            title=f"collapse: φ = {phi:.3f}, ν = {nu:.3f}, f_c = {fc:.3f}", fig_inches=inches, aspect=1.25,
            legend_position="right", fontsize=font, xlim=xlim))
    return hv.Layout(panels).cols(2).opts(sublabel_format="")


def _distribution_panel(hv, histograms, title, xlabel, ylabel, inches):
    curves = []
    for q, (label, edges, density) in enumerate(histograms):
        centres = 0.5 * (edges[1:] + edges[:-1])
        keep = density > 0
        c = SIZE_COLOURS[q % len(SIZE_COLOURS)]
        curves.append(hv.Curve((centres[keep], density[keep]), xlabel, ylabel, label=label).opts(
            color=c, linewidth=1.5))
        curves.append(hv.Scatter((centres[keep], density[keep]), xlabel, ylabel, label=label).opts(color=c, s=10))
    return hv.Overlay(curves).opts(
        title=title, logy=True, fig_inches=inches, aspect=1.5, xlim=(0, None),
        legend_position="right", fontsize={"title": 11, "labels": 11, "ticks": 9, "legend": 8})


def force_distribution_figure(histograms, component="normal", inches=6.0):
    """Supplementary: P(F_n/⟨F_n⟩) (component 'normal') or P(|F_t|/⟨F_n⟩) ('tangential') on a
    log-linear plot, one curve per set.

    histograms : list of (label, edges, density)
    """
    hv = _hv()
    if component == "tangential":
        return _distribution_panel(hv, histograms, "Tangential force, frictional packings", "|F_t| / ⟨F_n⟩",
                                   "P(|F_t| / ⟨F_n⟩)", inches)
    return _distribution_panel(hv, histograms, "Normal force, MD packings", "F_n / ⟨F_n⟩", "P(F_n / ⟨F_n⟩)", inches)


def universal_figure(curves, fit, reference, inches=5.2):
    """Fig. 3: every set on the one scaling function of `fit` (common φ, ν; per set f_c, A, B), with
    the uncollapsed m2(f, N) of the reference set beside it (the paper's inset).

    curves : list of (label, M2Table, black) in the order of fit.set_names; black draws that set
        in black (the snooker ensemble, as in the paper)
    fit : scaling.UniversalFit; reference : index into curves of the set drawn uncollapsed
    """
    hv = _hv()
    font = {"title": 10, "labels": 11, "ticks": 9, "legend": 8}
    xlab, ylab = r"$A\,(f - f_c)\,N^{1/(2\nu)}$", r"$B\,N^{-\phi}\,m_2$"
    layers, colour = [], 0
    x_lo, x_hi, y_hi = np.inf, -np.inf, 0.0
    for k, (label, table, black) in enumerate(curves):
        c = "#000000" if black else SIZE_COLOURS[colour % len(SIZE_COLOURS)]
        colour += 0 if black else 1
        for q in range(table.sizes.shape[0]):
            n, m2 = table.sizes[q], table.m2[q]
            x = fit.amp_x[k] * (table.f - fit.f_c[k]) * n ** (1.0 / (2.0 * fit.nu))
            y = fit.amp_y[k] * m2 * n ** (-fit.phi)
            keep = m2 >= 0.05 * m2.max()
            if keep.any():
                x_lo, x_hi = min(x_lo, x[keep].min()), max(x_hi, x[keep].max())
                y_hi = max(y_hi, float(y[keep].max()))
            layers.append(hv.Curve((x, y), xlab, ylab, label=label if q == 0 else "").opts(
                color=c, linewidth=1.8 if black else 1.1, alpha=0.9))
    pad = 0.1 * (x_hi - x_lo) if np.isfinite(x_lo) else 1.0
    xlim = (x_lo - pad, x_hi + pad) if np.isfinite(x_lo) else (None, None)
    collapse = hv.Overlay(layers).opts(
        title=f"joint collapse: φ = {fit.phi:.3f}, ν = {fit.nu:.3f}, S = {fit.quality:.2f}",
        fig_inches=inches, aspect=1.25, legend_position="top_right", legend_limit=1000, fontsize=font, xlim=xlim,
        ylim=(-0.03 * y_hi, 2.5 * y_hi) if y_hi > 0 else (None, None))  # room for the legend above the curves
    label, table, _ = curves[reference]
    raw = [hv.Curve((table.f, table.m2[q]), "f / ⟨F⟩", "$m_2$", label=_size_label(table, q)).opts(
        color=SIZE_COLOURS[q % len(SIZE_COLOURS)], linewidth=1.5) for q in range(table.sizes.shape[0])]
    big = table.m2[-1] >= 0.01 * table.m2[-1].max()
    flim = (max(0.0, table.f[big].min() - 0.3), table.f[big].max() + 0.3) if big.any() else (0, 4)
    top = float(table.m2.max())
    inset = hv.Overlay(raw).opts(title=f"{label}: m2(f, N), uncollapsed", fig_inches=0.7 * inches, aspect=1.25,
                                 legend_position="top_right", fontsize=font, xlim=flim,
                                 ylim=(-0.03 * top, 1.6 * top) if top > 0 else (None, None))
    return hv.Layout([collapse, inset]).cols(2).opts(sublabel_format="", shared_axes=False)


def _no_minor_labels(plot, element):
    """matplotlib hook: no minor tick labels on a log x axis (they overlap the chosen ticks)."""
    from matplotlib.ticker import NullFormatter

    plot.handles["axis"].xaxis.set_minor_formatter(NullFormatter())


def drift_figure(sets, references, inches=4.6):
    """Supplementary: each estimator's value against the smallest size kept, per quantity.

    sets : list of (label, {quantity: [(estimator, n_min, value, stat), ...]}); references :
        {quantity: [(label, value), ...]} drawn as dashed horizontal lines
    """
    hv = _hv()
    font = {"title": 10, "labels": 11, "ticks": 9, "legend": 8}
    symbol = {"nu": "ν", "phi": "φ"}
    panels = []
    for label, per_q in sets:
        for q in ("nu", "phi"):
            rows = per_q.get(q, [])
            layers = []
            xlab = "smallest size kept, N_min (bonds)"
            for k, name in enumerate(sorted({r[0] for r in rows})):
                pts = sorted((r[1], r[2], r[3]) for r in rows if r[0] == name)
                n, v, e = (np.array(a, dtype=float) for a in zip(*pts))
                c = SIZE_COLOURS[k % len(SIZE_COLOURS)]
                e = np.where(np.isfinite(e), e, 0.0)
                layers.append(hv.ErrorBars((n, v, e), xlab, [symbol[q], "err"]).opts(edgecolor=c, capsize=3))
                layers.append(hv.Curve((n, v), xlab, symbol[q], label=name).opts(color=c, linewidth=1.2))
                layers.append(hv.Scatter((n, v), xlab, symbol[q]).opts(color=c, s=25))
            for ref_label, value in references.get(q, []):
                layers.append(hv.HLine(value).opts(color="#555555", linestyle="--", linewidth=1))
            if not layers:
                continue
            refs = ", ".join(lab for lab, _ in references.get(q, []))
            panels.append(hv.Overlay(layers).opts(
                title=f"{label}: {symbol[q]}" + (f" (dashed: {refs})" if refs else ""),
                logx=True, xticks=[(n, f"{n:,.0f}") for n in sorted({r[1] for r in rows})], hooks=[_no_minor_labels],
                fig_inches=inches, aspect=1.3, legend_position="best", fontsize=font))
    return hv.Layout(panels).cols(2).opts(sublabel_format="", shared_axes=False)
