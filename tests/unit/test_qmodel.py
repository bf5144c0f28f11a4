"""q-model: conservation, vertical balance, the exact stationary load distribution, records."""
import numpy as np
import pytest
from scipy import stats

from forcechains.errors import InvalidInputError
from forcechains.network import sweep
from forcechains.sources import qmodel as qm


def _naive(q, weight):
    n_layers, width = q.shape
    load = [np.ones(width)]
    force = np.zeros((n_layers, width, 2))
    for l in range(n_layers):
        nxt = np.full(width, weight)
        for k in range(width):
            force[l, k] = q[l, k] * load[l][k], (1 - q[l, k]) * load[l][k]
            nxt[(k - 1) % width] += force[l, k, 0]
            nxt[k] += force[l, k, 1]
        load.append(nxt)
    return np.array(load), force


@pytest.mark.parametrize("variant, weight", [("weightless", 0.0), ("weighted", 1.0)])
def test_kernel_matches_naive_and_conserves_load(variant, weight):
    load, force = qm.qmodel_loads(7, 30, 5, variant)
    q = np.random.default_rng(5).random((30, 7))
    ref_load, ref_force = _naive(q, weight)
    np.testing.assert_allclose(load, ref_load, rtol=1e-14)
    np.testing.assert_allclose(force, ref_force, rtol=1e-14, atol=1e-15)
    # every site sends down exactly its load; each layer carries the top load plus the weights above
    np.testing.assert_allclose(force.sum(axis=2), load[:-1], rtol=1e-14)
    np.testing.assert_allclose(load.sum(axis=1), 7 * (1 + weight * np.arange(31)), rtol=1e-13)


def test_stationary_site_load_is_the_exact_beta_law():
    # For uniform q the product of Gamma(2) site laws is stationary (mean-field is exact,
    # Coppersmith et al. 1996); on a ring of W sites with the layer load fixed to W, a site load
    # is W * Beta(2, 2W - 2). One site per independent realisation, far below the transient:
    # KS at significance 1e-3; the infinite-width Gamma(2, 1/2) law is a visibly worse fit.
    width = 12
    rng = np.random.default_rng(1)
    x = np.array([qm.qmodel_loads(width, 600, rng)[0][-1, 0] for _ in range(2000)])
    assert stats.kstest(x / width, stats.beta(2, 2 * width - 2).cdf).pvalue > 1e-3
    assert x.mean() == pytest.approx(1.0, abs=0.05)


def test_networks_shape_determinism_and_spanning():
    nets = qm.run_qmodel(8, 10, n_samples=3, seed=4)
    again = qm.run_qmodel(8, 10, n_samples=3, seed=4)
    assert len(nets) == 3
    for a, b in zip(nets, again):
        np.testing.assert_array_equal(a.force, b.force)
    assert not np.array_equal(nets[0].force, nets[1].force)
    net = nets[0]
    assert net.n_contacts == 2 * 8 * 10 and net.n_nodes == 8 * 11 and net.source == "qmodel"
    # weightless: each bond layer carries the top load, 8
    np.testing.assert_allclose(net.force.reshape(10, 16).sum(axis=1), 8.0, rtol=1e-13)
    np.testing.assert_allclose(np.linalg.norm(net.branch, axis=1), 1.0, rtol=1e-12)
    assert np.count_nonzero(net.boundary == 8) == 8 and np.count_nonzero(net.boundary == 4) == 8
    s = sweep(net)
    assert s.n_bonds == 160
    # a top-bottom path of positive bonds exists at f = 0: the spanning threshold is positive
    assert s.f_span > 0
    weighted = qm.run_qmodel(8, 10, n_samples=1, seed=4, variant="weighted")[0]
    assert weighted.force.sum() > net.force.sum()


@pytest.mark.parametrize(
    "call, match",
    [
        (lambda: qm.run_qmodel(1, 5, 1, 0), "width: expected an integer >= 2, got 1"),
        (lambda: qm.run_qmodel(4, 0, 1, 0), "height: expected an integer >= 1, got 0"),
        (lambda: qm.run_qmodel(4, 4, -1, 0), "n_samples: expected an integer >= 0, got -1"),
        (lambda: qm.run_qmodel(4, 4, 1, 0, variant="heavy"), "variant: expected one of"),
        (lambda: qm.run_qmodel(4, 4, 1, 0, transient=-3), "transient: expected an integer >= 0, got -3"),
    ],
)
def test_bad_input(call, match):
    with pytest.raises(InvalidInputError, match=match):
        call()


def test_cli_writes_a_table(tmp_path):
    from forcechains.cli import main
    from forcechains.io.sweeps import read_m2_tables

    out = tmp_path / "q.h5"
    assert main(["qmodel", "--widths", "6", "9", "--samples", "5", "--model", "weighted", "--out", str(out)]) == 0
    (table,) = read_m2_tables(str(out))
    assert table.set_name == "qmodel_weighted_aspect1"
    assert table.sizes.tolist() == [2 * 6 * 6, 2 * 9 * 9]


def test_cli_bad_input(capsys):
    from forcechains.cli import main

    assert main(["qmodel", "--widths", "1", "8"]) == 2
    assert capsys.readouterr().err.strip() == "forcechains: error: widths: expected integers >= 2, got 1"
