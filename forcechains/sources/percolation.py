"""Random bond percolation, the exact control of the whole pipeline (docs/science.md, Percolation control).

Units: forces are dimensionless draws (U(0,1) by default, mean 1/2); the sweep measures the
threshold f in units of each sample's own mean force, so with U(0,1) forces a bond is kept at f
with probability p = 1 - f/2 and the percolation threshold p_c maps to f_c = 2 (1 - p_c):
triangular bond p_c = 2 sin(pi/18) = 0.347296 -> f_c = 1.305407; square p_c = 1/2 -> f_c = 1.
Lattice lengths are in lattice spacings (grain radius 1/2: neighbouring grains touch); sites
sit half a spacing (square) or a quarter spacing and half a row (triangular) inside the cell, so
the two sides of every halving piece are equivalent.

Lattices are periodic on a rectangular cell and carry bond images, so the sweep detects
wrapping clusters; their positions and box also allow subsystem halving.
- square L x L: sites (x, y), bonds to (x+1, y) and (x, y+1); N = 2 L^2.
- triangular L x L (L even): rows y at height y sqrt(3)/2, odd rows shifted by 1/2; bonds to
  the right neighbour and the two neighbours in the row above; N = 3 L^2, box (L, L sqrt(3)/2).
"""
from __future__ import annotations

import functools
import math

import numpy as np

from .. import _check
from ..errors import InvalidInputError
from ..records import ContactNetwork

LATTICES = ("triangular", "square")
#: Exact bond-percolation thresholds (Sykes & Essam, J. Math. Phys. 5, 1117 (1964)).
P_C = {"triangular": 2.0 * math.sin(math.pi / 18.0), "square": 0.5}
DISTRIBUTIONS = ("uniform", "exponential")


def f_c_uniform(lattice: str) -> float:
    """Exact threshold in units of <F> for U(0,1) forces: f_c = 2 (1 - p_c)."""
    _check.choice("lattice", lattice, LATTICES)
    return 2.0 * (1.0 - P_C[lattice])


def _rng(rng):
    if isinstance(rng, np.random.Generator):
        return rng
    if isinstance(rng, (int, np.integer)) and not isinstance(rng, bool) and rng >= 0:
        return np.random.default_rng(int(rng))
    raise InvalidInputError(f"rng: expected a numpy Generator or a seed >= 0, got {rng!r}")


def cell_box(lattice: str, size: int) -> np.ndarray:
    """(2,) extent of the periodic cell of an L x L lattice: (L, L) square, (L, L sqrt(3)/2) triangular."""
    return np.array([size, size * (1.0 if lattice == "square" else math.sqrt(3.0) / 2.0)], float)


@functools.lru_cache(maxsize=16)
def _geometry(lattice, size):
    """i, j, image, positions, box of a periodic lattice (read-only arrays, cached)."""
    L = size
    x, y = np.meshgrid(np.arange(L), np.arange(L))
    x, y = x.ravel(), y.ravel()
    if lattice == "square":
        steps = [(np.ones_like(x), np.zeros_like(y)), (np.zeros_like(x), np.ones_like(y))]
        pos = np.column_stack([x + 0.5, y + 0.5])
    else:
        odd = y % 2
        # right neighbour; above: (x, y+1) and (x-1, y+1) from even rows, (x, y+1), (x+1, y+1) from odd rows
        steps = [(np.ones_like(x), np.zeros_like(y)), (np.zeros_like(x), np.ones_like(y)),
                 (2 * odd - 1, np.ones_like(y))]
        h = math.sqrt(3.0) / 2.0
        pos = np.column_stack([x + 0.5 * odd + 0.25, (y + 0.5) * h])
    box = cell_box(lattice, L)
    ii, jj, im = [], [], []
    for dx, dy in steps:
        xn, yn = x + dx, y + dy
        ii.append(y * L + x)
        jj.append((yn % L) * L + (xn % L))
        im.append(np.column_stack([xn // L, yn // L]))
    out = (np.concatenate(ii).astype(np.int64), np.concatenate(jj).astype(np.int64),
           np.concatenate(im).astype(np.int64), pos, box)
    for a in out:
        a.setflags(write=False)
    return out


def lattice_network(lattice: str, size: int, rng) -> ContactNetwork:
    """A periodic lattice with i.i.d. U(0,1) bond forces.

    Parameters
    ----------
    lattice : 'triangular' or 'square'
    size : L, sites per side (even and >= 2 for triangular, >= 2 for square; L >= 3 avoids
        double bonds)
    rng : numpy Generator or seed

    Returns
    -------
    ContactNetwork with image, positions, radii (1/2), box, periodic=True, source 'percolation'

    Examples
    --------
    >>> net = lattice_network("triangular", 8, rng=0)
    >>> net.n_nodes, net.n_contacts, bool(net.force.min() >= 0 and net.force.max() < 1)
    (64, 192, True)
    """
    _check.choice("lattice", lattice, LATTICES)
    L = _check.integer("size", size, minimum=2)
    if lattice == "triangular" and L % 2:
        raise InvalidInputError(f"size: expected an even L for the triangular lattice, got {L}")
    i, j, image, pos, box = _geometry(lattice, L)
    force = _rng(rng).random(i.shape[0])
    return ContactNetwork(
        n_nodes=L * L, i=i, j=j, force=force, image=image, positions=pos,
        radii=np.full(L * L, 0.5), box=box, periodic=True, source=f"percolation:{lattice}",
    )


def iid_forces(network: ContactNetwork, rng, distribution: str = "uniform") -> ContactNetwork:
    """The same network with i.i.d. forces: 'uniform' U(0,1) or 'exponential' (mean 1).

    Tangential forces and sliding flags are dropped (they belong to the replaced normal forces).
    """
    if not isinstance(network, ContactNetwork):
        raise InvalidInputError(f"network: expected a ContactNetwork, got {type(network).__name__}")
    _check.choice("distribution", distribution, DISTRIBUTIONS)
    g = _rng(rng)
    m = network.n_contacts
    force = g.random(m) if distribution == "uniform" else g.exponential(1.0, m)
    return _replace_forces(network, force, None, "iid")


def shuffled_forces(network: ContactNetwork, rng) -> ContactNetwork:
    """The same network with its forces randomly permuted among the bonds.

    P(F) is kept exactly, every spatial correlation is destroyed; a bond's tangential force and
    sliding flag move with its normal force.
    """
    if not isinstance(network, ContactNetwork):
        raise InvalidInputError(f"network: expected a ContactNetwork, got {type(network).__name__}")
    perm = _rng(rng).permutation(network.n_contacts)
    tang = None if network.tangential is None else network.tangential[perm]
    slide = None if network.sliding is None else network.sliding[perm]
    return _replace_forces(network, network.force[perm], tang, "shuffled", slide)


def _replace_forces(net, force, tangential, tag, sliding=None):
    return ContactNetwork(
        n_nodes=net.n_nodes, i=net.i, j=net.j, force=force, tangential=tangential, sliding=sliding, branch=net.branch,
        image=net.image, positions=net.positions, radii=net.radii, box=net.box, origin=net.origin,
        periodic=net.periodic, boundary=net.boundary, rattler=net.rattler, source=f"{net.source}+{tag}",
    )


def percolation_spec(lattice, sizes, samples, seed=0):
    """The ensemble job of percolation_table: per size L one set of `samples` one-lattice tasks.

    Task k of size L, 'percolation/<lattice>_L<L>/<k:06d>', is seeded by
    forcechains.tasks.task_seed(seed, task id), so mpi_jobs/ensemble.py with this spec gives the
    same samples and tables.
    """
    from ..spec import parse_spec

    return parse_spec({"seed": seed, "percolation": [{"lattice": lattice, "size": L, "samples": 1, "count": samples}
                                                     for L in sizes]})


def percolation_samples(lattice, size, samples, seed=0, f_grid=None, variant="sum_excl_largest_over_N", first=0):
    """m2 on a grid for `samples` independent lattices of one size (samples first ... first+samples-1).

    Returns (m2 (samples, k), n_bonds (samples,), f_span (samples,)). Sample s is task s of
    percolation_spec(lattice, [size], ..., seed), so any split of the samples over workers gives
    the same table.
    """
    from ..network import DEFAULT_F_GRID
    from ..tasks import COLUMNS, expand_tasks, task_rows

    f = DEFAULT_F_GRID if f_grid is None else _check.array("f_grid", f_grid, np.float64, (None,))
    n = _check.integer("samples", samples, minimum=1)
    first = _check.integer("first", first, minimum=0)
    _check.choice("variant", variant, tuple(COLUMNS))
    rows = [task_rows(task, f)[0] for task in expand_tasks(percolation_spec(lattice, [size], first + n, seed))[first:]]
    return (np.concatenate([r[COLUMNS[variant]] for r in rows]), np.concatenate([r["n_bonds"] for r in rows]),
            np.concatenate([r["f_span"] for r in rows]))


def percolation_table(lattice, sizes, samples, seed=0, f_grid=None, variant="sum_excl_largest_over_N", progress=None):
    """The M2Table of bond percolation on `lattice` at linear sizes `sizes` (N = bonds per size).

    The tables of the job percolation_spec(lattice, sizes, samples, seed) (forcechains.tasks.
    tables_of_spec): every sample its own unit; every size periodic with the aspect of its cell
    (square 1, triangular 2/sqrt(3)). progress : optional callable(size, done) per finished size.
    """
    from ..network import DEFAULT_F_GRID
    from ..tasks import tables_of_spec

    _check.choice("lattice", lattice, LATTICES)
    f = DEFAULT_F_GRID if f_grid is None else _check.array("f_grid", f_grid, np.float64, (None,))
    sizes = [_check.integer("sizes", L, minimum=2) for L in sizes]
    if not sizes or len(set(sizes)) != len(sizes):
        raise InvalidInputError(f"sizes: expected distinct lattice sizes, got {sizes}")
    samples = _check.integer("samples", samples, minimum=1)

    def done(task):
        if progress is not None and task.index == samples - 1:
            progress(task.params["size"], samples)

    tables = tables_of_spec(percolation_spec(lattice, sorted(sizes), samples, seed), f, variant, progress=done)
    return tables[f"percolation_{lattice}"]
