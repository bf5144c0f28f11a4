"""make_packing: convergence to the stated tolerances, hard cases, determinism, bad input.

Every figure checked here is recomputed by contacts.packing_stats (numpy, independent of the
minimiser's kernels) from the stored positions alone.
"""
import numpy as np
import pytest

from forcechains.contacts import packing_stats
from forcechains.errors import ConvergenceError, InvalidInputError
from forcechains.packing import make_packing
from forcechains.records import Packing


def _assert_converged(p, residual_tol=1e-10, pressure_tol=1e-8):
    assert np.all(np.isfinite(p.positions)) and np.isfinite(p.box_length)
    assert np.all((p.positions >= 0) & (p.positions < p.box_length))
    st = packing_stats(p)
    # the minimiser's test covers every grain; the recomputed figures may differ from its own
    # only by summation order (1e-16 relative), far below the tolerances
    assert st["residual"] <= residual_tol
    assert abs(st["pressure_error"]) <= pressure_tol
    assert st["n_rattler_bonds"] == 0  # rattlers were moved out of their last overlaps
    assert p.info["residual"] == st["residual"]
    return st


@pytest.mark.parametrize("law", ["hertz", "harmonic"])
def test_converges_with_recorded_parameters(law):
    p = make_packing(200, 1e-3, 0.2, law, seed=5)
    st = _assert_converged(p)
    assert p.law == law
    for key, value in {"n_particles": 200, "pressure": 1e-3, "polydispersity": 0.2, "law": law, "seed": 5,
                       "residual_tol": 1e-10, "pressure_tol": 1e-8}.items():
        assert p.params[key] == value
    for key in ("iterations", "residual", "pressure", "pressure_error", "wall_s", "n_rattlers", "z"):
        assert key in p.info
    # a jammed frictionless packing has more than the isostatic 4 contacts per load-bearing grain
    assert st["z_no_rattlers"] > 4.0
    assert 0.8 < st["area_fraction"] < 0.95
    radii = np.sort(p.radii)
    assert radii[0] >= 0.8 and radii[-1] <= 1.2


def test_same_seed_same_bits_other_seed_other_packing():
    a = make_packing(150, 1e-3, seed=11)
    b = make_packing(150, 1e-3, seed=11)
    c = make_packing(150, 1e-3, seed=12)
    assert a.positions.tobytes() == b.positions.tobytes()
    assert a.radii.tobytes() == b.radii.tobytes()
    assert a.box_length == b.box_length
    assert not np.array_equal(a.radii, c.radii)


@pytest.mark.parametrize(
    "n, pressure, d, law",
    [
        (2, 1e-3, 0.2, "hertz"),  # a grain touches several images of the other
        (3, 1e-3, 0.2, "hertz"),
        (3, 0.3, 0.2, "harmonic"),
        (150, 1e-6, 0.2, "hertz"),  # near jamming: overlaps ~1e-4, soft modes
        (150, 0.3, 0.2, "hertz"),  # huge overlaps, many neighbours
        (144, 1e-3, 0.0, "hertz"),  # monodisperse: crystallites, many exactly tied forces
    ],
)
def test_hard_cases_converge_or_fail_cleanly(n, pressure, d, law):
    try:
        p = make_packing(n, pressure, d, law, seed=1, max_steps=200_000)
    except ConvergenceError as exc:
        assert exc.state is None or np.all(np.isfinite(exc.state.positions))
        pytest.fail(f"did not converge: {exc}")
    _assert_converged(p)


def test_heavily_overlapping_start():
    # random centres at area fraction 0.95: almost every grain overlaps several others
    p = make_packing(150, 1e-3, seed=2, initial_area_fraction=0.95)
    _assert_converged(p)


def test_budget_exhausted_raises_with_the_state_reached():
    with pytest.raises(ConvergenceError, match="residual") as info:
        make_packing(100, 1e-3, seed=0, max_steps=50)
    state = info.value.state
    assert isinstance(state, Packing)
    assert np.all(np.isfinite(state.positions))
    assert state.info["iterations"] == 50 and state.info["converged"] is False


def test_looser_tolerances_are_honoured():
    p = make_packing(150, 1e-3, seed=3, residual_tol=1e-4, pressure_tol=1e-3)
    _assert_converged(p, 1e-4, 1e-3)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"n_particles": 1}, "n_particles"),
        ({"n_particles": 2.5}, "n_particles"),
        ({"pressure": 0.0}, "pressure"),
        ({"pressure": -1e-3}, "pressure"),
        ({"pressure": float("inf")}, "pressure"),
        ({"pressure": float("nan")}, "pressure"),
        ({"polydispersity": 1.0}, "polydispersity"),
        ({"polydispersity": -0.1}, "polydispersity"),
        ({"law": "lennard-jones"}, "law"),
        ({"seed": -1}, "seed"),
        ({"residual_tol": 0.0}, "residual_tol"),
        ({"max_steps": 0}, "max_steps"),
        ({"initial_area_fraction": 1.2}, "initial_area_fraction"),
        ({"start": "hexagonal"}, "start"),
        ({"n_particles": 10, "start": "lattice"}, "N = k\\^2"),
        ({"n_particles": 16, "law": "hertz-mindlin", "start": "lattice"}, "start"),
    ],
)
def test_bad_input(kwargs, match):
    args = {"n_particles": 10, "pressure": 1e-3} | kwargs
    with pytest.raises(InvalidInputError, match=match):
        make_packing(**args)


def test_frictional_law_is_dispatched(monkeypatch):
    import functools

    from forcechains.packing import dem

    # the DEM module's own validation answers (not a fallback message of make_packing)
    with pytest.raises(InvalidInputError, match=r"^n_particles: expected an integer >= 16, got 4$"):
        make_packing(4, 1e-3, law="hertz-mindlin")
    # and the call reaches dem.make_frictional_packing with the checked arguments, without a DEM run
    calls = []

    @functools.wraps(dem.make_frictional_packing)  # the same signature, which _frictional inspects
    def spy(*args, **kwargs):
        calls.append((args, kwargs))
        return "the DEM packing"

    monkeypatch.setattr(dem, "make_frictional_packing", spy)
    assert make_packing(64, 1e-3, 0.1, "hertz-mindlin", 7, friction=0.3) == "the DEM packing"
    [(args, kwargs)] = calls
    assert args == (64, 1e-3, 0.1, 7) and kwargs["friction"] == 0.3


def test_bit_identical_in_a_fresh_process():
    import subprocess
    import sys

    code = ("from forcechains.packing import make_packing; p = make_packing(120, 1e-3, seed=9); "
            "import sys; sys.stdout.write((p.positions.tobytes() + p.radii.tobytes()).hex())")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    p = make_packing(120, 1e-3, seed=9)
    assert out == (p.positions.tobytes() + p.radii.tobytes()).hex()


def _density_power(positions, box, modes=((1, 0), (0, 1), (1, 1), (1, -1), (2, 0), (0, 2))):
    """|sum_p exp(i k.x_p)|^2 / N at the cell's smallest wavevectors (1 on average for a Poisson start)."""
    k = 2 * np.pi * np.array(modes, dtype=float) / box
    return np.abs(np.exp(1j * positions @ k.T).sum(axis=0)) ** 2 / len(positions)


def test_lattice_start_has_no_long_wavelength_density_fluctuations():
    """The two starts: same radii and cell; the lattice's density power at the smallest k is
    orders below the random start's (which is about 1); a lattice packing converges and records
    its start, a random one leaves params as before."""
    from forcechains.packing import initial_state

    x_r, r_r, box_r = initial_state(40_000, 0.2, 7)
    x_l, r_l, box_l = initial_state(40_000, 0.2, 7, start="lattice")
    assert box_l == box_r and np.array_equal(np.sort(r_l), np.sort(r_r))
    assert np.all((x_l >= 0) & (x_l < box_l))
    assert np.median(_density_power(x_r, box_r)) > 0.1
    assert np.max(_density_power(x_l, box_l)) < 1e-2
    p = make_packing(256, 1e-2, 0.2, seed=3, start="lattice")
    _assert_converged(p)
    assert p.params["start"] == "lattice"
    assert "start" not in make_packing(64, 1e-2, 0.2, seed=3).params
