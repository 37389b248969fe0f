"""Compute device choice: CUDA when present, the CPU otherwise."""

from __future__ import annotations

import torch


def default_device() -> torch.device:
    """The device pipelines run on unless told otherwise."""
    return torch.device("cuda" if torch.cuda.is_available() else "cpu")
