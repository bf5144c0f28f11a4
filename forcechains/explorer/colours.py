"""The explorer's bond colours: a colour index per bond from the library's cluster labels.

Shared by `state` (which computes the indices) and `views` (which maps them through PALETTE);
numpy only, no Bokeh or Panel.
"""
from __future__ import annotations

import numpy as np

BELOW = "#d4d4d4"  # bonds with F <= f
LARGEST = "#111111"  # the largest cluster
CLUSTER_COLOURS = [  # qualitative, no grey or black (those mean "below f" and "largest")
    "#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2",
    "#bcbd22", "#17becf", "#3b4cc0", "#f5a623", "#00a087",
]
PALETTE = [BELOW, LARGEST] + CLUSTER_COLOURS


def cluster_colours(labels) -> np.ndarray:
    """Colour index per bond from the library's cluster labels (-1 = below the threshold).

    0 below the threshold, 1 the largest cluster (most bonds; the lowest label on a tie),
    2.. one of CLUSTER_COLOURS, fixed per label so a cluster keeps its colour while f moves.
    """
    labels = np.asarray(labels, dtype=np.int64)
    out = np.zeros(labels.shape[0], dtype=np.int32)
    kept = labels >= 0
    if not kept.any():
        return out
    counts = np.bincount(labels[kept])
    largest = int(np.argmax(counts))
    out[kept] = 2 + (labels[kept] * 7919 % len(CLUSTER_COLOURS)).astype(np.int32)
    out[labels == largest] = 1
    return out
