"""The scalar q-model (Coppersmith et al., PRE 53, 4673 (1996)) as a force source (docs/science.md, q-model).

Sites sit in layers l = 0, 1, ... of `width` sites on a triangular lattice, periodic laterally:
site (l, k) passes the fraction q of its load to (l+1, k-1) and 1-q to (l+1, k), with q ~ U(0, 1)
i.i.d. per site. The top layer carries a uniform load 1 per site. Variants **[choice]**:
'weightless' (default; the load per layer is conserved, mean site load 1) and 'weighted' (every
grain adds its weight 1, the "+1" of the original model, so loads grow with depth). The force of
a bond is the load passed along it. The top `transient` layers (default: as many as `width`) are
discarded so the sample starts from the model's own correlated state, not the uniform load; the
kept part has `height` layers of bonds, N = 2 * width * height.

Units: forces in units of the top load per site; lengths in the lattice spacing, layer spacing
sqrt(3)/2, x wrapped into [0, width), y = 0 at the top of the kept part and decreasing downwards.
Only vertical balance holds (the model's point: it is not a vector force network).
Boundary bits (for top-bottom spanning): 8 top layer, 4 bottom layer.
"""
from __future__ import annotations

from dataclasses import replace

import numpy as np

from .. import _check
from .._numba import njit
from ..errors import InvalidInputError
from ..records import ContactNetwork, box_aspect

VARIANTS = ("weightless", "weighted")


@njit
def _qmodel_kernel(q, weight, top):
    """Loads (layers+1, width) and bond forces (layers, width, 2) for fractions q (layers, width).

    Bond (l, k, 0) goes to (l+1, k-1) with q w, bond (l, k, 1) to (l+1, k) with (1-q) w.
    """
    n_layers, width = q.shape
    load = np.empty((n_layers + 1, width))
    force = np.empty((n_layers, width, 2))
    load[0, :] = top
    for l in range(n_layers):
        for k in range(width):
            load[l + 1, k] = weight
        for k in range(width):
            w = load[l, k]
            left = q[l, k] * w
            right = w - left
            force[l, k, 0] = left
            force[l, k, 1] = right
            load[l + 1, (k - 1) % width] += left
            load[l + 1, k] += right
    return load, force


def qmodel_loads(width, n_layers, rng, variant="weightless"):
    """Site loads (n_layers+1, width) and bond forces (n_layers, width, 2) of one realisation."""
    width = _check.integer("width", width, minimum=2)
    n_layers = _check.integer("n_layers", n_layers, minimum=1)
    _check.choice("variant", variant, VARIANTS)
    rng = np.random.default_rng(rng)
    q = rng.random((n_layers, width))
    return _qmodel_kernel(q, 1.0 if variant == "weighted" else 0.0, 1.0)


def _lattice(width, height):
    """Bond end points and site positions of `height` bond layers (height+1 site layers)."""
    k = np.arange(width)
    l = np.arange(height)
    site = lambda ll, kk: ll * width + kk % width  # noqa: E731
    src = site(l[:, None], k[None, :])
    i = np.stack([src, src], axis=-1).reshape(-1)
    j = np.stack([site(l[:, None] + 1, k[None, :] - 1), site(l[:, None] + 1, k[None, :])], axis=-1).reshape(-1)
    ls, ks = np.divmod(np.arange((height + 1) * width), width)
    pos = np.column_stack([(ks + 0.5 * ls) % width, -0.5 * np.sqrt(3.0) * ls])
    boundary = np.where(ls == 0, 8, 0) | np.where(ls == height, 4, 0)
    return i, j, pos, boundary.astype(np.int64)


def run_qmodel(width, height, n_samples, seed, variant="weightless", transient=None) -> list[ContactNetwork]:
    """`n_samples` independent q-model networks of `width` x `height` bond layers.

    The plain, deterministic task entry point: all randomness from `seed` (int or SeedSequence).
    transient : top layers computed and discarded (default `width`); their loads feed the kept
    part. Returns ContactNetworks (source 'qmodel', open, laterally periodic bonds, boundary bits
    8 top / 4 bottom, branch vectors to the nearest lateral image).
    """
    width = _check.integer("width", width, minimum=2)
    height = _check.integer("height", height, minimum=1)
    n_samples = _check.integer("n_samples", n_samples, minimum=0)
    _check.choice("variant", variant, VARIANTS)
    transient = width if transient is None else _check.integer("transient", transient, minimum=0)
    rng = np.random.default_rng(seed)
    i, j, pos, boundary = _lattice(width, height)
    branch = pos[j] - pos[i]
    branch[:, 0] -= width * np.round(branch[:, 0] / width)
    box = np.array([float(width), 0.5 * np.sqrt(3.0) * height])
    origin = np.array([0.0, -box[1]])
    out = []
    for _ in range(n_samples):
        _, force = qmodel_loads(width, transient + height, rng, variant)
        out.append(
            ContactNetwork(
                n_nodes=(height + 1) * width,
                i=i,
                j=j,
                force=force[transient:].reshape(-1),
                branch=branch,
                positions=pos,
                box=box,
                origin=origin,
                periodic=False,
                boundary=boundary,
                source="qmodel",
            )
        )
    return out


def qmodel_spec(widths, n_samples, seed, aspect=1.0, variant="weightless"):
    """The ensemble job of qmodel_table: per width W one set of `n_samples` one-network tasks of
    height H = round(aspect W). Task k, 'qmodel/qmodel_<variant>_w<W>_h<H>/<k:06d>', is seeded by
    forcechains.tasks.task_seed(seed, task id), so mpi_jobs/ensemble.py gives the same samples."""
    from ..spec import parse_spec

    return parse_spec({"seed": seed, "qmodel": [{"width": w, "height": _height(w, aspect), "samples": 1, "variant": variant,
                                                 "count": n_samples} for w in widths]})


def _height(width, aspect):
    h = int(round(aspect * width))
    if h < 2:
        raise InvalidInputError(f"aspect: expected at least 2 layers at every width, got {h} for width {width} (aspect {aspect:g})")
    return h


def qmodel_table(widths, n_samples, seed, aspect=1.0, variant="weightless", transient=None, f_grid=None,
                 sweep_variant="sum_excl_largest_over_N", progress=None):
    """m2(f, N) table of the q-model over `widths` (height = round(aspect * width)), streamed.

    The tasks of qmodel_spec(widths, n_samples, seed, aspect, variant), every sample its own
    unit (forcechains.tasks.tables_of_spec); `transient` other than the default (width) has no
    spec key, so only then has the table no job equivalent. The set name records the variant and
    the aspect ratio; every size is open (periodic False: lateral wrap, open top and bottom) with
    M2Table.aspect max(aspect, 1/aspect).
    """
    from ..network import DEFAULT_F_GRID
    from ..tasks import tables_of_spec

    grid = DEFAULT_F_GRID if f_grid is None else _check.array("f_grid", f_grid, np.float64, (None,))
    n_samples = _check.integer("n_samples", n_samples, minimum=1)
    seed = _check.integer("seed", seed, minimum=0)
    aspect = _check.real("aspect", aspect, 0.0, low_open=True)
    _check.choice("variant", variant, VARIANTS)
    widths = [_check.integer("width", w, minimum=2) for w in widths]
    if len(set(widths)) != len(widths):
        raise InvalidInputError(f"widths: expected distinct widths, got {widths}")
    if transient is not None:
        transient = _check.integer("transient", transient, minimum=0)

    def done(task):
        if progress is not None and task.index == n_samples - 1:
            progress(task.params["width"], n_samples)

    name = f"qmodel_{variant}_aspect{aspect:g}"
    (table,) = tables_of_spec(qmodel_spec(widths, n_samples, seed, aspect, variant), grid, sweep_variant, name=name,
                              extra=None if transient is None else {"transient": transient}, progress=done).values()
    # the nominal aspect: rounded heights are one family, as the set name says
    return replace(table, aspect=np.full(len(widths), box_aspect((1.0, aspect))))
