"""The Edwards flat force ensemble on the snooker packing (docs/science.md, Snooker flat ensemble).

n rows of equal rigid frictionless disks in a triangle ("snooker rack"): n(n+1)/2 disks,
3n(n-1)/2 internal bonds, 3n wall contacts. Every wall contact carries the same fixed force
**[choice]**; the internal forces are the unknowns, uniformly distributed on the polytope
{F >= 0, every disk balanced}. The solution space is spanned by the (n-2)(n-3)/2 wheel moves
(6 spokes of an interior disk -t, 6 rim bonds between its neighbours +t); the sampler of the
paper's Methods picks a random wheel, computes the chord and draws t uniformly on it.

Units: lengths in the disk radius (diameter 2); forces in units of the starting internal force
c = 1, so the wall force is sqrt(3) and the mean internal force is exactly 1 at all times (the
wheel moves conserve the sum of internal forces). Time is counted in moves and in sweeps
(one sweep = as many moves as wheels).

Orientation: apex on top, row r = 0 ... n-1 from the apex holds disks k = 0 ... r at
x = 2k - r, y = sqrt(3) (n - 1 - r). Spanning **[choice]**: a cluster spans when it joins the
lower halves (rows r >= (n-1)/2) of the two slanted walls, which are at least n/2 diameters
apart; the whole walls would meet at the apex, where a single small cluster touches both.
Boundary bits: 1 lower left wall, 2 lower right wall, 4 bottom wall (never paired with 8, so it
plays no part in spanning).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse

from .. import _check
from ..errors import InvalidInputError
from ..records import ContactNetwork
from ._chains import iter_chain_samples
from ._snooker_kernels import _rebuild_kernel, _wheel_moves_kernel

WALL_FORCE = float(np.sqrt(3.0))
"""Force of every wall contact: with all internal forces 1 it balances every boundary disk."""

RACK_ASPECT = 1.0
"""M2Table.aspect of a rack: a label of the shape (an equilateral triangle at every size), not the
ratio of its bounding box; racks are open (periodic False)."""

_SQ3 = np.sqrt(3.0)
# Outward normals of the left, right and bottom walls; a wall pushes a disk along -normal.
_WALL_NORMALS = np.array([[-_SQ3 / 2, 0.5], [_SQ3 / 2, 0.5], [0.0, -1.0]])


@dataclass(frozen=True, slots=True)
class SnookerGeometry:
    """The fixed contact geometry of an n-row snooker packing.

    n_rows : n, >= 4 (the smallest rack with an interior disk)
    positions : (n_disks, 2) float64 disk centres
    i, j : (n_bonds,) int64 internal bonds
    wall_disk : (3n,) int64 disk of each wall contact; wall_normal : (3n, 2) its wall's outward
        unit normal (the wall pushes the disk along -wall_normal)
    interior : (n_wheels,) int64 interior disks, one wheel each
    wheels : (n_wheels, 12) int64 bond indices: 6 spokes then 6 rims, in angular order
    boundary : (n_disks,) int64 bit mask (1 lower left wall, 2 lower right wall, 4 bottom wall)
    """

    n_rows: int
    positions: np.ndarray
    i: np.ndarray
    j: np.ndarray
    wall_disk: np.ndarray
    wall_normal: np.ndarray
    interior: np.ndarray
    wheels: np.ndarray
    boundary: np.ndarray

    @property
    def n_disks(self) -> int:
        return self.positions.shape[0]

    @property
    def n_bonds(self) -> int:
        return self.i.shape[0]

    @property
    def n_wheels(self) -> int:
        return self.wheels.shape[0]


def _frozen(a, dtype):
    a = np.ascontiguousarray(a, dtype=dtype)
    a.setflags(write=False)
    return a


def snooker_geometry(n_rows) -> SnookerGeometry:
    """Build the n-row snooker rack: disks, bonds, wall contacts and wheels.

    Raises InvalidInputError for n_rows < 4 (no interior disk, nothing to sample).
    """
    n = _check.integer("n_rows", n_rows, minimum=4)
    index = {}
    pos = []
    for r in range(n):
        for k in range(r + 1):
            index[r, k] = len(pos)
            pos.append((2.0 * k - r, _SQ3 * (n - 1 - r)))
    bonds = {}
    bi, bj = [], []

    def add(a, b):
        bonds[a, b] = bonds[b, a] = len(bi)
        bi.append(a)
        bj.append(b)

    for r in range(n):
        for k in range(r + 1):
            if k < r:
                add(index[r, k], index[r, k + 1])
            if r < n - 1:
                add(index[r, k], index[r + 1, k])
                add(index[r, k], index[r + 1, k + 1])
    wall_disk, wall_side = [], []
    boundary = np.zeros(len(pos), dtype=np.int64)
    for r in range(n):
        for side, k in ((0, 0), (1, r)):
            wall_disk.append(index[r, k])
            wall_side.append(side)
            if 2 * r >= n - 1:
                boundary[index[r, k]] |= 1 << side
    for k in range(n):
        wall_disk.append(index[n - 1, k])
        wall_side.append(2)
        boundary[index[n - 1, k]] |= 4
    interior, wheels = [], []
    for r in range(2, n - 1):
        for k in range(1, r):
            c = index[r, k]
            # Neighbours in angular order E, NE, NW, W, SW, SE.
            ring = [index[r, k + 1], index[r - 1, k], index[r - 1, k - 1], index[r, k - 1], index[r + 1, k], index[r + 1, k + 1]]
            spokes = [bonds[c, q] for q in ring]
            rims = [bonds[ring[a], ring[(a + 1) % 6]] for a in range(6)]
            interior.append(c)
            wheels.append(spokes + rims)
    return SnookerGeometry(
        n_rows=n,
        positions=_frozen(pos, np.float64),
        i=_frozen(bi, np.int64),
        j=_frozen(bj, np.int64),
        wall_disk=_frozen(wall_disk, np.int64),
        wall_normal=_frozen(_WALL_NORMALS[wall_side], np.float64),
        interior=_frozen(interior, np.int64),
        wheels=_frozen(np.array(wheels, dtype=np.int64).reshape(-1, 12), np.int64),
        boundary=_frozen(boundary, np.int64),
    )


def balance_matrix(geometry: SnookerGeometry) -> scipy.sparse.csr_matrix:
    """Sparse (2 n_disks, n_bonds) matrix B: B @ F is the net internal force on every disk.

    Row 2d is the x component on disk d, row 2d+1 the y component. A bond pushes its two disks
    apart along the unit vector joining them.
    """
    g = geometry
    u = g.positions[g.j] - g.positions[g.i]
    u = u / np.linalg.norm(u, axis=1)[:, None]
    b = np.arange(g.n_bonds)
    rows = np.concatenate([2 * g.i, 2 * g.i + 1, 2 * g.j, 2 * g.j + 1])
    cols = np.concatenate([b, b, b, b])
    vals = np.concatenate([-u[:, 0], -u[:, 1], u[:, 0], u[:, 1]])
    return scipy.sparse.csr_matrix((vals, (rows, cols)), shape=(2 * g.n_disks, g.n_bonds))


def wall_load(geometry: SnookerGeometry, wall_force=WALL_FORCE) -> np.ndarray:
    """(2 n_disks,) net wall force on every disk, laid out like the rows of balance_matrix."""
    g = geometry
    load = np.zeros((g.n_disks, 2))
    np.add.at(load, g.wall_disk, -wall_force * g.wall_normal)
    return load.reshape(-1)


def wheel_matrix(geometry: SnookerGeometry) -> scipy.sparse.csr_matrix:
    """Sparse (n_bonds, n_wheels) matrix W: column w is wheel move w (spokes -1, rims +1)."""
    g = geometry
    cols = np.repeat(np.arange(g.n_wheels), 12)
    vals = np.tile(np.r_[-np.ones(6), np.ones(6)], g.n_wheels)
    return scipy.sparse.csr_matrix((vals, (g.wheels.reshape(-1), cols)), shape=(g.n_bonds, g.n_wheels))


def balance_residual(geometry: SnookerGeometry, forces) -> np.ndarray:
    """(n_disks,) |net force| on every disk (internal forces plus the fixed walls)."""
    f = _check.array("forces", forces, np.float64, (geometry.n_bonds,))
    net = balance_matrix(geometry) @ f + wall_load(geometry)
    return np.hypot(net[0::2], net[1::2])


class SnookerChain:
    """One Markov chain of the flat ensemble on an n-row snooker rack.

    The state really changes here, so this is a small mutable object: `forces` (n_bonds,) and the
    accumulated wheel amplitudes `tau` (n_wheels,), advanced in place by the numba kernel. It
    starts from the exact interior point (all internal forces 1) and draws all its randomness
    from `seed` (an int, a SeedSequence or a Generator; numba reproduces NumPy's stream).
    """

    def __init__(self, n_rows, seed):
        self.geometry = snooker_geometry(n_rows)
        self.rng = np.random.default_rng(seed)
        self.forces = np.ones(self.geometry.n_bonds)
        self.tau = np.zeros(self.geometry.n_wheels)
        self.moves = 0

    @property
    def sweeps(self) -> float:
        return self.moves / self.geometry.n_wheels

    def advance(self, n_moves):
        """Make `n_moves` >= 0 wheel moves."""
        n_moves = _check.integer("n_moves", n_moves, minimum=0)
        self.moves += _wheel_moves_kernel(self.forces, self.tau, self.geometry.wheels, self.rng, n_moves)

    def sweep(self, n_sweeps=1):
        """Make `n_sweeps` >= 0 sweeps (n_sweeps * n_wheels moves)."""
        n_sweeps = _check.integer("n_sweeps", n_sweeps, minimum=0)
        self.advance(n_sweeps * self.geometry.n_wheels)

    def reproject(self) -> float:
        """Replace the running forces by 1 + W tau summed afresh; return the largest change.

        The running forces accumulate one rounding error per update; the rebuilt ones are exactly
        balanced up to the rounding of one sum. A rebuilt force that rounds below 0 (a force
        within rounding of 0) keeps its running value, so positivity is never broken.
        """
        rebuilt = _rebuild_kernel(np.ones(self.geometry.n_bonds), self.tau, self.geometry.wheels)
        keep = rebuilt < 0
        rebuilt[keep] = self.forces[keep]
        change = float(np.max(np.abs(rebuilt - self.forces))) if rebuilt.size else 0.0
        self.forces[:] = rebuilt
        return change

    def network(self) -> ContactNetwork:
        """The current forces as a ContactNetwork (wall contacts are not bonds)."""
        return to_network(self.geometry, self.forces)


def to_network(geometry: SnookerGeometry, forces) -> ContactNetwork:
    """Wrap internal forces on a snooker rack as a ContactNetwork (open, with boundary bits)."""
    g = geometry
    lo = g.positions.min(axis=0) - 1.0
    hi = g.positions.max(axis=0) + 1.0
    return ContactNetwork(
        n_nodes=g.n_disks,
        i=g.i,
        j=g.j,
        force=np.asarray(forces, dtype=np.float64),
        branch=g.positions[g.j] - g.positions[g.i],
        positions=g.positions,
        radii=np.ones(g.n_disks),
        box=hi - lo,
        origin=lo,
        periodic=False,
        boundary=g.boundary,
        source="snooker",
    )


def iter_snooker_chain(n_rows, n_samples, thin, burn_in, seed, reproject_every=0):
    """Generator form of run_snooker_chain: one ContactNetwork at a time (constant memory).

    A network holds ~40 bytes per bond (n = 206: 2.5 MB), so long chains should be consumed
    sample by sample (sweep each, keep only m2 on the grid) instead of as a list.
    """
    n_samples = _check.integer("n_samples", n_samples, minimum=0)
    thin = _check.integer("thin", thin, minimum=1)
    burn_in = _check.integer("burn_in", burn_in, minimum=0)
    reproject_every = _check.integer("reproject_every", reproject_every, minimum=0)
    chain = SnookerChain(n_rows, seed)
    return iter_chain_samples(chain, n_samples, thin, burn_in, reproject_every)


def run_snooker_chain(n_rows, n_samples, thin, burn_in, seed, reproject_every=0) -> list[ContactNetwork]:
    """Sample one chain: `burn_in` sweeps, then `n_samples` samples `thin` sweeps apart.

    The plain, deterministic task entry point (for the CLI and the MPI batch): everything is a
    function of the arguments. `reproject_every` > 0 rebuilds the forces from the wheel amplitudes
    every that many sweeps (rounding drift is measured to be far below 1e-10 without it; see
    docs/sources.md), 0 never. Bad input raises before any work (n_rows < 4, negative sweeps).
    """
    return list(iter_snooker_chain(n_rows, n_samples, thin, burn_in, seed, reproject_every))


def chain_seeds(seed, n_chains) -> list[np.random.SeedSequence]:
    """Independent seeds of `n_chains` chains spawned from one root seed (order-independent)."""
    n_chains = _check.integer("n_chains", n_chains, minimum=1)
    seed = _check.integer("seed", seed, minimum=0)
    return np.random.SeedSequence(seed).spawn(n_chains)


def check_forces(geometry: SnookerGeometry, forces) -> dict:
    """Exactness figures of a state: max balance residual / <F>, min force, mean force."""
    f = _check.array("forces", forces, np.float64, (geometry.n_bonds,))
    mean = float(f.mean())
    res = float(balance_residual(geometry, f).max()) / mean
    return {"max_residual_rel": res, "min_force": float(f.min()), "mean_force": mean}


def integrated_autocorrelation_time(series, window=6.0) -> float:
    """tau_int = 1 + 2 sum_t rho(t) of a time series, in units of its spacing.

    Sokal's automatic window: the sum stops at the first M >= window * tau_int(M), which keeps
    the bias and the noise of the estimate both small when the series is >> tau_int long.
    Thinning by 2 tau_int gives nearly independent samples.
    """
    x = _check.array("series", series, np.float64, (None,))
    n = x.shape[0]
    if n < 4:
        raise InvalidInputError(f"series: expected at least 4 values, got {n}")
    x = x - x.mean()
    if not np.any(x):
        return 1.0
    spec = np.fft.rfft(x, 2 * n)
    acf = np.fft.irfft(spec * np.conj(spec))[:n]
    acf /= acf[0]
    tau = 1.0
    for m in range(1, n):
        tau = 1.0 + 2.0 * acf[1 : m + 1].sum()
        if m >= window * tau:
            break
    return float(max(tau, 1e-12))


def m2_series(n_rows, n_records, every, burn_in, seed, f_grid) -> np.ndarray:
    """(n_records, len(f_grid)) m2 of one chain recorded every `every` sweeps after `burn_in`.

    The raw material of autocorrelation times and of the error of m2 against run length.
    """
    from ..network import sweep_on_grid

    n_records = _check.integer("n_records", n_records, minimum=1)
    every = _check.integer("every", every, minimum=1)
    burn_in = _check.integer("burn_in", burn_in, minimum=0)
    grid = _check.array("f_grid", f_grid, np.float64, (None,))
    chain = SnookerChain(n_rows, seed)
    chain.sweep(burn_in)
    out = np.empty((n_records, grid.shape[0]))
    for q in range(n_records):
        chain.sweep(every)
        out[q] = sweep_on_grid(chain.network(), grid).m2[0]
    return out


def autocorrelation_near_peak(records, f_grid, half_width=0.3) -> dict:
    """Where m2 peaks, and the largest tau_int of m2 within +-half_width of the peak.

    records : (n, k) m2 series (m2_series); returns f_peak, tau_peak (at the peak), tau_max
    (over the window) in units of the record spacing, and the per-f taus of the window.
    """
    rec = _check.array("records", records, np.float64, (None, None))
    grid = _check.array("f_grid", f_grid, np.float64, (rec.shape[1],))
    mean = rec.mean(axis=0)
    k = int(np.argmax(mean))
    window = np.flatnonzero(np.abs(grid - grid[k]) <= half_width)
    taus = np.array([integrated_autocorrelation_time(rec[:, q]) for q in window])
    return {
        "f_peak": float(grid[k]),
        "m2_peak": float(mean[k]),
        "tau_peak": float(taus[np.flatnonzero(window == k)[0]]),
        "tau_max": float(taus.max()),
        "f_window": grid[window],
        "tau_window": taus,
    }


def pilot_thin(n_rows, burn_in, seed, sweeps=1000, f_grid=None) -> tuple[int, dict]:
    """Thinning from a measured autocorrelation time: ceil(2 tau_max) sweeps.

    One pilot chain of `sweeps` sweeps after `burn_in`; tau_max is the largest tau_int of m2
    within +-0.3 <F> of the peak of m2 (the finite-size f_c). Returns (thin, figures).
    """
    from ..network import DEFAULT_F_GRID

    grid = DEFAULT_F_GRID if f_grid is None else f_grid
    seq = np.random.SeedSequence(_check.integer("seed", seed, minimum=0), spawn_key=(int(n_rows), 2**31))
    ac = autocorrelation_near_peak(m2_series(n_rows, sweeps, 1, burn_in, seq, grid), grid)
    return max(1, int(np.ceil(2 * ac["tau_max"]))), ac


def snooker_spec(rows, n_samples, thin, burn_in, n_chains, seed):
    """The ensemble job of snooker_table: per rack size n one set of `n_chains` chain tasks
    (thin: int, or a dict n -> thin). Chain c of size n, 'snooker/snooker_n<n>/<c:06d>', is seeded
    by forcechains.tasks.task_seed(seed, task id), so mpi_jobs/ensemble.py gives the same samples."""
    from ..spec import parse_spec

    return parse_spec({"seed": seed, "snooker": [
        {"rows": n, "samples": n_samples, "thin": thin[n] if isinstance(thin, dict) else thin, "burn_in": burn_in,
         "count": n_chains} for n in rows]})


def snooker_table(rows, n_samples, thin, burn_in, n_chains, seed, f_grid=None, variant="sum_excl_largest_over_N",
                  shuffle=False, block=10, progress=None):
    """m2(f, N) tables of the flat ensemble over rack sizes `rows`, streamed (no sample is kept).

    The tasks of snooker_spec(rows, n_samples, thin, burn_in, n_chains, seed), run here
    (forcechains.tasks.tables_of_spec). Per chain: `burn_in` sweeps, then `n_samples` samples
    `thin` sweeps apart (thin: int, or a dict n -> thin). groups: consecutive blocks of `block`
    samples of a chain form one unit of the error estimate (batch means); unit ids differ between
    sizes (independent chains), so the collapse bootstrap resamples each size on its own.
    shuffle=True also returns the table of the same forces randomly permuted over the bonds
    ('snooker_shuffled': percolation on the same geometry with the same force distribution; the
    permutations are drawn from each chain's seed, spawned). Returns [table] or [table, shuffled];
    every size is open with aspect RACK_ASPECT. progress : optional callable(n, chains done, n_chains).
    """
    from ..network import DEFAULT_F_GRID
    from ..tasks import tables_of_spec

    grid = DEFAULT_F_GRID if f_grid is None else _check.array("f_grid", f_grid, np.float64, (None,))
    n_samples = _check.integer("n_samples", n_samples, minimum=1)
    burn_in = _check.integer("burn_in", burn_in, minimum=0)
    n_chains = _check.integer("n_chains", n_chains, minimum=1)
    block = _check.integer("block", block, minimum=1)
    seed = _check.integer("seed", seed, minimum=0)
    sizes = [snooker_geometry(n).n_rows for n in rows]
    if len(set(sizes)) != len(sizes):
        raise InvalidInputError(f"rows: expected distinct rack sizes, got {list(rows)}")
    thins = {n: _check.integer(f"thin[{n}]", thin[n] if isinstance(thin, dict) else thin, minimum=1) for n in sizes}

    def done(task):
        if progress is not None:
            progress(task.params["rows"], task.index + 1, n_chains)

    out = tables_of_spec(snooker_spec(sizes, n_samples, thins, burn_in, n_chains, seed), grid, variant, name="snooker",
                         block=block, shuffle=shuffle, progress=done)
    return [out["snooker"]] if not shuffle else [out[0]["snooker"], out[1]["snooker_shuffled"]]


# ---------------------------------------------------------------------------------------------
# Equilibration: slow observables, a far-from-typical start, autocorrelation times (issue 13).
# ---------------------------------------------------------------------------------------------

MODE_NAMES = ("lr_bottom", "lr_middle", "lr", "tb", "centre")
"""Long-wavelength force modes (slow_mode_matrix): left-right differences of the mean force in the
bottom and middle thirds of the rack height and in the whole rack, top third minus bottom third,
and the central disc minus the rest."""

SLOW_NAMES = MODE_NAMES + ("corr_half", "f_span", "m2_peak")
"""Columns of an equilibration series: the modes, C(r) at r = round(n/2) diameters, f_span, m2 at
its peak."""

DEFAULT_M2_GRID = np.round(np.arange(1.2, 2.21, 0.1), 10)
"""Thresholds (units of <F>) at which equilibration series record m2; the peak is chosen after the run."""


def bond_midpoints(geometry: SnookerGeometry) -> np.ndarray:
    """(n_bonds, 2) midpoints of the internal bonds, lengths in disk radii."""
    return 0.5 * (geometry.positions[geometry.i] + geometry.positions[geometry.j])


def slow_mode_matrix(geometry: SnookerGeometry) -> scipy.sparse.csr_matrix:
    """Sparse (len(MODE_NAMES), n_bonds) matrix M: M @ F are the long-wavelength modes of F.

    Height y of a bond midpoint, rack height H = sqrt(3)(n - 1); thirds: y < H/3 (bottom),
    H/3 <= y < 2H/3 (middle), y >= 2H/3 (top). Each row is a difference of two mean forces
    (units of <F>), so each mode is 0 at the uniform start and 0 on average by symmetry (the
    left-right ones) or a fixed number (tb, centre):
    lr_bottom / lr_middle / lr : mean F with x < 0 minus mean F with x > 0 in the bottom third /
    middle third / whole rack (bonds on x = 0 are left out); tb : top third minus bottom third;
    centre : bonds within H/3 of the centroid minus the others.
    """
    g = geometry
    mid = bond_midpoints(g)
    x, y = mid[:, 0], mid[:, 1]
    h = _SQ3 * (g.n_rows - 1)
    eps = 1e-9
    bottom, middle, top = y < h / 3 - eps, (y >= h / 3 - eps) & (y < 2 * h / 3 - eps), y >= 2 * h / 3 - eps
    left, right = x < -eps, x > eps
    centre = np.hypot(x, y - h / 3) < h / 3
    pairs = ((bottom & left, bottom & right), (middle & left, middle & right), (left, right), (top, bottom),
             (centre, ~centre))
    rows = np.zeros((len(pairs), g.n_bonds))
    for k, (a, b) in enumerate(pairs):
        rows[k, a] = 1.0 / np.count_nonzero(a)
        rows[k, b] = -1.0 / np.count_nonzero(b)
    return scipy.sparse.csr_matrix(rows)


def half_distance_pairs(geometry: SnookerGeometry, distance=None) -> tuple[np.ndarray, np.ndarray]:
    """Bond pairs (a, b) whose midpoints differ by `distance` diameters along a lattice direction.

    distance : an integer number of diameters, default round(n/2). The three lattice directions
    (0, 60 and 120 degrees) are pooled; a bond and its translate have the same orientation.
    C(r) of one state is then mean((F_a - 1)(F_b - 1)) over the pairs (forces in units of <F> = 1).
    """
    g = geometry
    m = int(round(g.n_rows / 2)) if distance is None else _check.integer("distance", distance, minimum=1)
    mid = bond_midpoints(g)
    key = {(round(2 * px), round(2 * py / _SQ3)): b for b, (px, py) in enumerate(mid)}
    a_out, b_out = [], []
    # steps of one diameter (2 radii) along 0, 60, 120 degrees, in the (2x, 2y/sqrt3) integer key
    for dx, dy in ((4, 0), (2, 2), (-2, 2)):
        for (kx, ky), b in key.items():
            other = key.get((kx + m * dx, ky + m * dy))
            if other is not None:
                a_out.append(b)
                b_out.append(other)
    return np.array(a_out, dtype=np.int64), np.array(b_out, dtype=np.int64)


def snooker_chain(n_rows, seed, start="uniform") -> SnookerChain:
    """A SnookerChain from the uniform start (`start='uniform'`, exactly SnookerChain(n_rows, seed))
    or from given wheel amplitudes (`start` an (n_wheels,) array tau0: forces 1 + W tau0, e.g.
    far_start(...)['tau']). The random stream is the same for either start."""
    chain = SnookerChain(n_rows, seed)
    if isinstance(start, str):
        _check.choice("start", start, ("uniform",))
        return chain
    tau0 = _check.array("start", start, np.float64, (chain.geometry.n_wheels,))
    forces = _rebuild_kernel(np.ones(chain.geometry.n_bonds), tau0, chain.geometry.wheels)
    if not np.all(forces > 0):
        raise InvalidInputError(f"start: expected wheel amplitudes giving forces > 0, got min force {forces.min():.3g}")
    chain.tau[:] = tau0
    chain.forces[:] = forces
    return chain


def far_start(geometry: SnookerGeometry, mode="lr_bottom", sign=1.0, weight=0.99) -> dict:
    """A strictly interior start far from typical: an LP vertex pushed slightly inside.

    Solves max sign * (mode of F) over the polytope, in the wheel amplitudes tau (F = 1 + W tau,
    balanced by construction, F >= 0), with scipy's HiGHS (interior point); the start is tau0 = weight * tau_vertex,
    i.e. F0 = weight * F_vertex + (1 - weight) * 1 (the uniform start), so every force is at least
    ~(1 - weight). Returns tau (start amplitudes), forces (F0), vertex_forces, mode value at the
    vertex and at the start, and check_forces(F0). Raises InvalidInputError when the LP fails.
    """
    from scipy.optimize import linprog

    g = geometry
    _check.choice("mode", mode, MODE_NAMES)
    weight = _check.real("weight", weight, low=0.0, high=1.0, low_open=True, high_open=True)
    sign = _check.real("sign", sign)
    w = wheel_matrix(g)
    c_mode = np.asarray(slow_mode_matrix(g)[MODE_NAMES.index(mode)].todense()).ravel()
    # max sign * c.(1 + W tau)  <=>  min -sign * (W^T c).tau  subject to  -W tau <= 1; the
    # interior-point solver is ~20x faster than simplex here (n = 103: 5 s CPU)
    res = linprog(-sign * (w.T @ c_mode), A_ub=-w, b_ub=np.ones(g.n_bonds), bounds=(None, None), method="highs-ipm")
    if res.status != 0:
        raise InvalidInputError(f"far_start: expected a solvable LP, got status {res.status} ({res.message})")
    tau_v = np.asarray(res.x, dtype=np.float64)
    ones = np.ones(g.n_bonds)
    f_v = _rebuild_kernel(ones, tau_v, g.wheels)
    tau0 = weight * tau_v
    f0 = _rebuild_kernel(ones, tau0, g.wheels)
    return {"tau": tau0, "forces": f0, "vertex_forces": f_v, "mode": mode, "sign": sign, "weight": weight,
            "vertex_value": float(c_mode @ f_v), "start_value": float(c_mode @ f0), "check": check_forces(g, f0)}


def slow_series(chain: SnookerChain, n_records, every, m2_grid=None, reproject_every=0) -> dict:
    """Advance `chain` and record the slow observables every `every` sweeps, `n_records` times.

    Returns a dict: names (SLOW_NAMES without m2_peak), values (n_records, len(names)), m2
    (n_records, len(m2_grid)) m2 at m2_grid, m2_grid, sweeps (n_records,) the chain's sweep count
    at each record, initial and initial_m2 (the same of the state before the first sweep),
    cpu_s and wall_s of the call. m2_peak is read later (slow_table) from the
    column where the mean of m2 is largest. `reproject_every` > 0 rebuilds the forces from the
    wheel amplitudes every that many records.
    """
    import time

    from ..network import sweep_on_grid

    n_records = _check.integer("n_records", n_records, minimum=1)
    every = _check.integer("every", every, minimum=1)
    reproject_every = _check.integer("reproject_every", reproject_every, minimum=0)
    grid = DEFAULT_M2_GRID if m2_grid is None else _check.array("m2_grid", m2_grid, np.float64, (None,))
    g = chain.geometry
    modes = slow_mode_matrix(g)
    pa, pb = half_distance_pairs(g)
    names = SLOW_NAMES[:-1]
    values = np.empty((n_records, len(names)))
    m2 = np.empty((n_records, grid.shape[0]))
    sweeps = np.empty(n_records)
    t0, c0 = time.perf_counter(), time.process_time()
    nm = len(MODE_NAMES)

    def observe(out, out_m2):
        f = chain.forces
        out[:nm] = modes @ f
        out[nm] = np.mean((f[pa] - 1.0) * (f[pb] - 1.0)) if pa.size else np.nan
        gs = sweep_on_grid(chain.network(), grid)
        out[nm + 1] = gs.f_span[0]
        out_m2[:] = gs.m2[0]

    initial, initial_m2 = np.empty(len(names)), np.empty(grid.shape[0])
    observe(initial, initial_m2)
    for q in range(n_records):
        chain.sweep(every)
        if reproject_every and (q + 1) % reproject_every == 0:
            chain.reproject()
        observe(values[q], m2[q])
        sweeps[q] = chain.sweeps
    return {"names": names, "values": values, "m2": m2, "m2_grid": grid, "sweeps": sweeps, "initial": initial,
            "initial_m2": initial_m2, "cpu_s": time.process_time() - c0, "wall_s": time.perf_counter() - t0}


def equilibration_series(n_rows, n_records, every, seed, start="uniform", burn_in=0, m2_grid=None) -> dict:
    """slow_series of a fresh chain: `start` 'uniform' or 'far' (far_start of lr_bottom, pushed
    inside to 0.99) or wheel amplitudes; `burn_in` sweeps before the first record (default 0, so
    the relaxation from the start is recorded). Adds 'start' and, for 'far', 'far' (far_start)."""
    burn_in = _check.integer("burn_in", burn_in, minimum=0)
    far = None
    if isinstance(start, str) and start == "far":
        far = far_start(snooker_geometry(n_rows))
        start = far["tau"]
    chain = snooker_chain(n_rows, seed, start)
    chain.sweep(burn_in)
    out = slow_series(chain, n_records, every, m2_grid)
    out["start"] = "far" if far is not None else ("uniform" if isinstance(start, str) else "given")
    if far is not None:
        out["far"] = {k: v for k, v in far.items() if k not in ("tau", "forces", "vertex_forces")}
    return out


def tau_estimate(series, every=1, window=6.0, min_length=50.0, n_batches=20) -> dict:
    """Integrated autocorrelation time of one observable, in sweeps, with an error and a verdict.

    series : (n_records,) or (n_chains, n_records), recorded every `every` sweeps, all chains
    equilibrated (cut the burn-in first). Two estimates from the chains pooled about their common
    mean: Sokal's window on the pooled autocorrelation function (tau, error
    tau sqrt(2 (2M + 1) / n_total), M the window) and batch means (tau_bm = B var(batch means) /
    var(x), `n_batches` batches per chain of B records, relative error sqrt(2 / (batches - 1))).
    Both underestimate when a chain is not >> tau long. reliable: each chain is >= `min_length`
    tau long, the two estimates agree within 2 errors, and the record spacing resolves tau
    (tau >= 2 every). Returns tau, tau_err, tau_bm, tau_bm_err, window, length (sweeps per
    chain), length_over_tau, resolved, reliable, every.
    """
    x = _check.array("series", series, np.float64)
    if x.ndim == 1:
        x = x[None, :]
    if x.ndim != 2:
        raise InvalidInputError(f"series: expected shape (n_records,) or (n_chains, n_records), got shape {x.shape}")
    every = _check.real("every", every, low=0.0, low_open=True)
    n_chains, n = x.shape
    if n < 4:
        raise InvalidInputError(f"series: expected at least 4 values per chain, got {n}")
    dev = x - x.mean()
    var = float(np.mean(dev ** 2))
    length = n * every
    if var == 0.0:
        return {"tau": every, "tau_err": 0.0, "tau_bm": every, "tau_bm_err": 0.0, "window": 0, "length": length,
                "length_over_tau": n, "resolved": False, "reliable": False, "every": every}
    spec = np.fft.rfft(dev, 2 * n, axis=1)
    acf = np.fft.irfft(spec * np.conj(spec), axis=1)[:, :n].sum(axis=0)
    acf = acf / acf[0]
    tau_rec, m = 1.0, 0
    for m in range(1, n):
        tau_rec = 1.0 + 2.0 * acf[1 : m + 1].sum()
        if m >= window * tau_rec:
            break
    tau_rec = max(tau_rec, 1e-12)
    tau_err_rec = tau_rec * np.sqrt(2.0 * (2 * m + 1) / (n * n_chains))
    b = max(1, n // n_batches)
    k = n // b
    means = dev[:, : k * b].reshape(n_chains, k, b).mean(axis=2).ravel()
    tau_bm_rec = b * float(np.mean(means ** 2)) / var
    tau_bm_err_rec = tau_bm_rec * np.sqrt(2.0 / max(means.size - 1, 1))
    tau, tau_err = every * tau_rec, every * tau_err_rec
    tau_bm, tau_bm_err = every * tau_bm_rec, every * tau_bm_err_rec
    resolved = bool(tau_rec >= 2.0)
    agree = abs(tau_bm - tau) <= 2.0 * np.hypot(tau_err, tau_bm_err)
    big = max(tau, tau_bm)
    return {"tau": float(tau), "tau_err": float(tau_err), "tau_bm": float(tau_bm), "tau_bm_err": float(tau_bm_err),
            "window": int(m), "length": float(length), "length_over_tau": float(length / big), "resolved": resolved,
            "reliable": bool(resolved and agree and length / big >= min_length), "every": float(every)}


def _values_with_peak(runs, peak):
    return [np.column_stack([r["values"], r["m2"][:, peak]]) for r in runs]


def _moving_mean(x, w):
    if w <= 1:
        return x
    c = np.cumsum(np.r_[0.0, x])
    return (c[w:] - c[:-w]) / w


def equilibration_analysis(uniform, far, burn_in_factor=20.0, band=2.0, min_length=50.0, iterations=3) -> dict:
    """Autocorrelation times, burn-in and two-start agreement from equilibration series.

    uniform, far : lists of equilibration_series results of one rack size (same `every`, same
    number of records, recorded from sweep `every` on). Procedure: m2_peak is m2 at the grid
    column where the mean m2 of the uniform runs' second halves is largest. Burn-in: start from
    half the run; `iterations` times, estimate tau of every observable (tau_estimate) on all
    chains of both starts after the burn-in and set burn-in = burn_in_factor * tau_max (tau_max
    over observables, the larger of the window and batch-means values), capped at half the run
    (then burn_in_ok is False: the run is too short for its own tau). Two-start difference per
    observable: (mean_far - mean_uniform) / sqrt(err_u^2 + err_f^2) after the burn-in, each
    error sd sqrt(tau / (records of that start)). Relaxation of the far start: the first sweep at
    which the moving mean (over max(1, tau / every) records) of each far chain lies within
    +-band sd_u of the uniform mean (sd_u: of the same moving mean of the uniform runs after
    burn-in), the largest over far chains (nan: never within the run); start_sigma is the far
    start's distance from that mean in sd of the raw observable (from far[0]['initial']).
    """
    if not uniform or not far:
        raise InvalidInputError("runs: expected at least one uniform and one far run")
    every = float(uniform[0]["sweeps"][0])
    n = uniform[0]["values"].shape[0]
    grid = uniform[0]["m2_grid"]
    half = np.concatenate([r["m2"][n // 2:] for r in uniform])
    peak = int(np.argmax(half.mean(axis=0)))
    names = tuple(uniform[0]["names"]) + ("m2_peak",)
    u = np.stack(_values_with_peak(uniform, peak))  # (chains, records, observables)
    f = np.stack(_values_with_peak(far, peak))
    both = np.concatenate([u, f])
    r0 = far[0]
    start = np.r_[r0["initial"], r0["initial_m2"][peak]] if "initial" in r0 else f[0, 0]
    burn = n // 2
    taus = None
    for _ in range(max(1, iterations)):
        taus = [tau_estimate(both[:, burn:, k], every, min_length=min_length) for k in range(len(names))]
        tau_max = max(max(t["tau"], t["tau_bm"]) for t in taus if np.isfinite(t["tau"]))
        burn = int(min(n // 2, np.ceil(burn_in_factor * tau_max / every)))
    burn_ok = bool(burn_in_factor * tau_max <= (n // 2) * every)
    per = {}
    for k, name in enumerate(names):
        t = taus[k]
        tau = max(t["tau"], t["tau_bm"])
        xu, xf = u[:, burn:, k], f[:, burn:, k]
        sd_u = float(np.nanstd(xu))
        err_u = float(np.nanstd(xu) * np.sqrt(tau / every / np.count_nonzero(np.isfinite(xu))))
        err_f = float(np.nanstd(xf) * np.sqrt(tau / every / np.count_nonzero(np.isfinite(xf))))
        mu_u, mu_f = float(np.nanmean(xu)), float(np.nanmean(xf))
        comb = np.hypot(err_u, err_f)
        w = max(1, int(round(tau / every)))
        sm_u = np.concatenate([_moving_mean(c, w) for c in xu])
        sd_sm = float(np.nanstd(sm_u))
        relax = []
        for c in f[:, :, k]:
            sm = _moving_mean(c, w)
            inside = np.flatnonzero(np.abs(sm - mu_u) <= band * sd_sm)
            relax.append(float((inside[0] + w) * every) if inside.size else float("nan"))
        per[name] = {**t, "mean_uniform": mu_u, "err_uniform": err_u, "mean_far": mu_f, "err_far": err_f,
                     "sd": sd_u, "diff_sigma": float((mu_f - mu_u) / comb) if comb > 0 else float("nan"),
                     "relax": float(np.max(relax)) if not np.any(np.isnan(relax)) else float("nan"),
                     "start_sigma": float((start[k] - mu_u) / sd_u) if sd_u > 0 else float("nan")}
    tau_max = max(max(v["tau"], v["tau_bm"]) for v in per.values())
    slowest = max(per, key=lambda k: max(per[k]["tau"], per[k]["tau_bm"]))
    return {"observables": per, "names": names, "every": every, "records": n, "sweeps": n * every,
            "chains_uniform": len(uniform), "chains_far": len(far), "burn_in": burn * every, "burn_in_ok": burn_ok,
            "tau_max": tau_max, "slowest": slowest, "recommended_burn_in": burn_in_factor * tau_max,
            "all_reliable": all(v["reliable"] for v in per.values()), "f_peak": float(grid[peak]),
            "cpu_s": sum(r["cpu_s"] for r in uniform + far), "wall_s": sum(r["wall_s"] for r in uniform + far)}


def growth_exponent(n_rows, tau, tau_err) -> dict:
    """Fit tau = A n^z by weighted least squares in log tau (sigma of log tau = tau_err / tau).

    Returns z, z_err (from the covariance, scaled up by sqrt(chi2/dof) when that exceeds 1), A,
    chi2, dof. Needs at least 2 sizes (z_err is then the propagated error alone).
    """
    n = _check.array("n_rows", n_rows, np.float64, (None,))
    t = _check.array("tau", tau, np.float64, (n.shape[0],))
    e = _check.array("tau_err", tau_err, np.float64, (n.shape[0],))
    if n.shape[0] < 2:
        raise InvalidInputError(f"n_rows: expected at least 2 sizes, got {n.shape[0]}")
    sig = np.maximum(e / t, 1e-3)
    a = np.column_stack([np.ones_like(n), np.log(n)]) / sig[:, None]
    coef, *_ = np.linalg.lstsq(a, np.log(t) / sig, rcond=None)
    cov = np.linalg.inv(a.T @ a)
    resid = (np.log(t) - coef[0] - coef[1] * np.log(n)) / sig
    dof = n.shape[0] - 2
    chi2 = float(resid @ resid)
    scale = max(1.0, np.sqrt(chi2 / dof)) if dof > 0 else 1.0
    return {"z": float(coef[1]), "z_err": float(np.sqrt(cov[1, 1]) * scale), "A": float(np.exp(coef[0])),
            "chi2": chi2, "dof": dof}
