"""Slow, obviously-correct references for the sweep: connected components from scratch at each
threshold (breadth-first search over grains), spanning by side contact or by inconsistent images.
"""
from collections import deque

import numpy as np


def components(n_nodes, i, j, keep, image=None):
    """Clusters of the kept bonds: list of (bond indices, grains, wraps).

    `wraps` is True when the cluster holds a cycle of non-zero total image (needs `image`).
    """
    adj = [[] for _ in range(n_nodes)]
    for b in np.flatnonzero(keep):
        adj[i[b]].append((b, j[b], 1))
        adj[j[b]].append((b, i[b], -1))
    seen = {}
    clusters = []
    for start in range(n_nodes):
        if start in seen or not adj[start]:
            continue
        seen[start] = (0, 0)
        bonds, grains, wraps = set(), [start], False
        queue = deque([start])
        while queue:
            x = queue.popleft()
            for b, y, sign in adj[x]:
                bonds.add(b)
                w = (0, 0) if image is None else (sign * image[b][0], sign * image[b][1])
                want = (seen[x][0] + w[0], seen[x][1] + w[1])
                if y not in seen:
                    seen[y] = want
                    grains.append(y)
                    queue.append(y)
                elif seen[y] != want:
                    wraps = True
        clusters.append((sorted(bonds), grains, wraps))
    return clusters


def brute_sweep(n_nodes, i, j, force, boundary=None, image=None):
    """Per distinct threshold (decreasing, in units of the mean): m2, m2_clusters, s_max,
    n_clusters, spans; and f_span (nan if never), n_bonds. Bonds with F >= threshold are kept."""
    force = np.asarray(force, float)
    if force.size == 0:
        return dict(thresholds=np.empty(0), m2=np.empty(0), m2_clusters=np.empty(0),
                    s_max=np.empty(0, int), n_clusters=np.empty(0, int), spans=np.empty(0, bool),
                    f_span=float("nan"), n_bonds=0)
    mean = force.sum() / force.size
    rows = []
    for t in sorted(set(force.tolist()), reverse=True):
        clusters = components(n_nodes, i, j, force >= t, image)
        sizes = sorted((len(c[0]) for c in clusters), reverse=True)
        rest = sum(s * s for s in sizes[1:])
        spans = False
        for _, grains, wraps in clusters:
            if image is not None and wraps:
                spans = True
            if boundary is not None:
                mk = 0
                for g in grains:
                    mk |= int(boundary[g])
                if (mk & 3) == 3 or (mk & 12) == 12:
                    spans = True
        rows.append((t / mean, rest / force.size, rest / (len(sizes) - 1) if len(sizes) > 1 else 0.0,
                     sizes[0] if sizes else 0, len(sizes), spans))
    cols = list(zip(*rows))
    spans = np.array(cols[5], bool)
    th = np.array(cols[0])
    return dict(thresholds=th, m2=np.array(cols[1]), m2_clusters=np.array(cols[2]),
                s_max=np.array(cols[3]), n_clusters=np.array(cols[4]), spans=spans,
                f_span=float(th[np.argmax(spans)]) if spans.any() else float("nan"), n_bonds=int(force.size))


def brute_labels(n_nodes, i, j, force, f):
    """Partition of the bonds with F / <F> > f into clusters, as a set of frozensets of bonds."""
    force = np.asarray(force, float)
    if force.size == 0:
        return set()
    keep = force / (force.sum() / force.size) > f
    return {frozenset(c[0]) for c in components(n_nodes, i, j, keep)}
