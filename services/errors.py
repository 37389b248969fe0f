"""Errors the domain raises; entry points turn them into CLI exit codes or problem+json."""

from __future__ import annotations


class MonteScanError(Exception):
    """Base class of every error MonteScan reports to a user."""

    exit_code = 1
    title = "MonteScan error"


class InputError(MonteScanError):
    """The input is malformed, empty, unsupported or lies about its format."""

    exit_code = 2
    title = "Invalid input"


class LimitExceeded(MonteScanError):
    """The input exceeds an explicit limit (size, points, pixels, extent)."""

    exit_code = 3
    title = "Limit exceeded"


class Cancelled(MonteScanError):
    """The caller's cancellation check asked the computation to stop."""

    exit_code = 4
    title = "Cancelled"


class ModelError(MonteScanError):
    """A shipped model's weights are missing or corrupt."""

    exit_code = 5
    title = "Model unavailable"
