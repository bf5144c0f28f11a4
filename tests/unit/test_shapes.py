"""Every size of an m2 table records its shape and boundary: M2Table.aspect, .periodic, families()."""
import numpy as np
import pytest

from forcechains.errors import InvalidInputError
from forcechains.io import open_store
from forcechains.io.sweeps import read_table, read_tables_csv, write_table, write_tables_csv
from forcechains.network import ensemble_table, sweep, table_from_grids
from forcechains.records import M2Table, box_aspect, family_label
from forcechains.sources.percolation import lattice_network, percolation_table
from forcechains.subsystems import halve, level_shapes, sweep_levels_on_grid

F = np.linspace(0.0, 4.0, 41)


def _table(s, **kw):
    return M2Table(f=F[:3], sizes=np.arange(1.0, s + 1), m2=np.zeros((s, 3)), m2_err=np.zeros((s, 3)), **kw)


def _halving_table(net, levels):
    """A table of the halving levels of one network, as `forcechains sweep` builds it."""
    by_level = sweep_levels_on_grid(net, levels, F)
    aspect, periodic = level_shapes(net.box, net.periodic, levels)
    return table_from_grids([g.m2 for g in by_level], [g.n_bonds for g in by_level], F, aspect=aspect,
                            periodic=periodic)


def _true_shapes(net, levels, table):
    """{size index: (aspect, periodic)} from the boxes of the pieces halve() cuts."""
    out = {}
    for pieces in halve(net, levels):
        q = int(np.argmin(np.abs(table.sizes - np.mean([p.n_contacts for p in pieces]))))
        shapes = {(round(box_aspect(p.box), 12), p.periodic) for p in pieces}
        assert len(shapes) == 1
        out[q] = shapes.pop()
    return out


def test_families_of_a_five_level_halving_table():
    net = lattice_network("square", 16, 3)
    t = _halving_table(net, 5)
    # sizes increase: level 4 (16 open 1:1 pieces) first, the periodic full cell last
    assert [(key, q.tolist()) for key, q in t.families()] == [((1.0, False), [0, 2]), ((2.0, False), [1, 3]),
                                                              ((1.0, True), [4])]
    assert all(q.dtype == np.int64 for _, q in t.families())
    truth = _true_shapes(net, 5, t)
    assert [truth[q] for q in range(5)] == [(1.0, False), (2.0, False), (1.0, False), (2.0, False), (1.0, True)]
    np.testing.assert_array_equal(t.aspect, [truth[q][0] for q in range(5)])
    np.testing.assert_array_equal(t.periodic, [truth[q][1] for q in range(5)])
    assert [family_label(key) for key, _ in t.families()] == ["open 1:1", "open 2:1", "periodic 1:1"]


def test_level_shapes_are_the_piece_boxes_of_a_rectangular_cell():
    net = lattice_network("triangular", 16, 3)  # box (16, 8 sqrt(3))
    t = _halving_table(net, 4)
    truth = _true_shapes(net, 4, t)
    np.testing.assert_allclose(t.aspect, [truth[q][0] for q in range(4)], rtol=1e-12)
    assert t.periodic.tolist() == [truth[q][1] for q in range(4)] == [False, False, False, True]
    assert t.families()[-1][0] == (1.15, True)


def test_sweep_cli_records_the_level_shapes(tmp_path):
    from forcechains.cli import main
    from forcechains.packing import make_packing
    from forcechains.contacts import find_contacts
    from forcechains.io import write_packing
    from forcechains.io.sweeps import read_m2_tables

    packing = make_packing(200, 1e-2, 0.2, "hertz", 3, residual_tol=1e-6, pressure_tol=1e-4)
    with open_store(tmp_path / "p.h5", "a") as h:
        write_packing(h, "s", 0, packing)
    args = ["sweep", str(tmp_path / "p.h5"), "--levels", "5", "--grid", "0", "4", "41"]
    assert main(args + ["--out", str(tmp_path / "t.h5")]) == 0
    assert main(args + ["--out", str(tmp_path / "t.h5"), "--control", "shuffled"]) == 0
    assert main(args + ["--square-only", "--csv", str(tmp_path / "q.csv")]) == 0
    real, shuffled = read_m2_tables(tmp_path / "t.h5")
    truth = _true_shapes(find_contacts(packing), 5, real)
    for t in (real, shuffled):  # a control has the shapes of its network
        np.testing.assert_array_equal(t.aspect, [truth[q][0] for q in range(5)])
        np.testing.assert_array_equal(t.periodic, [truth[q][1] for q in range(5)])
        assert [key for key, _ in t.families()] == [(1.0, False), (2.0, False), (1.0, True)]
    (square,) = read_tables_csv(tmp_path / "q.csv")  # levels 4 and 2 only
    assert [(key, q.tolist()) for key, q in square.families()] == [((1.0, False), [0, 1])]


@pytest.mark.parametrize("lattice, aspect", [("triangular", 1.15), ("square", 1.0)])
def test_percolation_tables_are_one_periodic_family(lattice, aspect):
    t = percolation_table(lattice, [4, 8, 6], 2, seed=1, f_grid=F)
    assert [(key, q.tolist()) for key, q in t.families()] == [((aspect, True), [0, 1, 2])]
    assert t.aspect[0] == pytest.approx(16 / (16 * np.sqrt(3) / 2) if lattice == "triangular" else 1.0)


def test_snooker_and_qmodel_tables_are_open():
    from forcechains.sources.qmodel import qmodel_table
    from forcechains.sources.snooker import RACK_ASPECT, snooker_table

    plain, shuffled = snooker_table([5, 6], 2, 1, 2, 1, 0, f_grid=F, shuffle=True)
    for t in (plain, shuffled):
        assert [(key, q.tolist()) for key, q in t.families()] == [((RACK_ASPECT, False), [0, 1])]
    for aspect in (2.0, 0.5):  # height / width in layers; the key is long / short side
        t = qmodel_table([4, 6], 2, 0, aspect=aspect, f_grid=F)
        assert [(key, q.tolist()) for key, q in t.families()] == [((2.0, False), [0, 1])]


def test_job_tables_record_the_shapes(tmp_path):
    from forcechains.io.tasks import read_tables, record_job, write_task
    from forcechains.spec import parse_spec
    from forcechains.tasks import expand_tasks, run_task

    sets = dict(
        qmodel=[{"width": 4, "height": 8, "samples": 2, "count": 1}, {"width": 6, "height": 12, "samples": 2, "count": 1}],
        percolation=[{"size": 8, "samples": 2, "count": 1}, {"size": 10, "samples": 2, "count": 1}],
        snooker=[{"rows": 6, "samples": 2, "thin": 1, "burn_in": 2, "count": 1}],
        packings=[{"name": "p", "law": "hertz", "pressure": 1e-2, "n_particles": 64, "count": 1, "levels": 3}],
    )
    spec = parse_spec({"seed": 1, "grid": {"n_f": 41}, **sets})
    out = tmp_path / "job.h5"
    with open_store(out, "a") as f:
        record_job(f, spec.to_json(), spec.f_grid)
        for task in expand_tasks(spec):
            result = run_task(task)
            assert result.ok, result.error
            write_task(f, result)
    tables = read_tables(out)
    keys = {name: [(key, q.tolist()) for key, q in t.families()] for name, t in tables.items()}
    assert keys["qmodel_weightless_aspect2"] == [((2.0, False), [0, 1])]
    assert keys["percolation_triangular"] == [((1.15, True), [0, 1])]
    assert keys["snooker"] == [((1.0, False), [0])]
    if "packings" in sets:
        assert keys["p"] == [((1.0, False), [0]), ((2.0, False), [1]), ((1.0, True), [2])]


def test_table_from_grids_carries_the_shapes_through_the_size_sort():
    big, small = np.ones((2, F.shape[0])), np.zeros((3, F.shape[0]))
    t = table_from_grids([big, small], [[20, 20], [10, 10, 10]], F, aspect=[1.0, 2.0], periodic=[True, False])
    assert t.aspect.tolist() == [2.0, 1.0] and t.periodic.tolist() == [False, True]
    e = ensemble_table([[sweep(lattice_network("square", 8, 0))], [sweep(lattice_network("square", 4, 0))]], F,
                       aspect=[1.0, 2.0], periodic=[True, False])
    assert e.aspect.tolist() == [2.0, 1.0] and e.periodic.tolist() == [False, True]
    with pytest.raises(InvalidInputError, match=r"aspect: expected one value per size \(2\), got shape \(3,\)"):
        table_from_grids([big, small], [[20, 20], [10, 10, 10]], F, aspect=[1.0, 2.0, 1.0])


def test_families_without_shapes_and_labels():
    assert [(key, q.tolist()) for key, q in _table(3).families()] == [((None, None), [0, 1, 2])]
    assert [key for key, _ in _table(2, aspect=[1.0, 1.004]).families()] == [(1.0, None)]
    assert [key for key, _ in _table(2, periodic=[1, 0]).families()] == [(None, True), (None, False)]
    assert family_label((None, None)) == "unknown shape"
    assert family_label((1.15, True)) == "periodic 1.15:1"
    assert family_label((2.0, None)) == "2:1, boundary unknown"
    assert family_label((None, False)) == "open, aspect unknown"


@pytest.mark.parametrize("kwargs, message", [
    (dict(aspect=[1.0, 0.5]), r"^aspect: expected long side / short side >= 1, got 0.5$"),
    (dict(aspect=[1.0, np.inf]), r"^aspect: expected finite values"),
    (dict(aspect=[1.0]), r"^aspect: expected shape \(2\), got shape \(1,\)$"),
    (dict(periodic=[True, 2]), r"^periodic: expected True or False per size, got 2$"),
    (dict(periodic=["yes", "no"]), r"^periodic: expected True or False per size, got 'yes'$"),
    (dict(periodic=[True, False, True]), r"^periodic: expected shape \(2\), got shape \(3,\)$"),
])
def test_bad_shapes_refused(kwargs, message):
    with pytest.raises(InvalidInputError, match=message):
        _table(2, **kwargs)


def test_hdf5_round_trip_and_files_without_shapes(tmp_path):
    t = _halving_table(lattice_network("square", 8, 1), 3)
    bare = M2Table(f=t.f, sizes=t.sizes, m2=t.m2, m2_err=t.m2_err, set_name="bare")
    with open_store(tmp_path / "t.h5", "a") as h:
        write_table(h, t)
        write_table(h, bare)
    with open_store(tmp_path / "t.h5") as h:
        back, old = read_table(h, "default"), read_table(h, "bare")
        assert "aspect" not in h["tables/bare"] and "periodic" not in h["tables/bare"]  # the layout before shapes
    np.testing.assert_array_equal(back.aspect, t.aspect)
    assert back.periodic.dtype == np.bool_ and back.periodic.tolist() == t.periodic.tolist()
    np.testing.assert_array_equal(back.m2, t.m2)
    assert old.aspect is None and old.periodic is None


def test_csv_round_trip(tmp_path):
    t = _halving_table(lattice_network("square", 8, 1), 3)
    write_tables_csv(tmp_path / "t.csv", t)
    lines = (tmp_path / "t.csv").read_text().splitlines()
    assert lines[0] == "N,f,m2,m2_err,aspect,periodic" and lines[1].endswith(",1.0,0")
    (back,) = read_tables_csv(tmp_path / "t.csv")
    np.testing.assert_array_equal(back.aspect, t.aspect)
    np.testing.assert_array_equal(back.periodic, t.periodic)
    np.testing.assert_array_equal(back.m2, t.m2)
    p = tmp_path / "words.csv"
    p.write_text("N,f,m2,m2_err,aspect,periodic\n10,0,1,0,2,true\n10,1,0,0,2,TRUE\n20,0,1,0,1,False\n20,1,0,0,1,0\n")
    (words,) = read_tables_csv(p)
    assert words.aspect.tolist() == [2.0, 1.0] and words.periodic.tolist() == [True, False]


@pytest.mark.parametrize("rows, message", [
    ("10,0,1,0,2,1\n10,1,0,0,1,1\n", r"set 'bad': aspect: expected one value per size, got 1.0, 2.0 at N = 10$"),
    ("10,0,1,0,1,1\n10,1,0,0,1,0\n", r"set 'bad': periodic: expected one value per size, got False, True at N = 10$"),
    ("10,0,1,0,1,1\n10,1,0,0,,1\n", r"set 'bad': aspect: expected one value per size, got 1.0, empty at N = 10$"),
    ("10,0,1,0,1,1\n10,1,0,0,1,1\n20,0,1,0,,1\n20,1,0,0,,1\n",
     r"set 'bad': aspect: expected a value for every size, got none at N = 20$"),
    ("10,0,1,0,0.5,1\n", r"line 2: aspect: expected a finite number >= 1 \(long / short side\), got '0.5'$"),
    ("10,0,1,0,wide,1\n", r"line 2: aspect: expected a finite number >= 1 \(long / short side\), got 'wide'$"),
    ("10,0,1,0,1,yes\n", r"line 2: periodic: expected 0, 1, true or false, got 'yes'$"),
])
def test_csv_shape_errors(tmp_path, rows, message):
    p = tmp_path / "bad.csv"
    p.write_text("N,f,m2,m2_err,aspect,periodic\n" + rows)
    with pytest.raises(InvalidInputError, match=message):
        read_tables_csv(p)


def test_packing_sets_of_one_table_are_one_size_series(tmp_path):
    """Sets naming one `table` pool pieces of equal grain count and shape; units stay per packing."""
    from forcechains.io.tasks import read_tables, record_job, write_task
    from forcechains.spec import parse_spec
    from forcechains.tasks import expand_tasks, run_task

    common = {"law": "hertz", "pressure": 1e-2, "table": "series"}
    sets = [dict(common, n_particles=64, count=2, levels=1), dict(common, n_particles=256, count=2, levels=3)]
    spec = parse_spec({"seed": 3, "grid": {"n_f": 41}, "packings": sets})
    out = tmp_path / "job.h5"
    with open_store(out, "a") as f:
        record_job(f, spec.to_json(), spec.f_grid)
        results = [run_task(task) for task in expand_tasks(spec)]
        for result in results:
            assert result.ok, result.error
            write_task(f, result)
    (name, t), = read_tables(out).items()
    assert name == "series"
    # 64 periodic (n=64 sets), 64 open square (n=256 level 2), 128 open 2:1, 256 periodic
    assert sorted((key, len(q)) for key, q in t.families()) == [((1.0, False), 1), ((1.0, True), 2), ((2.0, False), 1)]
    counts = sorted(len(g) for g in t.groups)
    assert counts == [2, 2, 4, 8]  # 2 packings x (1, 1, 2, 4 pieces)
    units = [set(g.tolist()) for g in t.groups]
    assert len(set().union(*units)) == 4  # two packings per set, no unit shared between sets
    periodic = [q for q in range(len(t.sizes)) if t.periodic[q]]
    assert units[periodic[0]].isdisjoint(units[periodic[1]])


@pytest.mark.parametrize("change, message", [
    ({"pressure": 1e-3}, "packings[1].pressure: expected 0.01 as in packings[0], which shares table 'series'"),
    ({"n_particles": 64, "name": "b"}, "packings[1]: expected a size other than that of packings[0] in table 'series'"),
    ({"table": "a/b"}, "packings[1].table: expected a name without '/'"),
    ({"table": "other", "pressure": 1e-3}, None),
])
def test_series_sets_must_differ_only_in_size(change, message):
    from forcechains.spec import parse_spec

    common = {"law": "hertz", "pressure": 1e-2, "table": "series", "count": 1, "levels": 1}
    sets = [dict(common, n_particles=64), dict(common, **{"n_particles": 256, **change})]
    if message is None:  # another table: its own series
        assert len(parse_spec({"seed": 1, "packings": sets}).sets) == 2
        return
    with pytest.raises(InvalidInputError, match=message.replace("(", r"\(").replace("[", r"\[").replace("]", r"\]")):
        parse_spec({"seed": 1, "packings": sets})
