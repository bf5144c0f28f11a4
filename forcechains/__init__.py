"""forcechains: force networks in static granular matter.

Data flows one way: packing -> contact network -> sweep -> finite-size scaling.
See Ostojic, Somfai & Nienhuis, Nature 439, 828 (2006).
"""
from importlib.metadata import PackageNotFoundError, version as _version

try:
    __version__ = _version("forcechains")
except PackageNotFoundError:  # running from a source tree that is not installed
    __version__ = "0.0.0+unknown"

from .errors import (  # noqa: E402
    ConvergenceError,
    ForceChainsError,
    InfeasibleForcesError,
    InvalidInputError,
    SchemaError,
)

__all__ = [
    "__version__",
    "ForceChainsError",
    "InvalidInputError",
    "ConvergenceError",
    "InfeasibleForcesError",
    "SchemaError",
]
