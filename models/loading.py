"""Loading shipped weights: once per process and device, offline, with clear errors."""

from __future__ import annotations

import threading
from collections.abc import Callable
from pathlib import Path

import torch
from torch import nn

from services.errors import ModelError

_LOCK = threading.Lock()
_CACHE: dict[tuple[str, str, str], nn.Module] = {}


def load_checkpoint(path: Path, kind: str) -> dict:
    """A weights file saved by the training code: {"kind", "config", "state_dict", ...}; ModelError if unusable."""
    if not path.is_file():
        raise ModelError(f"{kind} weights are missing: {path} (train them with `montescan train {kind}`)")
    try:
        checkpoint = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # a truncated or foreign file: pickle, zip and torch all raise their own types
        raise ModelError(f"{kind} weights at {path} are corrupt or unreadable: {exc}") from exc
    if not isinstance(checkpoint, dict) or checkpoint.get("kind") != kind or "state_dict" not in checkpoint:
        raise ModelError(f"{path} is not a MonteScan {kind} weights file")
    return checkpoint


def load_network(
    kind: str, path: Path, build: Callable[[dict], nn.Module], device: torch.device | str | None = None
) -> nn.Module:
    """The network of ``kind`` stored at ``path``, built by ``build(checkpoint)``, in eval mode on ``device``
    (default: CUDA if present); each (kind, file, device) is loaded once per process."""
    from services.device import default_device

    device = torch.device(device) if device is not None else default_device()
    key = (kind, str(Path(path).resolve()), str(device))
    with _LOCK:
        if key not in _CACHE:
            checkpoint = load_checkpoint(Path(path), kind)
            network = build(checkpoint)
            try:
                network.load_state_dict(checkpoint["state_dict"])
            except (RuntimeError, KeyError, TypeError) as exc:
                raise ModelError(f"{kind} weights at {path} do not fit the network: {exc}") from exc
            _CACHE[key] = network.eval().requires_grad_(False).to(device)
        return _CACHE[key]
