"""Exception hierarchy. Every error the package raises on purpose is a ForceChainsError."""


class ForceChainsError(Exception):
    """Base class of all forcechains errors."""


class InvalidInputError(ForceChainsError, ValueError):
    """Bad input at a public boundary; the message reads 'name: expected ..., got ...'."""


class ConvergenceError(ForceChainsError, RuntimeError):
    """A minimiser or dynamics ran out of budget; ``state`` holds what was reached."""

    def __init__(self, message, state=None):
        super().__init__(message)
        self.state = state


class InfeasibleForcesError(ForceChainsError):
    """No strictly positive balanced force configuration exists on a contact network."""


class SchemaError(ForceChainsError):
    """An HDF5 file is not a forcechains file of a readable schema version."""
