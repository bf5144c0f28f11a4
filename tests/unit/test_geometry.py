"""Cell-list neighbour search against a brute-force O(N^2) search over all periodic images."""
import itertools

import numpy as np
import pytest

from forcechains import geometry
from forcechains.errors import InvalidInputError


def _brute_images(pos, radii, length, skin):
    """Every (i <= j, image) within r_i + r_j + skin; own images counted once per +/- pair.

    O(N^2) per image shift, scanning a range of shifts wide enough for any cell size.
    """
    n = len(radii)
    reach = int(np.ceil((2 * radii.max() + skin) / length)) + 2
    a, b = np.triu_indices(n)
    d0 = pos[b] - pos[a]
    base = -np.floor(d0 / length + 0.5).astype(int)
    cut = radii[a] + radii[b] + skin
    out = set()
    for ex, ey in itertools.product(range(-reach, reach + 1), repeat=2):
        s = base + (ex, ey)
        hit = np.hypot(*(d0 + s * length).T) < cut
        own = a == b
        hit &= ~own | (s[:, 0] > 0) | ((s[:, 0] == 0) & (s[:, 1] > 0))
        out.update(zip(a[hit].tolist(), b[hit].tolist(), s[hit, 0].tolist(), s[hit, 1].tolist()))
    return out


def _config(n, length, seed, d=0.2, shift=0.0):
    rng = np.random.default_rng(seed)
    return rng.random((n, 2)) * length + shift, rng.uniform(1 - d, 1 + d, n)


@pytest.mark.parametrize(
    "n, length, skin, shift",
    [
        (2, 2.7, 0.0, 0.0),  # several images of the other grain and of itself in range
        (3, 3.5, 0.3, 0.0),
        (3, 2.1, 0.0, 0.0),  # grains overlap their own images
        (20, 8.0, 0.2, 0.0),  # fewer than 3 cells per side: brute-force branch
        (60, 9.0, 0.0, -30.0),  # unwrapped positions far outside the cell
        (300, 25.0, 0.4, 0.0),  # cell-list branch
        (300, 25.0, 0.0, 100.0),
    ],
)
def test_images_match_brute_force(n, length, skin, shift):
    pos, radii = _config(n, length, seed=n, shift=shift)
    i, j, s = geometry.neighbor_images(pos, radii, length, skin)
    got = {(a, b, sx, sy) for a, b, (sx, sy) in zip(i.tolist(), j.tolist(), s.tolist())}
    assert len(got) == len(i)  # no duplicates
    assert got == _brute_images(pos, radii, length, skin)


@pytest.mark.parametrize("n, length, skin", [(2, 2.7, 0.0), (3, 3.5, 0.3), (300, 25.0, 0.4), (500, 30.0, 0.0)])
def test_pairs_are_the_distinct_pairs(n, length, skin):
    pos, radii = _config(n, length, seed=7 * n)
    i, j = geometry.neighbor_pairs(pos, radii, length, skin)
    want = sorted({(a, b) for a, b, _, _ in _brute_images(pos, radii, length, skin) if a != b})
    assert list(zip(i.tolist(), j.tolist())) == want
    assert i.dtype == np.int64 and j.dtype == np.int64


def test_kernel_is_usable_directly_and_deterministic():
    pos, radii = _config(400, 30.0, seed=3)
    a = geometry._neighbor_pairs_kernel(pos, radii, 30.0, 0.25)
    b = geometry._neighbor_pairs_kernel(pos, radii, 30.0, 0.25)
    assert np.all(a[0] < a[1])
    np.testing.assert_array_equal(a[0], b[0])
    np.testing.assert_array_equal(a[1], b[1])


def test_minimum_image():
    d = np.array([[0.6, -0.6], [2.4, -7.3]])
    got = geometry.minimum_image(d, 1.0)
    np.testing.assert_allclose(got, [[-0.4, 0.4], [0.4, -0.3]], atol=1e-12)
    assert np.all(np.abs(got) <= 0.5)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"box_length": 0.0}, "box_length"),
        ({"box_length": float("nan")}, "box_length"),
        ({"skin": -0.1}, "skin"),
        ({"radii": np.array([1.0, -1.0])}, "radii"),
        ({"positions": np.zeros((2, 3))}, "positions"),
    ],
)
def test_bad_input(kwargs, match):
    args = {"positions": np.zeros((2, 2)), "radii": np.ones(2), "box_length": 5.0, "skin": 0.0} | kwargs
    with pytest.raises(InvalidInputError, match=match):
        geometry.neighbor_pairs(**args)
