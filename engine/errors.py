"""Errors the engine raises at its public entry points."""


class SpecError(ValueError):
    """A specification is invalid; ``field`` is the dotted path of the offending field."""

    def __init__(self, field: str, message: str) -> None:
        super().__init__(f"{field}: {message}")
        self.field = field
        self.message = message


class Cancelled(Exception):  # noqa: N818 - reads as "the run was cancelled"
    """A run was stopped between frames by its ``should_stop`` check."""


class NonFiniteResult(ArithmeticError):  # noqa: N818 - reads as "the result is not finite"
    """A run produced a non-finite truth or estimate where it must be a number; the message
    names what went non-finite (a run with truth never "succeeds" with null metrics)."""
