"""The snooker sampler draws the uniform (flat) measure: histograms against exact marginals.

Provenance of the reference: the polytope {tau : 1 + W tau >= 0} in wheel coordinates is exact
(W from snooker.wheel_matrix). The marginal density of one force F_b = 1 + w_b . tau is
proportional to the (d-1)-volume of the slice {w_b . tau = x - 1}, computed exactly with qhull
(halfspace intersection, then convex-hull volume). Between consecutive projections of the
polytope's vertices that volume is a polynomial of degree d-1 in x, so Gauss-Legendre quadrature
with d+1 nodes per piece integrates it exactly: the bin probabilities and the CDF below are exact
to rounding. Samples are final states of independent chains (exactly independent), so the
chi-square and Kolmogorov-Smirnov tests apply; significance alpha = 1e-3 per test. A sampler
with a deliberately wrong chord distribution is rejected by the same tests (power check).
"""
import numpy as np
import pytest
from scipy import optimize, spatial, stats

from forcechains.sources import snooker as sk
from forcechains.sources._snooker_kernels import _wheel_moves_kernel

ALPHA = 1e-3


class ExactMarginal:
    """Exact marginal of force `bond` under the uniform measure on the n-row snooker polytope.

    The slice volume is fitted piece by piece by a polynomial of degree d-1 through d+1 interior
    points (one more than needed: the fit residual checks that the pieces really are polynomial),
    then integrated analytically into a CDF.
    """

    def __init__(self, n_rows, bond):
        g = sk.snooker_geometry(n_rows)
        self.w = sk.wheel_matrix(g).toarray()
        self.d = self.w.shape[1]
        self.row = self.w[bond]
        assert np.any(self.row), "a bond in no wheel has a fixed force"
        # vertices of the full polytope: tau = 0 (all forces 1) is strictly interior
        hs = np.hstack([-self.w, -np.ones((self.w.shape[0], 1))])
        verts = spatial.HalfspaceIntersection(hs, np.zeros(self.d), qhull_options="Qt Qx").intersections
        x = np.round(1.0 + verts @ self.row, 10)
        self.breaks = np.unique(x)
        # orthonormal complement of the slicing direction
        q, _ = np.linalg.qr(np.column_stack([self.row, np.eye(self.d)]))
        self.q = q[:, 1 : self.d]
        self.pieces = []
        self.fit_residual = 0.0
        cum = [0.0]
        for a, b in zip(self.breaks[:-1], self.breaks[1:]):
            xs = 0.5 * (a + b) + 0.5 * (b - a) * np.cos(np.pi * (np.arange(self.d + 1) + 0.5) / (self.d + 1))
            vs = np.array([self.slice_volume(v) for v in xs])
            poly = np.polynomial.Polynomial.fit(xs, vs, self.d - 1, domain=[a, b])
            self.fit_residual = max(self.fit_residual, float(np.abs(poly(xs) - vs).max() / max(vs.max(), 1e-300)))
            integ = poly.integ(lbnd=a)
            self.pieces.append(integ)
            cum.append(cum[-1] + integ(b))
        self.cum = np.array(cum)
        self.total = self.cum[-1]

    def slice_volume(self, x):
        t0 = self.row * (x - 1.0) / (self.row @ self.row)
        a = -self.w @ self.q
        b = 1.0 + self.w @ t0  # a y <= b
        norms = np.linalg.norm(a, axis=1)
        # Chebyshev centre: a strictly interior point of the slice
        lp = optimize.linprog(
            np.r_[np.zeros(self.d - 1), -1.0],
            A_ub=np.column_stack([a, norms]),
            b_ub=b,
            bounds=[(None, None)] * (self.d - 1) + [(0, None)],
            method="highs",
        )
        if lp.status != 0 or lp.x[-1] < 1e-9:
            return 0.0
        hs = np.column_stack([a, -b])
        pts = spatial.HalfspaceIntersection(hs, lp.x[:-1], qhull_options="Qt Qx").intersections
        # many facets meet at the vertices of this polytope: merge coincident intersections
        pts = np.unique(np.round(pts, 11), axis=0)
        try:
            return spatial.ConvexHull(pts).volume
        except spatial.QhullError:
            # still degenerate: joggle the input by ~1e-11, far below any statistical resolution
            return spatial.ConvexHull(pts, qhull_options="QJ").volume

    def cdf(self, x):
        x = np.clip(np.atleast_1d(np.asarray(x, dtype=float)), self.breaks[0], self.breaks[-1])
        k = np.clip(np.searchsorted(self.breaks, x, side="right") - 1, 0, len(self.pieces) - 1)
        out = self.cum[k] + np.array([self.pieces[q](v) for q, v in zip(k, x)])
        return out / self.total

    def bin_probabilities(self, edges):
        return np.diff(np.r_[0.0, self.cdf(edges[1:-1]), 1.0])


def independent_samples(n_rows, n_chains, sweeps, seed, chord=None):
    """Final forces of `n_chains` independent chains of `sweeps` sweeps each.

    chord=None uses the package kernel; a callable chord(lo, hi, rng) -> t runs the same moves
    in numpy with a different (wrong) draw on the chord, for the power check.
    """
    g = sk.snooker_geometry(n_rows)
    rng = np.random.default_rng(seed)
    moves = sweeps * g.n_wheels
    if chord is None:
        out = np.empty((n_chains, g.n_bonds))
        for c in range(n_chains):
            f = np.ones(g.n_bonds)
            _wheel_moves_kernel(f, np.zeros(g.n_wheels), g.wheels, rng, moves)
            out[c] = f
        return out
    f = np.ones((n_chains, g.n_bonds))
    rows = np.arange(n_chains)[:, None]
    for _ in range(moves):
        w = g.wheels[rng.integers(0, g.n_wheels, n_chains)]
        spokes, rims = w[:, :6], w[:, 6:]
        t = chord(f[rows, rims].min(axis=1), f[rows, spokes].min(axis=1), rng)
        f[rows, spokes] -= t[:, None]
        f[rows, rims] += t[:, None]
    return out_check(f)


def out_check(f):
    assert f.min() >= 0
    return f


def _tests(marginal, x, n_bins=20):
    edges = np.quantile(x, np.linspace(0, 1, n_bins + 1))
    edges[0], edges[-1] = marginal.breaks[0], marginal.breaks[-1]
    expected = marginal.bin_probabilities(edges) * x.size
    observed = np.histogram(x, edges)[0]
    chi2 = stats.chisquare(observed, expected).pvalue
    ks = stats.kstest(x, marginal.cdf).pvalue
    return chi2, ks


@pytest.fixture(scope="module")
def rack5():
    g = sk.snooker_geometry(5)
    w = sk.wheel_matrix(g).toarray()
    # one spoke of the middle-row interior disk, one rim shared by two wheels, one edge bond
    active = np.flatnonzero(np.any(w, axis=1))
    in_wheels = np.count_nonzero(w, axis=1)
    bonds = [int(g.wheels[0, 0]), int(active[np.argmax(in_wheels[active])]), int(active[np.argmin(in_wheels[active])])]
    return bonds, {b: ExactMarginal(5, b) for b in bonds}


def test_exact_marginal_is_normalised_and_has_the_right_mean(rack5):
    bonds, marginals = rack5
    for b in bonds:
        m = marginals[b]
        assert m.cdf(m.breaks[-1])[0] == pytest.approx(1.0, abs=1e-12)
        assert m.cdf(m.breaks[0])[0] == 0.0
        assert np.all(np.diff(m.cdf(np.linspace(m.breaks[0], m.breaks[-1], 200))) >= -1e-14)
        # the slice volume is a polynomial of degree d-1 between breakpoints (to rounding)
        assert m.fit_residual < 1e-8


def test_snooker_n5_histograms_match_exact_marginals(rack5):
    bonds, marginals = rack5
    x = independent_samples(5, n_chains=4000, sweeps=40, seed=2024)
    assert x.min() >= 0
    for b in bonds:
        chi2, ks = _tests(marginals[b], x[:, b])
        assert chi2 > ALPHA / len(bonds), (b, chi2)
        assert ks > ALPHA / len(bonds), (b, ks)


def test_a_wrong_chord_distribution_is_rejected(rack5):
    bonds, marginals = rack5
    # t drawn from a Beta(2, 2) on the chord instead of uniformly: not flat-invariant
    biased = lambda lo, hi, rng: (lo + hi) * rng.beta(2.0, 2.0, lo.shape) - lo  # noqa: E731
    x = independent_samples(5, n_chains=4000, sweeps=40, seed=2024, chord=biased)
    pvalues = [min(_tests(marginals[b], x[:, b])) for b in bonds]
    assert min(pvalues) < 1e-6


def test_snooker_n6_histograms_match_exact_marginals():
    g = sk.snooker_geometry(6)
    x = independent_samples(6, n_chains=20000, sweeps=60, seed=77)
    bonds = sorted({int(g.wheels[0, 0]), int(g.wheels[5, 9]), int(g.wheels[3, 3])})
    assert len(bonds) == 3
    for b in bonds:
        chi2, ks = _tests(ExactMarginal(6, b), x[:, b], n_bins=30)
        assert chi2 > ALPHA / len(bonds), (b, chi2)
        assert ks > ALPHA / len(bonds), (b, ks)
