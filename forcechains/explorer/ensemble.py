"""Read-only access to one ensemble HDF5 file for the explorer, with per-sample caches.

Nothing here imports Panel: the file is read into library records (Packing, ContactNetwork,
M2Table) and the per-sample work a live threshold slider needs (contacts, subsystem pieces, the
library's `LabelIndex`) is computed once per sample and kept in a small LRU cache, shared by all
browser sessions of one server process.

Units: thresholds f in units of the sample's own mean normal force <F> (docs/science.md, Force
network and clusters); lengths in the mean radius R; forces in the units of the file (E'R^2 or kR).
"""
from __future__ import annotations

import functools
import os
import threading
from dataclasses import dataclass

import numpy as np

from ..errors import ForceChainsError, InvalidInputError, SchemaError
from ..io import group_names, open_store, read_packing

MIN_PIECE_GRAINS = 40  # halving stops before a piece holds fewer grains than this
MAX_LEVELS = 5  # the paper's five sizes
HIST_PACKINGS = 20  # P(F) of a set uses at most this many packings (each needs a contact search)
# Samples kept per file (shared by the sessions); `forcechains bench app --cache` lowers it so that
# sample switches miss the cache, as they do on an ensemble of many packings.
SAMPLE_CACHE = max(1, int(os.environ.get("FORCECHAINS_APP_CACHE", "4")))
HIST_BINS = np.linspace(0.0, 6.0, 61)  # P(F/<F>) bins of the m2 view


@dataclass(frozen=True)
class Sample:
    """One packing's contact network cut into subsystem levels (level 0 = the periodic cell)."""

    set_name: str
    index: int
    pieces: tuple  # pieces[level][piece] -> ContactNetwork


def _read_tables(f):
    """{set name: M2Table} of the tables under /tables (written by `forcechains sweep`)."""
    from ..io.sweeps import read_tables

    return {t.set_name: t for t in read_tables(f).values()}


def _job_tables(path):
    """{set name: M2Table} assembled from the task groups of an MPI ensemble job file."""
    from ..io.tasks import read_tables

    return {t.set_name: t for t in read_tables(path).values()}


ESTIMATE_FLOATS = ("phi", "nu", "f_c", "x_max")


def _read_estimates(f, path):
    """{table name: {'phi', 'nu', 'f_c' (in <F>), 'x_max', 'source'}} of the groups /estimates/<table name>.

    The stored estimate of the package's analysis (e.g. `forcechains.fss.analyse` with 200
    bootstrap resamples); the explorer starts the collapse there. A group without every attribute
    as a finite number (and `source` as text) is a corrupt file: SchemaError naming it.
    """
    out = {}
    for name in group_names(f, "estimates"):
        attrs = f[f"estimates/{name}"].attrs
        try:
            est = {k: float(attrs[k]) for k in ESTIMATE_FLOATS}
            source = attrs["source"]
            source = source.decode() if isinstance(source, bytes) else source
        except (KeyError, TypeError, ValueError):
            est, source = None, None
        if est is None or not isinstance(source, str) or not all(np.isfinite(v) for v in est.values()):
            have = ", ".join(f"{k}={attrs[k]!r}" for k in sorted(attrs)) or "none"
            raise SchemaError(f"{path}: expected /estimates/{name} with finite float attributes phi, nu, f_c, x_max "
                              f"and a text attribute source, got {have}")
        out[name] = {**est, "source": source}
    return out


class Ensemble:
    """The packings and m2 tables of one forcechains file.

    Raises InvalidInputError (missing file, nothing to show) or SchemaError (another schema, a
    corrupt file) with a one-line message naming the file.
    """

    def __init__(self, path):
        self.path = os.fspath(path)
        try:
            with open_store(self.path) as f:
                self.packing_sets = {
                    s: [int(k) for k in group_names(f, f"packings/{s}")] for s in group_names(f, "packings")
                }
                self.packing_sets = {s: v for s, v in self.packing_sets.items() if v}
                self.tables = _read_tables(f)
                self.estimates = _read_estimates(f, self.path)
                is_job = "job" in f and "tasks" in f
            if is_job:  # tables written by `forcechains sweep` take precedence over the job's own
                self.tables = {**_job_tables(self.path), **self.tables}
        except ForceChainsError:
            raise
        except (OSError, KeyError, ValueError, RuntimeError) as exc:
            raise SchemaError(f"{self.path}: expected a readable forcechains file, got a corrupt one ({exc})") from None
        if not self.packing_sets and not self.tables:
            raise InvalidInputError(f"{self.path}: expected packings or m2 tables, got neither")
        self._lock = threading.RLock()
        self._samples = {}
        self._order = []
        self._label_index = {}
        self._hist = {}
        self._hist_networks = {}
        self._busy = {}  # key -> Lock: sessions asking for the same work at once wait for one computation

    # ------------------------------------------------------------------ what the file holds
    @property
    def set_names(self) -> list:
        """Parameter sets with packings, then sets that only have tables."""
        return list(self.packing_sets) + [t for t in self.tables if t not in self.packing_sets]

    @property
    def other_sources(self) -> list:
        """Tables of force sources without packings in the file (snooker, q-model, percolation)."""
        return [t for t in self.tables if t not in self.packing_sets]

    @property
    def no_sweeps_message(self) -> str:
        return (
            f"{os.path.basename(self.path)}: no m2 tables (sweeps) in this file; "
            f"add them with `forcechains sweep {self.path}`"
        )

    # ------------------------------------------------------------------ per-sample work, cached
    def _once(self, key):
        with self._lock:
            return self._busy.setdefault(key, threading.Lock())

    def prepare(self, set_name, index, level=0, piece=0):
        """All a selection needs before it is drawn: (Sample, the piece's LabelIndex or None if no such piece).

        Blocking (~0.5 s at 10,000 grains), thread-safe, cached: the app runs it off the event
        loop. It also computes the set's P(F), which the m2 view shows next to the sample.
        """
        with self._once(("sample", set_name, int(index))):
            sample = self.sample(set_name, index)
        li = None
        if 0 <= level < len(sample.pieces) and 0 <= piece < len(sample.pieces[level]):
            with self._once(("li", set_name, int(index), int(level), int(piece))):
                li = self.label_index(set_name, index, level, piece, sample=sample)
        with self._once(("hist", set_name)):
            for component in ("normal", "tangential"):
                self.force_histogram(set_name, HIST_BINS, component=component)
        return sample, li

    def packing(self, set_name, index):
        with open_store(self.path) as f:
            return read_packing(f, f"packings/{set_name}/{index:06d}")

    def sample(self, set_name, index, levels=None) -> Sample:
        """Contacts and subsystem pieces of one packing (cached, at most SAMPLE_CACHE samples)."""
        key = (set_name, int(index))
        with self._lock:
            if key in self._samples:
                self._order.remove(key)
                self._order.append(key)
                return self._samples[key]
        from ..contacts import find_contacts
        from ..subsystems import halve

        network = find_contacts(self.packing(set_name, index))
        if levels is None:
            levels = self.levels(set_name, network.n_nodes)
        pieces = tuple(tuple(level) for level in halve(network, levels=levels)) if levels > 1 else ((network,),)
        sample = Sample(set_name, int(index), pieces)
        with self._lock:
            self._samples[key] = sample
            self._order.append(key)
            while len(self._order) > SAMPLE_CACHE:
                old = self._order.pop(0)
                del self._samples[old]
                self._label_index = {k: v for k, v in self._label_index.items() if k[:2] != old}
        return sample

    def levels(self, set_name, n_grains) -> int:
        """Subsystem levels to offer: the table's number of sizes, else halve while pieces stay large."""
        table = self.tables.get(set_name)
        if table is not None:
            return max(1, min(MAX_LEVELS, len(table.sizes)))
        levels = 1
        while levels < MAX_LEVELS and n_grains / 2**levels >= MIN_PIECE_GRAINS:
            levels += 1
        return levels

    def label_index(self, set_name, index, level, piece, sample=None):
        """The library's LabelIndex of one piece: labels and summary at any f without a new sweep."""
        from ..network import LabelIndex

        key = (set_name, int(index), int(level), int(piece))
        with self._lock:
            if key in self._label_index:
                return self._label_index[key]
        network = (sample or self.sample(set_name, index)).pieces[level][piece]
        li = LabelIndex(network)
        with self._lock:
            self._label_index[key] = li
        return li

    def force_histogram(self, set_name, bins, component="normal"):
        """P(F/<F>) of a set over at most HIST_PACKINGS packings: (edges, density, n_packings).

        component 'tangential' gives P(|F_t|/<F_n>) for frictional sets (None when the set has none).
        """
        key = (set_name, component, tuple(np.asarray(bins, float).tolist()))
        if key in self._hist:
            return self._hist[key]
        from ..contacts import find_contacts
        from ..network import force_histogram

        indices = self.packing_sets.get(set_name, [])[:HIST_PACKINGS]
        if set_name not in self._hist_networks:
            self._hist_networks[set_name] = [find_contacts(self.packing(set_name, k)) for k in indices]
        networks = self._hist_networks[set_name]
        if not networks:
            raise InvalidInputError(f"set: expected a set with packings, got {set_name!r}")
        if component != "normal" and any(n.tangential is None for n in networks):
            self._hist[key] = None
            return None
        result = force_histogram(networks, np.asarray(bins, float), component=component)
        edges, density = result[0], result[1]
        out = (np.asarray(edges, float), np.asarray(density, float), len(networks))
        self._hist[key] = out
        return out


@functools.lru_cache(maxsize=4)
def _load(path, mtime, size):
    return Ensemble(path)


def load(path) -> Ensemble:
    """An Ensemble for `path`, shared by sessions until the file changes on disk."""
    path = os.fspath(path)
    if not os.path.exists(path):
        raise InvalidInputError(f"input: expected an existing file, got {path!r}")
    st = os.stat(path)
    return _load(os.path.abspath(path), st.st_mtime_ns, st.st_size)
