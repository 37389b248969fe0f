"""The rasteriser's memory bound holds for a single polygon too large for one chunk."""

from __future__ import annotations

import torch

from services.engine import render
from services.engine.render import rasterize_boxes


def test_one_large_polygon_is_evaluated_in_row_bands(monkeypatch) -> None:
    ring = torch.tensor([[10.0, 10.0], [300.0, 12.0], [305.0, 200.0], [150.0, 220.0], [8.0, 190.0]], requires_grad=True)
    whole = rasterize_boxes([[ring]], 240, 320)
    ((index, crops, _, _),) = whole.blocks
    loss_whole = (crops * torch.linspace(0, 1, crops.shape[-1])).sum()
    (grad_whole,) = torch.autograd.grad(loss_whole, ring)

    seen: list[int] = []
    apply = render._SoftWinding.apply

    def spy(a, b, gu, gv, c):
        seen.append(a.shape[0] * a.shape[1] * gu.shape[1] * gv.shape[1])
        return apply(a, b, gu, gv, c)

    monkeypatch.setattr(render, "CHUNK_ELEMENTS", 5 * 320 * 16)
    monkeypatch.setattr(render._SoftWinding, "apply", spy)
    banded = rasterize_boxes([[ring]], 240, 320)
    ((_, crops_b, _, _),) = banded.blocks
    assert len(seen) > 1 and max(seen) <= 5 * 320 * 16  # several bands, each within the budget
    torch.testing.assert_close(crops_b, crops)
    (grad_banded,) = torch.autograd.grad((crops_b * torch.linspace(0, 1, crops_b.shape[-1])).sum(), ring)
    torch.testing.assert_close(grad_banded, grad_whole)
