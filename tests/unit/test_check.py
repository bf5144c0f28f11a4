"""The input checker's integer arrays: float input must be integral, never silently truncated."""
import numpy as np
import pytest

from forcechains import _check
from forcechains.errors import InvalidInputError
from forcechains.records import ContactNetwork


def test_contact_network_refuses_fractional_indices():
    with pytest.raises(InvalidInputError) as exc:
        ContactNetwork(3, [0.9, 1.7], [1.2, 2.6], [1.0, 1.0])
    assert str(exc.value) == "i: expected integer values (int64), got 0.9 at index 0"
    with pytest.raises(InvalidInputError, match=r"^j: expected integer values \(int64\), got 2.6 at index 1$"):
        ContactNetwork(3, [0, 1], [1, 2.6], [1.0, 1.0])


def test_integral_floats_are_accepted_as_integers():
    net = ContactNetwork(3, np.array([0.0, 1.0]), [1.0, 2.0], [1.0, 1.0])
    assert net.i.dtype == np.int64 and net.i.tolist() == [0, 1] and net.j.tolist() == [1, 2]


@pytest.mark.parametrize("value, got", [
    (2.5, "2.5"),
    ([1.0, np.nan], "nan at index 1"),
    ([np.inf], "inf at index 0"),
    ([[1.0, 2.0], [3.0, 1e30]], "1e+30 at index (1, 1)"),
])
def test_integer_array_message_names_the_array_and_the_value(value, got):
    with pytest.raises(InvalidInputError) as exc:
        _check.array("ids", value, np.int64)
    assert str(exc.value) == f"ids: expected integer values (int64), got {got}"
    assert "\n" not in str(exc.value)


def test_integer_input_and_float_arrays_are_unchanged():
    assert _check.array("ids", [3, 4], np.int64).tolist() == [3, 4]
    assert _check.array("x", [0.5, 1.7], np.float64).tolist() == [0.5, 1.7]
    assert _check.array("ids", np.empty(0), np.int64).shape == (0,)
