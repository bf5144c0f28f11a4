"""Subsystems by recursive halving: the five sizes of the paper from one periodic cell.

Units: lengths in the network's own units (mean radius R for packings, lattice spacings for
lattices); forces untouched (each piece is later scaled by its own mean force).

Rules (docs/science.md, Paper study):
- level 0 is the full periodic cell; level k has 2^k open pieces: cut along x, then each half
  along y, and so on (nx = 2^ceil(k/2) columns, ny = 2^floor(k/2) rows; piece id = row * nx +
  column, row 0 at the bottom). Every piece is kept; each is its own sample.
- A grain belongs to the piece holding its centre (positions wrapped into the cell). A bond
  belongs to a piece when both grains do and the bond does not cross the periodic boundary: its
  minimum-image branch (from network.image, else network.branch, else the positions) must not
  leave the cell, so a contact between x = 0.1 and x = L - 0.1 is in no piece.
- Boundary flags of a piece: a grain whose centre is within one mean diameter 2R of a side of
  its piece touches that side (bits 1 left, 2 right, 4 bottom, 8 top). 2R = 2 mean(radii); without
  radii, the mean bond length. Spanning pieces connect left-right or bottom-top.
"""
from __future__ import annotations

import numpy as np

from . import _check
from ._network_kernels import _wrap_kernel
from .errors import InvalidInputError
from .records import ContactNetwork, box_aspect


def _layout(network):
    """Wrapped local positions (n, 2), box (2,), crossing flag per bond (m,), mean diameter."""
    if network.positions is None or network.box is None:
        raise InvalidInputError("network: expected positions and box for subsystems, got a network without them")
    box = np.asarray(network.box, float)
    if np.any(box <= 0):
        raise InvalidInputError(f"box: expected positive side lengths, got {box.tolist()}")
    origin = np.zeros(2) if network.origin is None else np.asarray(network.origin, float)
    u = _wrap_kernel(network.positions, origin, box)  # np.mod, and mod rounded up to box -> 0
    i, j = network.i, network.j
    if not network.periodic:
        cut = np.zeros(network.n_contacts, bool)
    elif network.image is not None:
        cut = (network.image[:, 0] != 0) | (network.image[:, 1] != 0)
    elif network.branch is not None:
        cut = np.any(np.rint((u[i] + network.branch - u[j]) / box) != 0, axis=1)
    else:
        d = u[j] - u[i]
        cut = np.any(np.abs(d) > 0.5 * box, axis=1)
    if network.radii is not None and network.n_nodes:
        diameter = 2.0 * float(network.radii.mean())
    elif network.n_contacts:
        if network.branch is not None:
            diameter = float(np.hypot(*network.branch.T).mean())
        else:
            d = u[j] - u[i]
            d -= box * np.rint(d / box)
            diameter = float(np.hypot(*d.T).mean())
    else:
        diameter = 0.0
    return u, box, origin, cut, diameter


def _level(u, box, k, diameter):
    """Grain piece ids (int32), side masks (int64), piece shape and count at level k >= 1."""
    nx, ny = 2 ** ((k + 1) // 2), 2 ** (k // 2)
    w = box / np.array([nx, ny])
    cell = np.minimum(np.floor(u / w).astype(np.int64), [nx - 1, ny - 1])
    piece = (cell[:, 1] * nx + cell[:, 0]).astype(np.int32)
    local = u - cell * w
    boundary = ((local[:, 0] < diameter) * 1 + (local[:, 0] > w[0] - diameter) * 2
                + (local[:, 1] < diameter) * 4 + (local[:, 1] > w[1] - diameter) * 8).astype(np.int64)
    return piece, boundary, cell, w, local, nx, ny


def _check_levels(network, levels):
    if not isinstance(network, ContactNetwork):
        raise InvalidInputError(f"network: expected a ContactNetwork, got {type(network).__name__}")
    return _check.integer("levels", levels, minimum=1, maximum=12)


def halve(network: ContactNetwork, levels: int = 5) -> list[list[ContactNetwork]]:
    """The network and its pieces at `levels` sizes (level 0 full cell, level k 2^k pieces).

    Returns
    -------
    list (levels) of lists of ContactNetwork: level 0 is [network]; pieces carry local
    positions, radii, origin, box, boundary flags, periodic=False, and their bonds in the
    original order.
    """
    levels = _check_levels(network, levels)
    u, box, origin, cut, diameter = _layout(network)
    out = [[network]]
    for k in range(1, levels):
        piece, boundary, cell, w, local, nx, ny = _level(u, box, k, diameter)
        bond_piece = np.where((piece[network.i] == piece[network.j]) & ~cut, piece[network.i], -1)
        pieces = []
        for p in range(nx * ny):
            nodes = np.flatnonzero(piece == p)
            new_index = np.full(network.n_nodes, -1, np.int64)
            new_index[nodes] = np.arange(nodes.shape[0])
            bonds = np.flatnonzero(bond_piece == p)
            sub = lambda a: None if a is None else a[bonds]  # noqa: E731
            node = lambda a: None if a is None else a[nodes]  # noqa: E731
            corner = np.array([p % nx, p // nx]) * w
            pieces.append(ContactNetwork(
                n_nodes=nodes.shape[0], i=new_index[network.i[bonds]], j=new_index[network.j[bonds]],
                force=network.force[bonds], tangential=sub(network.tangential), branch=sub(network.branch),
                image=None, positions=local[nodes], radii=node(network.radii), box=w, origin=origin + corner,
                periodic=False, boundary=boundary[nodes], rattler=node(network.rattler), source=network.source,
            ))
        out.append(pieces)
    return out


def level_shapes(box, periodic: bool, levels: int):
    """Aspect (long / short side) and periodic flag of the samples of every level of halve().

    box : (lx, ly) of the full cell; periodic : whether the full cell (level 0) is. Level k >= 1
    pieces are open and of size box / (2^ceil(k/2), 2^floor(k/2)): a square cell gives 1:1, 2:1,
    1:1, 2:1, ... Returns ((levels,) float64, (levels,) bool), as M2Table.aspect / .periodic.
    """
    levels = _check.integer("levels", levels, minimum=1, maximum=12)
    box = _check.array("box", box, np.float64, (2,))
    split = [np.array([2 ** ((k + 1) // 2), 2 ** (k // 2)]) for k in range(levels)]
    aspect = np.array([box_aspect(box / n) for n in split])
    return aspect, np.array([bool(periodic)] + [False] * (levels - 1))


def _level_arrays(network, levels):
    """Finest piece of every grain, packed side masks (4 bits per level; level 0: the network's
    own when it is open), finest level of every bond, and the span mode of level 0."""
    from ._network_kernels import SPAN_OPEN, _prepare_kernel
    from .network import _one_level, _span_mode

    if levels == 1:
        return _one_level(network)
    mode0 = _span_mode(network)
    if network.positions is None or network.box is None:
        raise InvalidInputError("network: expected positions and box for subsystems, got a network without them")
    box = np.asarray(network.box, float)
    if network.periodic and network.image is not None and network.radii is not None and np.all(box > 0):
        # the common case, without the general layout: cut bonds are those with an image
        origin = np.zeros(2) if network.origin is None else np.asarray(network.origin, float)
        diameter = 2.0 * float(network.radii.mean()) if network.n_nodes else 0.0
        image, cut = network.image, np.zeros(0, np.bool_)
    else:
        _, box, origin, cut, diameter = _layout(network)
        image = np.zeros((0, 2), np.int64)
    hid, masks, depth = _prepare_kernel(network.positions, origin, box, diameter, levels, network.i, network.j,
                                        image, cut)
    if mode0 == SPAN_OPEN:
        masks |= network.boundary & 15
    return hid, masks, depth, mode0


def sweep_levels(network: ContactNetwork, levels: int = 5, *, variant: str = "sum_excl_largest_over_N",
                 force: str = "normal"):
    """[[sweep(piece) for piece in level] for level in halve(network, levels)], after one sort.

    A grain is in exactly one piece per level and pieces nest, so one pass over the network's
    bonds in force order sweeps every piece of every level at once. The result is bit-identical
    to sweeping each piece of halve() on its own.
    """
    from .network import VARIANTS, _force_order, _force_values, _run_levels, _sweeps_from

    levels = _check_levels(network, levels)
    _check.choice("variant", variant, VARIANTS)
    forces = _force_values(network, force)
    hid, masks, depth, mode0 = _level_arrays(network, levels)
    out = _run_levels(network, forces, _force_order(forces), hid, masks, depth, levels, mode0)
    return _sweeps_from(out, [2 ** k for k in range(levels)], variant)


def sweep_levels_on_grid(network: ContactNetwork, levels: int = 5, f_grid=None, *,
                         variant: str = "sum_excl_largest_over_N", force: str = "normal"):
    """m2 of every piece of every level on a common grid: what ensemble tables need, fast.

    Returns a list (levels) of network.GridSweep, one row per piece in halve() order; row p of
    level k equals m2_on_grid(sweep_levels(network, levels)[k][p], f_grid) bit for bit, but
    no per-step arrays are written. f_grid : (k,) non-decreasing, in units of each piece's own
    <F>; default network.DEFAULT_F_GRID.
    """
    from .network import VARIANTS, _force_order, _force_values, _grid_arg, _grids_from, _run_levels

    levels = _check_levels(network, levels)
    _check.choice("variant", variant, VARIANTS)
    grid = _grid_arg(f_grid)
    forces = _force_values(network, force)
    hid, masks, depth, mode0 = _level_arrays(network, levels)
    out = _run_levels(network, forces, _force_order(forces), hid, masks, depth, levels, mode0, grid=grid)
    return _grids_from(out, [2 ** k for k in range(levels)], grid, variant)
