"""The exceptions of the package: built-in types underneath, messages that name the field."""

from __future__ import annotations


class EllipsoidError(ValueError):
    """An array that is not a valid vector, matrix or ellipsoid (names what was wrong)."""


class ScenarioError(ValueError):
    """A scenario file or dictionary that breaks the schema (names the file and the field)."""


class NoSolutionError(RuntimeError):
    """The problem has no solution the method can compute (for example the Riccati escape)."""


class ParameterError(ValueError):
    """A node parameter with a bad value (names the parameter)."""


class RecordingError(ValueError):
    """A folder or file that is not a readable recording, or a topic that is not in it."""


class CoarseStepWarning(UserWarning):
    """Explicit Euler with a step too coarse for the weights (MATH §5a); names the scheme to use instead."""
