"""Domain exceptions for user input.

Every error a user can cause (bad config value, unknown name, broken mesh)
raises a subclass of :class:`UserInputError` whose message is one line naming
the bad value and what was expected. The pipeline prints it without a
traceback and exits non-zero; asserts stay reserved for internal invariants.
"""

from __future__ import annotations


class UserInputError(ValueError):
    """A bad value supplied by the user; the message is one line."""

    def __init__(self, message: str) -> None:
        super().__init__(" ".join(message.split()))


class ConfigError(UserInputError):
    """A configuration value is missing, of the wrong type or out of range."""


class ObjectSpecError(UserInputError):
    """An object spec or its mesh is unusable (empty, NaN, degenerate, ...)."""


class HandSpecError(UserInputError):
    """A hand model or its grasp metadata is unusable."""


class StageInputError(UserInputError):
    """A stage was asked to run on inputs it cannot use."""
