"""The minimiser's recovery from a caged rattler (fire.py, docs/packing.md "Caged rattlers").

A grain with fewer than 3 contacts is a rattler and Newton leaves it out; if the load-bearing
grains around it close in while Newton converges, it ends up squeezed in a cage smaller than
itself, cannot be moved out of contact on its own, and keeps pushing its neighbours. Newton must
then not claim the float64 floor; FIRE goes on until the contacts settle.
"""
import math

import numpy as np
import pytest

from forcechains.contacts import packing_stats
from forcechains.packing import fire, make_packing
from forcechains.packing.potentials import LAW_CODES, pressure_2d
from forcechains.records import Packing


def _check(p, residual_tol=1e-10, pressure_tol=1e-8):
    st = packing_stats(p)
    assert st["residual"] <= residual_tol
    assert abs(st["pressure_error"]) <= pressure_tol
    return st


def _figures(n, pressure):
    return LAW_CODES["hertz"], pressure_2d(pressure, "hertz"), math.sqrt(2.0 * n)


def _caged_state(n=200, pressure=1e-3, seeds=range(10), overlap=1e-6):
    """A converged packing with one rattler re-placed, and resized, exactly between two
    load-bearing grains on opposite sides of it, overlapping each by `overlap` and nothing
    else: still a rattler (2 contacts) but one that cannot be moved out of contact alone."""
    code, target, c = _figures(n, pressure)
    for seed in seeds:
        p = make_packing(n, pressure, 0.2, "hertz", seed)
        x, radii, box = p.positions.copy(), p.radii.copy(), p.box_length
        st = fire._backbone(x.copy(), radii, box, code, target, c, 0.3)
        for r in np.flatnonzero(st["rattler"]):
            near = []
            for q in np.flatnonzero((st["pi"] == r) | (st["pj"] == r)):
                other, sign = (st["pj"][q], 1.0) if st["pi"][q] == r else (st["pi"][q], -1.0)
                if not st["rattler"][other]:
                    near.append((other, sign * st["normal"][q] * st["length"][q]))
            for u, (a, va) in enumerate(near):
                for b, vb in near[u + 1:]:
                    span = np.linalg.norm(vb - va)
                    room = span - radii[a] - radii[b]
                    if not 0.5 < room < 2.0 * radii[r]:
                        continue
                    x2, r2 = x.copy(), radii.copy()
                    x2[r] = (x[r] + va + (radii[a] + 0.5 * room) / span * (vb - va)) % box
                    r2[r] = 0.5 * room + overlap
                    st2 = fire._backbone(x2.copy(), r2, box, code, target, c, 0.3)
                    touching = (st2["force"] > 0.0) & ((st2["pi"] == r) | (st2["pj"] == r))
                    if touching.sum() == 2 and np.array_equal(st2["rattler"], st["rattler"]):
                        return x2, r2, box, p.params
    raise AssertionError("no rattler could be caged in the packings tried")


def test_newton_does_not_claim_the_floor_with_a_caged_rattler():
    n, pressure = 200, 1e-3
    x, radii, box, _ = _caged_state(n, pressure)
    code, target, c = _figures(n, pressure)
    box_out, its, success, at_floor, caged = fire._newton_polish(x.copy(), radii, box, code, target, c, 0.3,
                                                                 1e-10, 1e-8)
    assert (success, at_floor, caged) == (False, False, True)
    # the figure it is judged by counts the rattler's contacts, as packing_stats does
    st = fire._backbone(x.copy(), radii, box, code, target, c, 0.3)
    stats = packing_stats(Packing(x, radii, box, "hertz", {}, {}))
    assert fire._residual_all_contacts(st, n) == pytest.approx(stats["residual"], rel=1e-9)
    assert stats["residual"] > 1e-8 and st["residual"] < 1e-10


def test_fire_resumes_from_a_caged_rattler_and_meets_the_tolerances():
    n, pressure = 200, 1e-3
    x, radii, box, params = _caged_state(n, pressure)
    x_out, box_out, info = fire.minimize_enthalpy(x, radii, box, "hertz", pressure)
    assert info["rattler_restarts"] == 1
    _check(Packing(x_out, radii, box_out, "hertz", params, info))


def test_a_packing_that_was_lost_to_a_caged_rattler_converges():
    # N = 500, p = 1e-4, seed 205: Newton's first polish leaves grain 12 squeezed by grains 34 and
    # 35 against 13 (residual 1.4e-3 from its contacts); this failed with ConvergenceError after
    # 8000 FIRE steps before FIRE was resumed from there
    p = make_packing(500, 1e-4, 0.2, "hertz", 205)
    st = _check(p)
    assert st["n_rattler_bonds"] == 0
    assert p.info["rattler_restarts"] >= 1, "this platform's trajectory does not meet the caged rattler"
    assert p.info["newton_converged"]


def test_a_normal_packing_takes_no_restart():
    # the resumed path only opens on a caged rattler: every other packing is the one the
    # minimiser made before (checked bit for bit on 10 seeds at N = 10000, docs/packing.md)
    for seed in (1, 2):
        p = make_packing(300, 1e-3, 0.2, "hertz", seed)
        _check(p)
        assert p.info["rattler_restarts"] == 0
        assert p.info["newton_attempts"] == 1 and p.info["newton_converged"]
        code, target, c = _figures(300, 1e-3)
        out = fire._newton_polish(p.positions.copy(), p.radii, p.box_length, code, target, c, 0.3, 1e-10, 1e-8)
        assert out[4] is False


@pytest.mark.slow
@pytest.mark.parametrize("set_name, index", [("hertz_p1e-04_d0.20_n10000", 27), ("hertz_p1e-03_d0.20_n10000", 5)])
def test_paper_tasks_lost_to_a_caged_rattler_converge(set_name, index):
    # mpi_jobs/paper.toml tasks that raised ConvergenceError (residual 1.8e-5 and 1.8e-7 from a
    # caged rattler's contacts after Newton claimed the float64 floor)
    from pathlib import Path

    from forcechains.spec import load_spec
    from forcechains.tasks import expand_tasks

    spec = load_spec(Path(__file__).resolve().parents[2] / "mpi_jobs" / "paper.toml")
    [task] = [t for t in expand_tasks(spec) if t.set_name == set_name and t.index == index]
    q = task.params
    p = make_packing(q["n_particles"], q["pressure"], q["polydispersity"], q["law"], task.seed)
    st = _check(p)
    assert st["n_rattler_bonds"] == 0
    assert p.info["rattler_restarts"] >= 1
