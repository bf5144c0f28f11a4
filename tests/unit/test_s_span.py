"""s_span, the largest cluster at the first spanning step: against a plain union-find, through
every halving level, and through job files and table files."""
import dataclasses

import h5py
import numpy as np
import pytest

from forcechains.errors import InvalidInputError
from forcechains.io.store import open_store
from forcechains.io.sweeps import read_table, write_table
from forcechains.io.tasks import read_tables, read_task, record_job, write_run, write_task
from forcechains.network import ensemble_table, sweep, sweep_on_grid, table_from_grids
from forcechains.records import ContactNetwork, M2Table
from forcechains.sources.percolation import lattice_network
from forcechains.spec import parse_spec
from forcechains.subsystems import halve, sweep_levels, sweep_levels_on_grid
from forcechains.tasks import expand_tasks, rows_from_levels, run_task


def brute_s_span(net):
    """(f_span, s_span) by adding bonds in order of decreasing force, one tie group at a time,
    with a plain union-find: wrapping from bond images (periodic) or side masks (open)."""
    wrap = net.periodic and net.image is not None
    if not wrap and (net.periodic or net.boundary is None) or net.n_contacts == 0:
        return float("nan"), float("nan")
    parent = list(range(net.n_nodes))
    offset = [(0, 0)] * net.n_nodes  # position of a grain's image relative to its parent
    size = [0] * net.n_nodes  # bonds per root
    sides = [int(net.boundary[x]) if not wrap else 0 for x in range(net.n_nodes)]

    def find(x):
        ox, oy = 0, 0
        while parent[x] != x:
            ox, oy = ox + offset[x][0], oy + offset[x][1]
            x = parent[x]
        return x, (ox, oy)

    order = sorted(range(net.n_contacts), key=lambda b: -net.force[b])
    t = 0
    spans = False
    while t < len(order):
        f = net.force[order[t]]
        while t < len(order) and net.force[order[t]] == f:
            b = order[t]
            t += 1
            (ra, oa), (rc, oc) = find(int(net.i[b])), find(int(net.j[b]))
            v = tuple(net.image[b]) if wrap else (0, 0)
            if ra == rc:
                size[ra] += 1
                if wrap and (oa[0] + v[0], oa[1] + v[1]) != oc:
                    spans = True
            else:
                parent[rc] = ra
                offset[rc] = (oa[0] + v[0] - oc[0], oa[1] + v[1] - oc[1])
                size[ra] += size[rc] + 1
                sides[ra] |= sides[rc]
            s = sides[ra]
            if not wrap and ((s & 3) == 3 or (s & 12) == 12):
                spans = True
        if spans:
            return float(f / net.force.mean()), float(max(size))
    return float("nan"), float("nan")


def _tied(net, values, seed):
    """The network with forces drawn from `values` distinct levels (many exact ties)."""
    rng = np.random.default_rng(seed)
    return dataclasses.replace(net, force=rng.integers(1, values + 1, net.n_contacts).astype(float))


def _same(a, b):
    np.testing.assert_array_equal(np.asarray(a, float), np.asarray(b, float))  # nan == nan here


@pytest.mark.parametrize("lattice", ["triangular", "square"])
def test_periodic_and_open_s_span_against_brute_force(lattice):
    seen_open = 0
    for seed in range(4):
        for net in (lattice_network(lattice, 16, rng=seed), _tied(lattice_network(lattice, 16, rng=seed), 5, seed)):
            f_span, s_span = brute_s_span(net)
            s = sweep(net)
            assert np.isfinite(s_span) and s.s_span == s_span and np.isclose(s.f_span, f_span, rtol=1e-12)
            _same(sweep_on_grid(net).s_span, [s_span])
            levels = halve(net, 3)
            for piece in levels[1] + levels[2]:  # open pieces, each swept alone
                f_span, s_span = brute_s_span(piece)
                seen_open += np.isfinite(s_span)
                _same([sweep(piece).s_span], [s_span])
                _same(sweep_on_grid(piece).s_span, [s_span])
    assert seen_open > 0


@pytest.mark.parametrize("levels", [3, 5])
def test_every_halving_level_matches_its_pieces_swept_alone(levels):
    for net in (lattice_network("triangular", 16, rng=3), _tied(lattice_network("triangular", 16, rng=4), 4, 4)):
        pieces = halve(net, levels)
        one_pass = sweep_levels(net, levels)
        grids = sweep_levels_on_grid(net, levels)
        for k in range(levels):
            alone = [sweep(p).s_span for p in pieces[k]]
            _same(alone, [brute_s_span(p)[1] for p in pieces[k]])
            _same([s.s_span for s in one_pass[k]], alone)
            _same(grids[k].s_span, alone)
        rows = rows_from_levels(net, levels, np.linspace(0, 4, 11))
        _same(rows["s_span"], [sweep(p).s_span for level in pieces for p in level])


def test_tied_step_is_counted_whole():
    """The spanning bond 1-2 and the bond 6-7 that makes 4-5-6-7 the largest cluster are one
    step (force 2): s_span is the state after both, 3 bonds, not the 2 of the spanning cluster."""
    boundary = np.array([1, 0, 2, 0, 0, 0, 0, 0, 0])
    net = ContactNetwork(9, np.array([1, 0, 4, 5, 6]), np.array([2, 1, 5, 6, 7]),
                         np.array([2.0, 3.0, 4.0, 4.0, 2.0]), boundary=boundary)
    assert brute_s_span(net)[1] == 3.0
    s = sweep(net)
    assert s.s_span == 3.0 and s.f_span == 2.0 / net.force.mean()
    assert sweep_on_grid(net).s_span.tolist() == [3.0]


def test_never_spanning_gives_nan():
    closed = lattice_network("square", 8, rng=0)
    no_info = dataclasses.replace(closed, periodic=False, image=None)  # no images, no sides
    chain = ContactNetwork(3, np.array([0, 1]), np.array([1, 2]), np.array([1.0, 2.0]), boundary=np.array([1, 0, 1]))
    empty = ContactNetwork(2, np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0), boundary=np.array([1, 2]))
    for net in (no_info, chain, empty):
        s = sweep(net)
        assert np.isnan(s.s_span) and np.isnan(s.f_span) and isinstance(s.s_span, float)
        assert np.isnan(sweep_on_grid(net).s_span).all()
    table = ensemble_table([[sweep(no_info)], [sweep(lattice_network("square", 6, rng=0))]], np.linspace(0, 4, 5))
    assert np.isfinite(table.s_span[0]).all() and np.isnan(table.s_span[1]).all()  # sizes by increasing N


def test_table_s_span_validated_and_optional():
    f = np.linspace(0, 4, 5)
    m2, nb = [np.zeros((2, 5))], [np.array([10, 10])]
    assert table_from_grids(m2, nb, f).s_span is None  # old callers: no s_span
    t = table_from_grids(m2, nb, f, s_span=[np.array([3.0, np.nan])])
    _same(t.s_span[0], [3.0, np.nan])
    with pytest.raises(InvalidInputError, match=r"s_span\[0\]"):
        table_from_grids(m2, nb, f, s_span=[np.array([3.0])])
    with pytest.raises(InvalidInputError, match="s_span: expected one array per size"):
        M2Table(f=f, sizes=np.array([10.0]), m2=np.zeros((1, 5)), m2_err=np.zeros((1, 5)), s_span=())


def _spec():
    return parse_spec({"seed": 3, "grid": {"n_f": 21},
                       "percolation": [{"lattice": "triangular", "size": L, "samples": 2, "count": 2} for L in (6, 8)]})


def test_job_file_round_trip_and_old_task_groups(tmp_path):
    spec = _spec()
    results = [run_task(t) for t in expand_tasks(spec)]
    assert all(r.ok for r in results)
    out = tmp_path / "job.h5"
    with open_store(out, "a") as f:
        record_job(f, spec.to_json(), spec.f_grid)
        write_run(f, {"status": "test"})
        for r in results:
            write_task(f, r)
        arrays, _ = read_task(f, results[0].task.task_id)
    _same(arrays["s_span"], results[0].arrays["s_span"])
    want = {L: np.concatenate([r.arrays["s_span"] for r in results if r.task.params["size"] == L]) for L in (6, 8)}
    table = read_tables(out)["percolation_triangular"]
    _same(table.s_span[0], want[6])
    _same(table.s_span[1], want[8])
    assert np.isfinite(table.s_span[1]).all()
    # task groups without s_span (older files) read as nan, next to new ones (a resumed job)
    with h5py.File(out, "a") as f:
        for r in results[:2]:
            del f[f"tasks/{r.task.task_id}/s_span"]
    table = read_tables(out)["percolation_triangular"]
    assert np.isnan(table.s_span[0]).all() and np.isfinite(table.s_span[1]).all()
    with open_store(out, "a") as f:
        write_task(f, results[0])  # a rerun of one task writes s_span again
    assert np.isfinite(read_tables(out)["percolation_triangular"].s_span[0][:2]).all()


@pytest.mark.parametrize("dtype", [None, np.float32])
def test_table_file_round_trip_and_old_tables(tmp_path, dtype):
    f = np.linspace(0, 4, 5)
    table = ensemble_table([[sweep(lattice_network("triangular", L, rng=s)) for s in range(3)] for L in (4, 6)], f,
                           set_name="t")
    assert all(np.isfinite(a).all() for a in table.s_span)
    out = tmp_path / "t.h5"
    with open_store(out, "a") as h:
        write_table(h, table, dtype=dtype)
    with open_store(out) as h:
        back = read_table(h, "t")
    for a, b in zip(back.s_span, table.s_span):
        assert a.dtype == np.float64
        _same(a, b)  # bond counts are exact in float32 too
    with h5py.File(out, "a") as h:
        for q in range(2):
            del h[f"tables/t/s_span_{q:03d}"]
    with open_store(out) as h:
        old = read_table(h, "t")
    assert old.s_span is None and old.f_span is not None
