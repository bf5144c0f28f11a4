"""What the explorer has selected, as a `param` model (no Panel import; unit-tested without a browser).

One ExplorerState per browser session. Selecting a file, a parameter set, a packing (sample), a
subsystem level and piece picks one ContactNetwork; `threshold` is f in units of that network's
own mean normal force <F>. The collapse parameters (phi, nu, f_c, x_max) act on the set's M2Table
through the library (`forcechains.scaling`); the app never re-implements a sweep or a fit. The
collapse, its S and the universal collapse use each table's shape family that the package's
estimator collapses (`Family`, fss.collapse_family); the auto-fit is fss.analyse of the whole table.

Units: f, f_c in <F>; x_max in units of the scaling variable x = (f - f_c) N^(1/(2 nu)).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import param

from ..errors import ForceChainsError, InvalidInputError

from . import ensemble as _ensemble
from .colours import cluster_colours


@dataclass(frozen=True)
class Family:
    """The sizes of a table that the collapse view fits and scores.

    The package's estimator collapses one shape family of a table (fss.collapse_family: the
    halving pieces of a packing are a periodic 1:1 cell and open 2:1 and 1:1 pieces, each family
    with its own scaling function), so S and the drawn collapse use that family's sizes. A table
    none of whose families holds two sizes has no such collapse: then every size is used
    (`label` None) and the view says that the families are mixed.
    """

    label: str | None  # e.g. 'open 2:1'; None: no family holds 2 sizes, every size is used
    index: np.ndarray  # indices into the full table's sizes, increasing
    table: object  # the M2Table restricted to those sizes (the table itself when that is every size)
    families: tuple  # ((label, indices), ...) of every family of the table

    def describe(self, n_sizes) -> str:
        """'open 2:1, 2 of 5 sizes', 'periodic 1:1, 4 sizes', or why every size is mixed."""
        k = len(self.index)
        if self.label is None:
            return ("no shape family holds 2 sizes (" + ", ".join(f"{lab}: {len(i)}" for lab, i in self.families)
                    + f"): all {n_sizes} sizes, families mixed")
        return f"{self.label}, {k} sizes" if k == n_sizes else f"{self.label}, {k} of {n_sizes} sizes"


def collapse_family(table) -> Family:
    """The Family of `table` that the package's estimator collapses (fss.collapse_family)."""
    from ..fss import collapse_family as family_of, subset
    from ..records import family_label

    families = tuple((family_label(key), idx) for key, idx in table.families())
    n = len(table.sizes)
    try:
        label, idx = family_of(table)
    except InvalidInputError:
        return Family(None, np.arange(n), table, families)
    idx = np.asarray(idx, dtype=np.int64)
    return Family(label, idx, table if len(idx) == n else subset(table, idx), families)


def _default_x_max():
    """The library's default fit window, so the app's auto-fit equals `forcechains collapse`."""
    from ..scaling import DEFAULT_X_MAX

    return float(DEFAULT_X_MAX)


class ExplorerState(param.Parameterized):
    """The selection and the live parameters of one explorer session."""

    path = param.String(default="", doc="the ensemble HDF5 file")
    message = param.String(default="", doc="a readable error about the file, '' when it loaded")
    set_name = param.Selector(default=None, objects=[], allow_None=True, doc="parameter set")
    sample = param.Selector(default=None, objects=[], allow_None=True, doc="packing index in the set")
    level = param.Selector(default=0, objects=[0], doc="subsystem level: 2**level pieces, 0 = the periodic cell")
    piece = param.Selector(default=0, objects=[0], doc="piece of that level")
    # bounds: what the model accepts; softbounds: the sliders' range (widened to hold a fit's
    # result or a sample's strongest bond, never beyond bounds); step: one key press.
    threshold = param.Number(default=1.0, bounds=(0.0, None), softbounds=(0.0, 4.0), step=0.01,
                             doc="f in units of the sample's <F>")
    phi = param.Number(default=0.89, bounds=(-2.0, 4.0), softbounds=(0.0, 2.0), step=0.005, doc="phi: m2 ~ N^phi")
    nu = param.Number(default=1.5, bounds=(0.05, 20.0), softbounds=(0.3, 5.0), step=0.01,
                      doc="nu: scaling variable (f - f_c) N^(1/(2 nu))")
    f_c = param.Number(default=1.4, bounds=(0.0, 10.0), softbounds=(0.0, 4.0), step=0.005, doc="f_c in <F>")
    x_max = param.Number(default=1.0, bounds=(0.01, None), softbounds=(0.1, 10.0), step=0.05,
                         doc="fit window |x| <= x_max")
    all_sizes = param.Boolean(default=False, doc="collapse view: draw every size of the table, not only the "
                                                 "family in S and the fit (the others marked as not in it)")
    estimate = param.Dict(default=None, allow_None=True,
                          doc="the stored estimate of the selected set's table (file group /estimates/<table>), or None")
    fit = param.Parameter(default=None, doc="the last fss.Analysis of the auto-fit")
    fit_status = param.String(default="")
    universal_sets = param.ListSelector(default=[], objects=[], doc="tables in the universal collapse")
    amplitudes = param.Dict(default={}, doc="per table: f_c, A (x scale), B (y scale) of the universal collapse")
    universal_fit = param.Parameter(default=None, doc="the last UniversalFit")
    ready = param.Boolean(default=True, doc="False while the selected sample is being prepared in the background")

    def __init__(self, path="", root=None, preparer=None, **params):
        params.setdefault("x_max", _default_x_max())
        super().__init__(**params)
        self.ensemble = None
        self.root = root  # an access.DataRoot: the files `load` may open (None: any file)
        # preparer(work, done): run work() off the event loop, then done(result, error message or
        # None) back on it. None: prepare here, blocking (unit tests, --check).
        self.preparer = preparer
        self._pending = None  # the selection being prepared; a result for any other is stale
        self._held = None  # (selection, Sample, LabelIndex) shown: kept even if the shared cache drops it
        self._families = {}  # id(M2Table) -> (M2Table, Family)
        if path:
            self.load(path)

    # ------------------------------------------------------------------ file and selection
    def load(self, path):
        """Open `path` (if `root` allows it); on failure keep serving and put the one-line reason in `message`."""
        self.path = str(path)
        try:
            if self.root is not None:
                path = self.path = self.root.resolve(path)
            ens = _ensemble.load(path)
        except ForceChainsError as exc:
            self.clear(str(exc))
            return False
        self.ensemble = ens
        self._pending = self._held = None
        self.message = ""
        self.fit = None  # a fit of the previous file says nothing about this one
        names = ens.set_names
        self.param.set_name.objects = names
        tables = list(ens.tables)
        self.param.universal_sets.objects = tables
        self.universal_fit = None
        self.amplitudes = {}
        stored = [t for t in tables if t in ens.estimates]  # the sets the package's analysis has estimates of
        chosen = stored if len(stored) >= 2 else tables
        self.universal_sets = chosen if len(chosen) >= 2 else []
        first = next(iter(ens.packing_sets), names[0])
        if self.set_name == first:
            self._on_set()
        else:
            self.set_name = first
        if self._pending is None:  # nothing left to prepare (a file of tables, or a cached sample)
            self.ready = True
        return True

    def clear(self, message):
        """Forget the open file (nothing selected, no tables) and show `message`."""
        self.ensemble = None
        self._pending = self._held = None
        self.ready = True
        self.param.set_name.objects = []
        self.param.sample.objects = []
        self.param.universal_sets.objects = []
        self.param.update(set_name=None, sample=None, universal_sets=[], amplitudes={},
                          fit=None, universal_fit=None, fit_status="", estimate=None)
        self.message = message

    @param.depends("set_name", watch=True)
    def _on_set(self):
        ens = self.ensemble
        if ens is None or self.set_name is None:
            return
        indices = ens.packing_sets.get(self.set_name, [])
        self.param.sample.objects = indices
        table = ens.tables.get(self.set_name)
        self.fit = None  # the last fit was of another set
        if table is not None:
            self._seed_collapse(table)
        with param.parameterized.batch_call_watchers(self):
            self.sample = indices[0] if indices else None
            self.level = 0
            self.piece = 0
        self._update_level_bounds()

    def _seed_collapse(self, table):
        """Start the collapse at the file's stored estimate of this table, if it has one (else f_c at
        the peak of the largest size's m2, where clusters form); the threshold starts at f_c."""
        est = self.ensemble.estimates.get(table.set_name)
        k = int(np.argmax(table.m2[-1]))
        f_peak = float(np.clip(table.f[k], *self.param.f_c.bounds))
        with param.parameterized.batch_call_watchers(self):
            self.estimate = est
            if est is None:
                self.f_c = f_peak
            else:
                for name in ("phi", "nu", "f_c", "x_max"):
                    self.show_value(name, est[name])
            self.threshold = round(self.f_c, 2)

    def show_value(self, name, value):
        """Set parameter `name` to `value`, first widening its softbounds (the slider's range) to hold it.

        The range grows to 1.25 x value rounded out to 0.1 and never beyond the hard bounds; a value
        outside those raises param's ValueError as any other assignment would.
        """
        p = self.param[name]
        lo, hi = p.softbounds
        if hi is not None and value > hi:
            hi = float(np.ceil(value * 1.25 * 10) / 10)
            if p.bounds[1] is not None:
                hi = min(hi, p.bounds[1])
        if lo is not None and value < lo:
            lo = float(np.floor(value * 10) / 10)
            if p.bounds[0] is not None:
                lo = max(lo, p.bounds[0])
        if (lo, hi) != tuple(p.softbounds):
            p.softbounds = (lo, hi)
        setattr(self, name, float(value))

    def selection(self):
        return (self.set_name, self.sample, self.level, self.piece)

    @param.depends("sample", watch=True)
    def _update_level_bounds(self):
        ens = self.ensemble
        if ens is None or self.sample is None:
            self.param.level.objects = [0]
            return
        self._prepare()

    @param.depends("level", watch=True)
    def _update_piece_bounds(self):
        n = 2**self.level
        self.param.piece.objects = list(range(n))
        if self.piece not in self.param.piece.objects:
            self.piece = 0
        self._prepare()

    @param.depends("piece", watch=True)
    def _on_piece(self):
        self._prepare()

    def _prepare(self):
        """Make the selected piece's contacts, pieces and LabelIndex available (in the background if possible)."""
        ens, key = self.ensemble, self.selection()
        if ens is None or self.sample is None or self.prepared or key == self._pending:
            return
        if self.preparer is None:
            self._apply(key, ens.prepare(*key))
            return
        self._pending = key
        self.ready = False
        self.preparer(lambda: ens.prepare(*key), lambda result, err: self._prepared(ens, key, result, err))

    def _prepared(self, ens, key, result, err):
        if ens is not self.ensemble or key != self._pending:
            return  # stale: another file or selection was chosen while this one was prepared
        self._pending = None
        if err:
            self.message = err
            return
        self._apply(key, result)

    def _apply(self, key, result):
        sample, li = result
        self.param.level.objects = list(range(len(sample.pieces)))
        if li is None:  # no such level or piece in this sample: fall back to the periodic cell
            with param.parameterized.batch_call_watchers(self):
                self.level, self.piece = 0, 0
            return
        self._held = (key, sample, li)
        self.ready = True

    @property
    def prepared(self) -> bool:
        """Whether the selected piece can be drawn now (nothing to prepare counts as prepared)."""
        if self.ensemble is None or self.sample is None:
            return True
        return self._held is not None and self._held[0] == self.selection()

    # ------------------------------------------------------------------ the selected network
    @property
    def has_packing(self) -> bool:
        return self.ensemble is not None and self.sample is not None

    def network(self):
        """The selected piece's ContactNetwork."""
        held = self._held
        if held is not None and held[0][:2] == (self.set_name, self.sample):
            return held[1].pieces[self.level][self.piece]
        return self.ensemble.sample(self.set_name, self.sample).pieces[self.level][self.piece]

    def label_index(self):
        held = self._held
        if held is not None and held[0] == self.selection():
            return held[2]
        return self.ensemble.label_index(self.set_name, self.sample, self.level, self.piece)

    def clusters_at(self, f=None):
        """(colour index per bond, library summary dict, number of kept bonds) at threshold f."""
        f = self.threshold if f is None else f
        li = self.label_index()
        labels = np.asarray(li.labels(f))
        return cluster_colours(labels), dict(li.summary(f)), int(np.count_nonzero(labels >= 0))

    def sample_sweep(self):
        """The library's sweep of the selected piece (thresholds decreasing, m2 per step).

        The LabelIndex already holds it (the same sweep, computed once per piece).
        """
        li = self.label_index()
        if getattr(li, "sweep", None) is not None:
            return li.sweep
        from ..network import sweep

        return sweep(self.network())

    # ------------------------------------------------------------------ tables and the collapse
    def table(self):
        """The selected set's M2Table, or None (the file has no sweeps for it)."""
        if self.ensemble is None or self.set_name is None:
            return None
        return self.ensemble.tables.get(self.set_name)

    def size_index(self):
        """Index of the table size closest (in log N) to the selected piece's number of bonds."""
        table = self.table()
        if table is None or not self.has_packing:
            return None
        n = max(self.network().n_contacts, 1)
        return int(np.argmin(np.abs(np.log(table.sizes) - math.log(n))))

    def family(self, table=None) -> Family:
        """The collapse Family of `table` (default: the selected set's), computed once per table."""
        table = self.table() if table is None else table
        hit = self._families.get(id(table))
        if hit is None or hit[0] is not table:
            if len(self._families) > 64:
                self._families.clear()
            hit = self._families[id(table)] = (table, collapse_family(table))
        return hit[1]

    def drawn_sizes(self) -> np.ndarray:
        """Indices (into the table's sizes) of the sizes the collapse view draws: the family's, or all."""
        table = self.table()
        return np.arange(len(table.sizes)) if self.all_sizes else self.family(table).index

    def collapsed(self):
        """(x, y, dy, size index into the table's sizes) of the drawn sizes at phi, nu, f_c (library)."""
        from ..scaling import collapsed

        table, fam = self.table(), self.family()
        if self.all_sizes or len(fam.index) == len(table.sizes):
            return collapsed(table, self.phi, self.nu, self.f_c)
        x, y, dy, q = collapsed(fam.table, self.phi, self.nu, self.f_c)
        return x, y, dy, fam.index[q]

    def quality(self):
        """Houdayer-Hartmann S of the family's collapse at the current parameters, or nan with the reason."""
        from ..scaling import quality

        try:
            return float(quality(self.family().table, self.phi, self.nu, self.f_c, x_max=self.x_max)), ""
        except ForceChainsError as exc:
            return math.nan, str(exc)

    def fit_request(self):
        """What a fit started now is of: (path, set name, table, x_max), captured at click time."""
        return (self.path, self.set_name, self.table(), self.x_max)

    def is_current(self, request):
        """Whether the file and set of a fit request are still the ones shown (the same table object)."""
        path, set_name, table, _ = request
        return self.path == path and self.set_name == set_name and self.table() is table

    def run_fit(self, bootstrap=8, seed=0, request=None):
        """The library's finite-size-scaling analysis (fss.analyse, as `forcechains collapse`) of a
        request's table (blocking: the app runs it in a thread)."""
        from ..fss import analyse

        _, _, table, x_max = self.fit_request() if request is None else request
        return analyse(table, bootstrap=bootstrap, rng=seed, x_max=x_max, compare=("4/3", "1.6"))

    def apply_fit(self, fit):
        """Move phi, nu, f_c to an analysis' combined estimate (where it has one)."""
        with param.parameterized.batch_call_watchers(self):
            self.fit = fit
            for name, value in (("phi", fit.phi), ("nu", fit.nu), ("f_c", fit.fc)):
                if np.isfinite(value):
                    self.show_value(name, float(value))

    # ------------------------------------------------------------------ the universal collapse
    def universal_tables(self):
        return [self.ensemble.tables[n] for n in self.universal_sets]

    def amplitude(self, name):
        """(f_c, A, B) of one table in the universal collapse (default: the common f_c, A = B = 1)."""
        a = self.amplitudes.get(name, {})
        return a.get("f_c", self.f_c), a.get("A", 1.0), a.get("B", 1.0)

    def set_amplitude(self, name, **values):
        new = dict(self.amplitudes)
        new[name] = {**dict(zip(("f_c", "A", "B"), self.amplitude(name))), **values}
        self.amplitudes = new

    def universal_points(self):
        """Per selected table, its family's (x, y, dy, size position in the family) of B N^-phi m2
        against A (f - f_c) N^(1/(2 nu)) (the joint collapse of the universal fit uses those families)."""
        from ..scaling import collapsed

        out = []
        for name in self.universal_sets:
            f_c, a, b = self.amplitude(name)
            x, y, dy, idx = collapsed(self.family(self.ensemble.tables[name]).table, self.phi, self.nu, f_c)
            out.append((a * np.asarray(x), b * np.asarray(y), b * np.asarray(dy), np.asarray(idx)))
        return out

    def universal_quality(self):
        """Per selected table, the library's S of its family's collapse at phi, nu, its f_c, window x_max / A.

        (B rescales values and errors alike and leaves S unchanged.) The joint S over all tables is
        the universal fit's `quality`.
        """
        from ..scaling import quality

        out = {}
        for name in self.universal_sets:
            f_c, a, _ = self.amplitude(name)
            try:
                out[name] = float(quality(self.family(self.ensemble.tables[name]).table, self.phi, self.nu, f_c,
                                          x_max=self.x_max / a))
            except ForceChainsError:
                out[name] = math.nan
        return out

    def universal_request(self):
        """What a universal fit started now is of: (path, table names, tables, x_max)."""
        return (self.path, tuple(self.universal_sets), self.universal_tables() if self.ensemble else [], self.x_max)

    def is_current_universal(self, request):
        """Whether the file and the tables of a universal-fit request are still the selected ones."""
        path, names, tables, _ = request
        return (self.path == path and self.ensemble is not None and tuple(self.universal_sets) == names
                and all(a is b for a, b in zip(self.universal_tables(), tables)))

    def run_universal_fit(self, bootstrap=8, seed=0, request=None):
        """The library's universal analysis (fss.analyse_universal, as `forcechains collapse` of
        several sets) of a request's tables (blocking: run it in a thread)."""
        from ..fss import analyse_universal

        _, _, tables, x_max = self.universal_request() if request is None else request
        return analyse_universal(tables, x_max=x_max, bootstrap=max(int(bootstrap), 2), rng=seed, compare=("4/3", "1.6"))

    def apply_universal(self, analysis):
        """Move phi, nu and every table's f_c, A, B to the joint collapse of a universal analysis."""
        fit = analysis.fit
        with param.parameterized.batch_call_watchers(self):
            self.universal_fit = fit
            self.amplitudes = {n: {"f_c": float(fit.f_c[q]), "A": float(fit.amp_x[q]), "B": float(fit.amp_y[q])}
                               for q, n in enumerate(fit.set_names)}
            self.show_value("phi", float(fit.phi))
            self.show_value("nu", float(fit.nu))
