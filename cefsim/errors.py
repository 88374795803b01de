"""Errors that users see. Every refusal names the field and the allowed range."""

from __future__ import annotations


class CefsimError(Exception):
    """Base class for errors raised by cefsim on bad input or impossible requests."""


class ParameterError(CefsimError, ValueError):
    """A parameter is out of range or inconsistent with others.

    ``field`` names the offending parameter (dotted path for nested specs), ``allowed``
    describes the allowed range in words, e.g. ``"a power of two from 8 to 128"``.
    """

    def __init__(self, field: str, message: str, allowed: str | None = None):
        self.field = field
        self.allowed = allowed
        self.message = message
        text = f"{field}: {message}"
        if allowed:
            text += f" (allowed: {allowed})"
        super().__init__(text)


def require(condition: bool, field: str, message: str, allowed: str | None = None) -> None:
    """Raise :class:`ParameterError` unless ``condition`` holds."""
    if not condition:
        raise ParameterError(field, message, allowed)
