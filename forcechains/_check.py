"""The one input checker: messages read 'name: expected ..., got ...'."""
import math
import numbers

import numpy as np

from .errors import InvalidInputError


def _fail(name, expected, got):
    raise InvalidInputError(f"{name}: expected {expected}, got {got}")


def array(name, value, dtype, shape=None, finite=True, copy=True):
    """Return an owned, read-only, C-contiguous array of `dtype`.

    `shape` is a tuple whose entries are ints or None (any length). For an integer `dtype`,
    floating-point input must hold integral values (2.0 is taken as 2; 1.7, nan, inf and values
    outside the dtype's range are refused), because casting would silently truncate them.
    """
    if np.dtype(dtype).kind in "iu":
        _integral(name, value, np.dtype(dtype))
    try:
        arr = np.array(value, dtype=dtype, copy=copy, order="C")
    except (TypeError, ValueError) as exc:
        _fail(name, f"an array convertible to {np.dtype(dtype).name}", f"{type(value).__name__} ({exc})")
    if shape is not None:
        if arr.ndim != len(shape) or any(s is not None and s != a for s, a in zip(shape, arr.shape)):
            want = "(" + ", ".join("any" if s is None else str(s) for s in shape) + ")"
            _fail(name, f"shape {want}", f"shape {arr.shape}")
    if finite and arr.dtype.kind == "f" and not np.all(np.isfinite(arr)):
        _fail(name, "finite values", "NaN or inf")
    arr.setflags(write=False)
    return arr


def _integral(name, value, dtype):
    """Refuse floating-point values that an integer cast would truncate or wrap."""
    try:
        src = np.asarray(value)
    except (TypeError, ValueError):
        return  # array() reports what cannot be converted
    if src.dtype.kind != "f" or src.size == 0:
        return
    info = np.iinfo(dtype)
    with np.errstate(invalid="ignore"):
        bad = ~np.isfinite(src) | (src != np.trunc(src)) | (src < info.min) | (src > info.max)
    if bad.any():
        where = tuple(int(k) for k in np.argwhere(bad)[0])
        at = f" at index {where[0] if len(where) == 1 else where}" if where else ""
        _fail(name, f"integer values ({dtype.name})", f"{float(src[bad].flat[0])!r}{at}")


def integer(name, value, minimum=None, maximum=None):
    """An int within [minimum, maximum]; bools and floats are refused."""
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        _fail(name, "an integer", repr(value))
    value = int(value)
    if minimum is not None and value < minimum:
        _fail(name, f"an integer >= {minimum}", value)
    if maximum is not None and value > maximum:
        _fail(name, f"an integer <= {maximum}", value)
    return value


def real(name, value, low=None, high=None, low_open=False, high_open=False):
    """A finite float within the given (open or closed) bounds."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        _fail(name, "a real number", repr(value))
    value = float(value)
    lo = "(" if low_open else "["
    hi = ")" if high_open else "]"
    rng = f"a finite number in {lo}{'-inf' if low is None else low}, {'inf' if high is None else high}{hi}"
    if not math.isfinite(value):
        _fail(name, rng, value)
    if low is not None and (value < low or (low_open and value == low)):
        _fail(name, rng, value)
    if high is not None and (value > high or (high_open and value == high)):
        _fail(name, rng, value)
    return value


def choice(name, value, options):
    if value not in options:
        _fail(name, "one of " + ", ".join(repr(o) for o in options), repr(value))
    return value
