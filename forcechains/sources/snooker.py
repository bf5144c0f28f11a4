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
