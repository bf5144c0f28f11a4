"""Record validation: owned read-only arrays and messages naming the bad value."""
import numpy as np
import pytest

from forcechains.errors import InvalidInputError
from forcechains.records import ContactNetwork, Packing


def test_contact_network_arrays_owned_and_read_only():
    force = np.array([1.0, 2.0])
    c = ContactNetwork(3, [0, 1], [1, 2], force)
    force[0] = 99.0
    assert c.force[0] == 1.0 and not c.force.flags.writeable
    assert c.i.dtype == np.int64 and c.n_contacts == 2


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(n_nodes=2, i=[0], j=[2], force=[1.0]), r"indices in \[0, 2\), got 2"),
        (dict(n_nodes=2, i=[0], j=[1], force=[-1.0]), "force: expected values >= 0"),
        (dict(n_nodes=2, i=[0], j=[1], force=[np.nan]), "force: expected finite"),
        (dict(n_nodes=2, i=[0, 1], j=[1], force=[1.0]), r"j: expected shape \(2\)"),
    ],
)
def test_contact_network_rejects(kwargs, match):
    with pytest.raises(InvalidInputError, match=match):
        ContactNetwork(**kwargs)


def test_packing_rejects_bad_law():
    with pytest.raises(InvalidInputError, match="law: expected one of"):
        Packing(np.zeros((2, 2)), np.ones(2), 3.0, "lennard-jones")
