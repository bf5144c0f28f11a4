"""The flat (Edwards) force ensemble on any contact network with branch vectors.

The ensemble is the uniform measure on the polytope {F >= 0 : A F = b}: A F is the net contact
force on every grain (2 rows per grain), b the external loads (e.g. walls), and for a periodic
cell at fixed stress **[choice]** three more rows fix the total virial tensor
Sigma_ab = sum_c F_c l_c n_a n_b (n the unit branch vector, l its length) to a target, by default
that of the network's own forces. This separates geometry (the contact network) from force
selection (a packing's elasticity) -- the paper's claim that geometry does not matter becomes
testable by running the same sweep on flat forces on an MD packing's contact network.

Sampler: hit-and-run along a discrete set of directions, the orthonormal columns of a basis of
the null space of A (uniform in null-space coordinates is uniform on the polytope): pick a basis
vector at random, compute the chord on which all forces stay >= 0, draw uniformly on it. The
start is strictly interior: the linear programme "maximise the smallest force" (scipy HiGHS),
then projected exactly back onto A F = b. InfeasibleForcesError when no strictly positive
balanced forces exist.

Reach (measured, see docs/sources.md): the basis is dense, from the SVD of A (LAPACK), because a
sparse local basis of an MD packing's self-stresses does not exist near isostaticity (self-stress
states are extended); memory O(bonds x dimension), setup O(bonds^3), and every move costs
O(bonds). Practical up to a few thousand bonds.

Units: forces in the units of the network (the sweep rescales by the mean); lengths those of its
branch vectors.
"""
from __future__ import annotations

import numpy as np
import scipy.linalg
import scipy.optimize
import scipy.sparse

from .. import _check
from .._numba import njit
from ..errors import InfeasibleForcesError, InvalidInputError
from ..records import ContactNetwork
from ._chains import iter_chain_samples

#: Components below this fraction of a basis vector's largest are dropped from its chord (they
#: are SVD round-off, and would only shorten chords by rounding noise).
BASIS_CUTOFF = 1e-13


@njit
def _hit_and_run_kernel(forces, basis, rng, n_moves):
    """Advance `forces` by n_moves hit-and-run moves along rows of `basis` (d, m); return moves."""
    d, m = basis.shape
    for _ in range(n_moves):
        k = rng.integers(0, d)
        lo = -np.inf
        hi = np.inf
        for b in range(m):
            v = basis[k, b]
            if v > 0.0:
                t = -forces[b] / v
                if t > lo:
                    lo = t
            elif v < 0.0:
                t = -forces[b] / v
                if t < hi:
                    hi = t
        t = lo + (hi - lo) * rng.random()
        if t > hi:  # round-off of the line above
            t = hi
        for b in range(m):
            v = basis[k, b]
            if v != 0.0:
                # at the chord's end t * v equals -forces[b] only to round-off: never go below 0
                forces[b] = max(forces[b] + t * v, 0.0)
    return n_moves


def _unit_branches(network):
    if network.branch is None:
        raise InvalidInputError("network.branch: expected branch vectors (m, 2), got None")
    length = np.linalg.norm(network.branch, axis=1)
    if network.n_contacts and length.min() <= 0:
        raise InvalidInputError(f"network.branch: expected non-zero branch vectors, got length {float(length.min())!r}")
    return network.branch / length[:, None], length


def virial(network: ContactNetwork, forces=None) -> np.ndarray:
    """(3,) total virial (xx, yy, xy) = sum_c F_c l_c n n of `forces` (default the network's)."""
    u, length = _unit_branches(network)
    f = network.force if forces is None else _check.array("forces", forces, np.float64, (network.n_contacts,))
    w = f * length
    return np.array([w @ (u[:, 0] ** 2), w @ (u[:, 1] ** 2), w @ (u[:, 0] * u[:, 1])])


def balance_system(network: ContactNetwork, external=None, stress="network"):
    """The equality constraints A F = b of the flat ensemble on `network`.

    external : (n_nodes, 2) external force on every grain (walls, gravity), default none
    stress : for a periodic network, 'network' (fix the virial of the network's forces), a (3,)
        target (xx, yy, xy) or None (no stress rows). Ignored for an open network.

    Returns (A, b): A sparse (rows, m), b (rows,). Grains without bonds and load are dropped.
    """
    if not isinstance(network, ContactNetwork):
        raise InvalidInputError(f"network: expected a ContactNetwork, got {type(network).__name__}")
    u, length = _unit_branches(network)
    n, m = network.n_nodes, network.n_contacts
    ext = np.zeros((n, 2)) if external is None else _check.array("external", external, np.float64, (n, 2))
    c = np.arange(m)
    rows = np.concatenate([2 * network.i, 2 * network.i + 1, 2 * network.j, 2 * network.j + 1])
    vals = np.concatenate([-u[:, 0], -u[:, 1], u[:, 0], u[:, 1]])
    a = scipy.sparse.csr_matrix((vals, (rows, np.tile(c, 4))), shape=(2 * n, m))
    b = -ext.reshape(-1)
    used = np.zeros(n, bool)
    used[network.i] = used[network.j] = True
    used |= np.any(ext != 0, axis=1)
    keep = np.repeat(used, 2)
    a, b = a[keep], b[keep]
    if network.periodic and stress is not None:
        target = virial(network) if isinstance(stress, str) and stress == "network" else _check.array("stress", stress, np.float64, (3,))
        w = length
        s = scipy.sparse.csr_matrix(np.vstack([w * u[:, 0] ** 2, w * u[:, 1] ** 2, w * u[:, 0] * u[:, 1]]))
        a = scipy.sparse.vstack([a, s]).tocsr()
        b = np.concatenate([b, target])
    return a, b


def interior_point(a, b, tol=1e-9):
    """Forces maximising the smallest force subject to A F = b (HiGHS LP); returns (F, s*).

    Raises InfeasibleForcesError when the LP is infeasible or the best smallest force is
    <= tol * the mean |force| scale (no strictly positive balanced forces exist).
    """
    rows, m = a.shape
    cost = np.zeros(m + 1)
    cost[-1] = -1.0
    a_eq = scipy.sparse.hstack([a, scipy.sparse.csr_matrix((rows, 1))]).tocsr()
    a_ub = scipy.sparse.hstack([-scipy.sparse.identity(m), np.ones((m, 1))]).tocsr()
    lp = scipy.optimize.linprog(cost, A_ub=a_ub, b_ub=np.zeros(m), A_eq=a_eq, b_eq=b,
                                bounds=[(0, None)] * (m + 1), method="highs")
    if lp.status == 2:
        raise InfeasibleForcesError("network: expected a network admitting balanced forces >= 0, got an infeasible one")
    if lp.status == 3:
        raise InfeasibleForcesError("network: expected bounded balanced forces, got an unbounded polytope (fix the stress or the loads)")
    if lp.status != 0:
        raise InfeasibleForcesError(f"network: the interior-point LP failed ({lp.message})")
    f, s = lp.x[:m], lp.x[-1]
    scale = max(float(np.mean(f)), np.finfo(float).tiny)
    if s <= tol * scale:
        raise InfeasibleForcesError(
            f"network: expected strictly positive balanced forces to exist, got a largest smallest force of {s:.3g} "
            f"(mean {scale:.3g}): some contact must carry zero force"
        )
    return f, float(s)


class FlatSampler:
    """A Markov chain of the flat ensemble on a fixed contact network (state changes here).

    Parameters
    ----------
    network : ContactNetwork with branch vectors
    seed : int, SeedSequence or Generator; all randomness comes from it
    external : (n_nodes, 2) external loads, default none
    stress : periodic networks: 'network' (default), a (3,) virial target or None
    start : 'lp' (default; the max-min LP point, strictly interior) or 'network' (the network's
        own forces, which must be strictly positive and balanced)

    Attributes: basis (d, m) orthonormal null-space directions, forces (m,), dimension d.
    """

    def __init__(self, network, seed, external=None, stress="network", start="lp"):
        _check.choice("start", start, ("lp", "network"))
        self.template = network
        self.a, self.b = balance_system(network, external, stress)
        dense = self.a.toarray()
        u, sv, vt = scipy.linalg.svd(dense, full_matrices=True, lapack_driver="gesdd")
        scale = sv[0] if sv.size else 1.0
        rank = int(np.sum(sv > scale * max(dense.shape) * np.finfo(float).eps))
        self.rank = rank
        self._pinv = (vt[:rank].T / sv[:rank], u[:, :rank])
        basis = vt[rank:].copy()
        if basis.shape[0]:
            basis[np.abs(basis) < BASIS_CUTOFF * np.abs(basis).max(axis=1, keepdims=True)] = 0.0
        self.basis = np.ascontiguousarray(basis)
        if start == "network":
            f = np.array(network.force)
            if network.n_contacts and f.min() <= 0:
                raise InvalidInputError(f"start: expected strictly positive network forces, got {float(f.min())!r}")
        else:
            f, _ = interior_point(self.a, self.b)
        self.forces = self._project(f)
        if self.forces.size and self.forces.min() <= 0:
            raise InfeasibleForcesError("network: the projected start left the positive orthant (degenerate polytope)")
        self.rng = np.random.default_rng(seed)
        self.moves = 0

    def _project(self, f):
        """The nearest point of {A F = b} (exact minimum-norm correction from the SVD)."""
        v_s, u_r = self._pinv
        return f - v_s @ (u_r.T @ (self.a @ f - self.b))

    @property
    def dimension(self) -> int:
        return self.basis.shape[0]

    def residual(self) -> float:
        """max |A F - b| relative to the mean force."""
        r = self.a @ self.forces - self.b
        return float(np.abs(r).max() / self.forces.mean()) if r.size else 0.0

    def advance(self, n_moves):
        n_moves = _check.integer("n_moves", n_moves, minimum=0)
        if self.dimension == 0:
            self.moves += n_moves
            return
        self.moves += _hit_and_run_kernel(self.forces, self.basis, self.rng, n_moves)

    def sweep(self, n_sweeps=1):
        """n_sweeps * dimension moves."""
        n_sweeps = _check.integer("n_sweeps", n_sweeps, minimum=0)
        self.advance(n_sweeps * self.dimension)

    def reproject(self) -> float:
        """Project the running forces exactly back onto A F = b; return the largest change."""
        new = self._project(self.forces)
        keep = new < 0
        new[keep] = self.forces[keep]
        change = float(np.abs(new - self.forces).max()) if new.size else 0.0
        self.forces[:] = new
        return change

    def network(self) -> ContactNetwork:
        """The current forces on the template's geometry."""
        t = self.template
        return ContactNetwork(
            n_nodes=t.n_nodes, i=t.i, j=t.j, force=self.forces.copy(), branch=t.branch, image=t.image,
            positions=t.positions, radii=t.radii, box=t.box, origin=t.origin, periodic=t.periodic,
            boundary=t.boundary, rattler=t.rattler, source="flat",
        )


def run_flat_chain(network, n_samples, thin, burn_in, seed, external=None, stress="network", reproject_every=100):
    """Sample the flat ensemble on `network`: burn_in sweeps, then n_samples thin sweeps apart.

    The deterministic task entry point. Forces are re-projected onto A F = b every
    `reproject_every` sweeps (0: never): dense moves accumulate rounding faster than wheel moves.
    """
    n_samples = _check.integer("n_samples", n_samples, minimum=0)
    thin = _check.integer("thin", thin, minimum=1)
    burn_in = _check.integer("burn_in", burn_in, minimum=0)
    reproject_every = _check.integer("reproject_every", reproject_every, minimum=0)
    chain = FlatSampler(network, seed, external=external, stress=stress)
    return list(iter_chain_samples(chain, n_samples, thin, burn_in, reproject_every))
