"""Helpers that read the page's BokehJS document (canvas contents are not in the DOM)."""
from __future__ import annotations

import io

import numpy as np

# The source (or filter) drawn now: looked up through the renderers of the figures in the
# document, because a replaced source can linger in all_models for a while.
_LIVE = """const live = (pred) => { const rs = [...Bokeh.documents[0].all_models]
    .filter(m => m.renderers).flatMap(f => f.renderers).filter(r => r.data_source);
    const hit = rs.map(r => pred(r)).filter(x => x != null); return hit.length ? hit[hit.length - 1] : null; };"""


def column(page, source_name, col):
    """One column of the ColumnDataSource named `source_name`, as a numpy array."""
    values = page.evaluate("([n, c]) => { " + _LIVE + """
        const s = live(r => r.data_source.name == n ? r.data_source : null);
        return s ? Array.from(s.data[c]) : null; }""", [source_name, col])
    return None if values is None else np.asarray(values)


def filter_indices(page, filter_name):
    """The indices of the IndexFilter model named `filter_name` (the rows a renderer draws)."""
    values = page.evaluate("n => { " + _LIVE + """
        return Array.from(live(r => r.view && r.view.filter && r.view.filter.name == n ? r.view.filter : null).indices); }""",
                           filter_name)
    return np.asarray(values, dtype=np.int64)


def source_length(page, source_name):
    return page.evaluate("n => { " + _LIVE + """
        const s = live(r => r.data_source.name == n ? r.data_source : null); return s ? s.get_length() : null; }""",
                         source_name)


def slider_value(page, css_class):
    """The value of the Bokeh slider model behind the Panel widget with `css_class`."""
    return page.evaluate("""c => [...Bokeh.documents[0].all_models]
        .find(m => m.css_classes && m.css_classes.includes(c) && 'value' in m).value""", css_class)


def set_slider(page, css_class, value):
    """Set value and value_throttled of a slider model, as a finished drag does."""
    page.evaluate("""([c, v]) => { const s = [...Bokeh.documents[0].all_models]
        .find(m => m.css_classes && m.css_classes.includes(c) && 'value' in m);
        s.value = v; s.value_throttled = v; }""", [css_class, value])


def non_background_fraction(png: bytes, tol=12) -> float:
    """Share of pixels that are not white (a blank-canvas check)."""
    from PIL import Image

    px = np.asarray(Image.open(io.BytesIO(png)).convert("RGB"), dtype=np.int16)
    return float(1 - (np.abs(px - 255).sum(axis=-1) <= tol).mean())
