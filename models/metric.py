"""The metric network f(I, F(P)) of MonteFloor (Sec. "Metric Network"): predicted IoU of a plan.

f takes the density map I and the index image F(P) = sum_i i R(P_i) (Eq. F) and returns one value
in [0, 1], trained to predict the IoU of the plan against the ground truth (see ``models.data``).

Encoding of F (documented deviation from feeding raw F): the raw values of F depend on the room
count and on the (shuffled) order of the rooms, so the networks see normalised channels computed
differentiably from F (the "rooms" network uses occupancy and edges, and F's per-room masks):

- occupancy ``clamp(F, 0, 1)``: inside some room;
- scaled index ``F / max(1, max F)`` (the normaliser is detached): which pixels share a room;
- edges ``tanh(|dF/du| + |dF/dv|)`` (forward differences): room outlines and walls between rooms.

Two architectures (``arch`` in the checkpoint's config; older checkpoints without it are "global"):

- "rooms" (``RoomMetricNetwork``, the shipped weights): built like the target (sum of matched room IoUs /
  max(#gt, #rooms)): rooms decoded differentiably from F (``room_masks``: relu(1 - |F - i|)), per room a
  predicted matched IoU from features pooled inside and around it, divided by the room count plus a
  predicted count of unmatched ground-truth rooms. Needs the evidence channels;
- "global" (``MetricNetwork``): a CNN on the map channels and three normalised channels of F (above),
  global average and max pooling, MLP.

Both run on any map size and are differentiable w.r.t. F (refinement back-propagates through them).

Map channels (``evidence_channels`` of the checkpoint):

- 4 (the shipped weights' kind, with ``metres_per_pixel`` set): the pipeline's ``Evidence`` as the
  room segmenter reads it (``models.segmenter.evidence_channels``: density scaled so walls = 1, wall,
  interior, virtual walls) at the working resolution ``metres_per_pixel`` (0.08 m/px). ``EvidenceMetric``
  holds a map's evidence and plays the pipeline's ``SceneMetric``: it crops the evidence at the window,
  resamples it and F (area averaging, differentiable w.r.t. F) to the working resolution and calls f;
- 1 (older weights): the density map's square root (``prepare_density``), at the map's resolution.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import torch
import torch.nn.functional as nnf
from torch import nn

from models.loading import load_network
from services.errors import InputError, ModelError

WEIGHTS = Path(__file__).resolve().parent / "weights" / "metric.pt"
PLAN_CHANNELS = 3


def encode_plan(index_image: torch.Tensor) -> torch.Tensor:
    """Index image F (B, 1, H, W) -> (B, 3, H, W): occupancy, scaled index, edges (see module doc)."""
    occupancy = index_image.clamp(0.0, 1.0)
    scale = index_image.detach().flatten(1).amax(dim=1).clamp(min=1.0).view(-1, 1, 1, 1)
    scaled = index_image / scale
    du = (index_image[..., :, 1:] - index_image[..., :, :-1]).abs()
    dv = (index_image[..., 1:, :] - index_image[..., :-1, :]).abs()
    du = nnf.pad(du, (0, 1, 0, 0))
    dv = nnf.pad(dv, (0, 0, 0, 1))
    edges = torch.tanh(du + dv)
    return torch.cat([occupancy, scaled, edges], dim=1)


def prepare_density(density: torch.Tensor) -> torch.Tensor:
    """The networks' view of a density map in [0, 1]: its square root, which lifts faint walls."""
    return density.clamp(0.0, 1.0).sqrt()


def _block(c_in: int, c_out: int) -> nn.Sequential:
    return nn.Sequential(
        nn.Conv2d(c_in, c_out, 3, stride=2, padding=1, bias=False),
        nn.BatchNorm2d(c_out),
        nn.ReLU(inplace=True),
        nn.Conv2d(c_out, c_out, 3, padding=1, bias=False),
        nn.BatchNorm2d(c_out),
        nn.ReLU(inplace=True),
    )


def check_inputs(maps: torch.Tensor, index_image: torch.Tensor, channels: int) -> None:
    """InputError unless ``maps`` is (B, channels, H, W) and ``index_image`` (B, 1, H, W)."""
    if (
        maps.dim() != 4
        or index_image.dim() != 4
        or maps.shape[1] != channels
        or index_image.shape[1] != 1
        or maps.shape[0] != index_image.shape[0]
        or maps.shape[2:] != index_image.shape[2:]
    ):
        hint = " (evidence weights: call through models.metric.EvidenceMetric)" if channels > 1 else ""
        raise InputError(
            f"metric network wants maps (B, {channels}, H, W) and an index image (B, 1, H, W), "
            f"got {tuple(maps.shape)} and {tuple(index_image.shape)}{hint}"
        )


class MetricNetwork(nn.Module):
    """f(I, F(P)) -> predicted IoU in [0, 1]; forward(maps (B,C,H,W), index_image (B,1,H,W)) -> (B,).

    ``maps``: the density map (C = 1) or the evidence channels (C = ``evidence_channels``, see module doc).
    """

    arch = "global"

    def __init__(self, width: int = 16, evidence_channels: int = 1, metres_per_pixel: float | None = None) -> None:
        super().__init__()
        self.width = width
        self.evidence_channels = evidence_channels
        self.metres_per_pixel = metres_per_pixel
        chans = [evidence_channels + PLAN_CHANNELS, width, 2 * width, 4 * width, 4 * width, 8 * width]
        self.features = nn.Sequential(*[_block(a, b) for a, b in zip(chans[:-1], chans[1:], strict=True)])
        self.head = nn.Sequential(nn.Linear(2 * chans[-1], 4 * width), nn.ReLU(inplace=True), nn.Linear(4 * width, 1))

    def scene_metric(self, evidence) -> EvidenceMetric | None:
        """The pipeline's ``SceneMetric`` on the map's ``evidence`` (None for a density-only network)."""
        return EvidenceMetric(self, evidence) if self.evidence_channels > 1 else None

    def forward(self, maps: torch.Tensor, index_image: torch.Tensor) -> torch.Tensor:
        c = self.evidence_channels
        check_inputs(maps, index_image, c)
        maps = prepare_density(maps) if c == 1 else maps.clamp(0.0, 1.0)
        x = torch.cat([maps, encode_plan(index_image)], dim=1)
        x = self.features(x)
        pooled = torch.cat([x.mean(dim=(2, 3)), x.amax(dim=(2, 3))], dim=1)
        return torch.sigmoid(self.head(pooled)).squeeze(1)


ROOM_STRIDE = 4  # the room stream's feature resolution: 1/4 of the working resolution
MIN_ROOM_AREA = 1.0  # px at the working resolution: smaller index masks are no room (boundary blends of F)


def room_masks(index_image: torch.Tensor, min_area: float = MIN_ROOM_AREA) -> tuple[torch.Tensor, torch.Tensor]:
    """Soft per-room masks (R, H, W) decoded from one F (H, W): m_i = relu(1 - |F - i|), i = 1..round(max F),
    kept when their area exceeds ``min_area``, and their indices i (R,); differentiable w.r.t. F (R is not)."""
    top = int(round(float(index_image.detach().max()))) if index_image.numel() else 0
    if top < 1:
        return index_image.new_zeros((0, *index_image.shape)), torch.zeros(0, dtype=torch.long)
    labels = torch.arange(1, top + 1, device=index_image.device, dtype=index_image.dtype).view(-1, 1, 1)
    masks = torch.relu(1.0 - (index_image[None] - labels).abs())
    keep = masks.detach().flatten(1).sum(1) > min_area
    return masks[keep], torch.nonzero(keep.cpu()).flatten() + 1


ROOM_EVIDENCE = 7  # per-room evidence features (``room_evidence``)
BOX_LEVEL = 0.02  # a room's box holds its mask above this (soft F leaves faint values of index 1 everywhere)
CORE_PX = 3  # px at the working resolution: a room's core lies this far inside its outline (clear of its own walls)


def _dilate(masks: torch.Tensor | np.ndarray, radius: int) -> torch.Tensor | np.ndarray:
    """Grey dilation of masks (H, W) by a (2 radius + 1)^2 square: two 1-D max pools on tensors (differentiable),
    OpenCV on arrays (the same values; borders add nothing either way)."""
    k = 2 * radius + 1
    if isinstance(masks, np.ndarray):
        return cv2.dilate(masks, np.ones((k, k), np.uint8))
    rows = nnf.max_pool2d(masks[None, None], (1, k), stride=1, padding=(0, radius))
    return nnf.max_pool2d(rows, (k, 1), stride=1, padding=(radius, 0))[0, 0]


def _erode(masks: torch.Tensor | np.ndarray, radius: int) -> torch.Tensor | np.ndarray:
    return -_dilate(-masks, radius)


def _share(weights, values):
    """Mean of ``values`` (H, W) weighted by ``weights`` (H, W)."""
    return (weights * values).sum() / (weights.sum() + 1e-3)


def room_evidence(masks: torch.Tensor, maps: torch.Tensor) -> torch.Tensor:
    """Per-room evidence at the working resolution (R, ``ROOM_EVIDENCE``) of soft room masks (R, H, W) on the
    evidence channels (C, H, W) (``models.segmenter.CHANNELS``); differentiable w.r.t. the masks when they
    require a gradient (refinement), computed with OpenCV otherwise (training: the same values, faster).

    Merged rooms show walls in their core, a room split off across open floor a border without walls and free
    space just outside it: wall share of the core (``CORE_PX`` inside the outline), the core's wall and virtual
    wall lengths per room side (sqrt of its area), the border band's share on walls or virtual walls (within
    2 px), the ring just outside: free space without walls, and the room's and its core's free-space share.
    Each room is read in its own box.
    """
    with torch.no_grad():
        wall, interior, virtual = maps[1], maps[2], maps[3]
        structure = _dilate(torch.maximum(wall, virtual).cpu().numpy(), 2)
        evidence = [x.cpu().numpy() for x in (wall, interior, virtual)]
    wall, interior, virtual = evidence
    open_floor = interior * (1.0 - structure)
    differentiable = masks.requires_grad
    boxes = (masks.detach() > BOX_LEVEL).cpu().numpy()
    values = masks if differentiable else masks.detach().cpu().numpy()
    as_tensor = (lambda x: torch.from_numpy(x).to(masks)) if differentiable else (lambda x: x)
    margin = CORE_PX + 1
    h, w = masks.shape[-2:]
    rows = []
    for mask, box in zip(values, boxes, strict=True):
        vs, us = np.nonzero(box)
        if len(vs) == 0:
            rows.append(masks.new_zeros(ROOM_EVIDENCE) if differentiable else np.zeros(ROOM_EVIDENCE, np.float32))
            continue
        crop = (
            slice(max(0, vs.min() - margin), min(h, vs.max() + margin + 1)),
            slice(max(0, us.min() - margin), min(w, us.max() + margin + 1)),
        )
        m = mask[crop]
        core = _erode(m, CORE_PX)
        border = m - _erode(m, 1)
        ring = _dilate(m, 3) - m
        wall_c, interior_c = as_tensor(wall[crop]), as_tensor(interior[crop])
        side = m.sum() ** 0.5 + 1.0
        features = [
            _share(core, wall_c),
            (core * wall_c).sum() / side,
            (core * as_tensor(virtual[crop])).sum() / side,
            _share(border, as_tensor(structure[crop])),
            _share(ring, as_tensor(open_floor[crop])),
            _share(m, interior_c),
            _share(core, interior_c),
        ]
        rows.append(torch.stack(features) if differentiable else np.array(features, np.float32))
    if not rows:
        return masks.new_zeros((0, ROOM_EVIDENCE))
    return torch.stack(rows) if differentiable else torch.from_numpy(np.stack(rows)).to(masks)


def _conv(c_in: int, c_out: int, dilation: int = 1) -> nn.Sequential:
    return nn.Sequential(
        nn.Conv2d(c_in, c_out, 3, padding=dilation, dilation=dilation, bias=False),
        nn.BatchNorm2d(c_out),
        nn.ReLU(inplace=True),
    )


class RoomMetricNetwork(nn.Module):
    """f(I, F(P)) as the target is built: sum over rooms of a predicted matched IoU / max(#gt, #rooms).

    - evidence encoder (maps only, 5 stride-2 blocks) with a feature pyramid summed at 1/4 resolution: E;
    - plan stream at 1/4: E with F's occupancy and edges (``encode_plan``), three dilated convs: P;
    - rooms decoded from F (``room_masks``); per room: P averaged and max-pooled inside the room, averaged on
      a ring just outside it, P's scene average and the room's log area -> MLP -> q_i, the room's matched IoU,
      and e_i, whether it is a room of the plan (F sums overlapping rooms: an overlap strip decodes as another
      index, which is no room);
    - ``interior_pool`` (the shipped weights): also P averaged and max-pooled on the room's interior (its mask
      eroded by one feature cell, away from its own outline) and averaged on its border band (mask - interior):
      a wall crossing the interior marks rooms merged across it, a border without a wall a room split off;
    - ``room_evidence``: also the room's evidence features at the working resolution (``room_evidence``: walls
      in its core, walls along its border, open floor beyond it);
    - a counting head on P (softplus density, summed over the map) predicts the ground-truth rooms the plan
      leaves unmatched, u = max(0, #gt - R);
    - f = sum_i q_i e_i / (sum_i e_i + u) in [0, 1], as the target sum of matched IoUs / max(#gt, R).
      Symmetric in the rooms (invariant to the order of indices), any map size, differentiable w.r.t. F;
      E does not depend on F (``EvidenceMetric`` caches it per window).
    """

    arch = "rooms"

    def __init__(
        self,
        width: int = 16,
        evidence_channels: int = 4,
        metres_per_pixel: float | None = None,
        interior_pool: bool = False,
        room_evidence: bool = False,
    ) -> None:
        super().__init__()
        self.width = width
        self.evidence_channels = evidence_channels
        self.metres_per_pixel = metres_per_pixel
        self.interior_pool = interior_pool
        self.room_evidence = room_evidence
        w, d = width, 2 * width
        chans = [evidence_channels, w, 2 * w, 4 * w, 4 * w, 4 * w]
        self.encoder = nn.ModuleList([_block(a, b) for a, b in zip(chans[:-1], chans[1:], strict=True)])
        self.lateral = nn.ModuleList([nn.Conv2d(c, d, 1) for c in chans[2:]])
        self.count = nn.Conv2d(d, 1, 1)
        nn.init.constant_(self.count.bias, -8.0)
        self.plan = nn.Sequential(_conv(d + 2, d), _conv(d, d, 2), _conv(d, d, 4))
        self.room_head = nn.Sequential(
            nn.Linear((7 if interior_pool else 4) * d + 1 + (ROOM_EVIDENCE if room_evidence else 0), 2 * d),
            nn.ReLU(inplace=True),
            nn.Linear(2 * d, d),
            nn.ReLU(inplace=True),
            nn.Linear(d, 2),
        )

    def scene_metric(self, evidence) -> EvidenceMetric:
        """The pipeline's ``SceneMetric`` on the map's ``evidence``."""
        return EvidenceMetric(self, evidence)

    def encode(self, maps: torch.Tensor) -> torch.Tensor:
        """Evidence features E (B, 2 width, ceil(H/4), ceil(W/4)) of maps."""
        x = maps.clamp(0.0, 1.0)
        levels = []
        for i, block in enumerate(self.encoder):
            x = block(x)
            if i >= 1:
                levels.append(x)
        size = levels[0].shape[-2:]
        features = self.lateral[0](levels[0])
        for lateral, level in zip(self.lateral[1:], levels[1:], strict=True):
            features = features + nnf.interpolate(lateral(level), size=size, mode="bilinear", align_corners=False)
        return torch.relu(features)

    def parts(
        self,
        features: torch.Tensor,
        index_image: torch.Tensor,
        sizes: list[tuple[int, int]] | None = None,
        maps: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, list[tuple[torch.Tensor, torch.Tensor, torch.Tensor]], torch.Tensor]:
        """(f (B,), per example the decoded rooms' indices i, predicted matched IoUs q_i and room probabilities
        e_i (each (R_b,)), the predicted denominator sum e_i + u (B,)) on evidence features E (``encode``).

        ``sizes``: each example's own (h, w) when the batch is zero-padded (its rooms and count are read there);
        ``maps``: the evidence channels (B, C, H, W) of F's size, needed with ``room_evidence``.
        """
        if self.room_evidence and (maps is None or maps.shape[-2:] != index_image.shape[-2:]):
            raise InputError("this metric network reads the evidence maps beside F: pass maps of F's size")
        size = features.shape[-2:]
        plan = encode_plan(index_image)
        plan_small = nnf.adaptive_avg_pool2d(torch.cat([plan[:, :1], plan[:, 2:]], dim=1), size)
        p = self.plan(torch.cat([features, plan_small], dim=1))
        density = nnf.softplus(self.count(p))
        scores, rooms, counts = [], [], []
        for b in range(index_image.shape[0]):
            h, w = sizes[b] if sizes is not None else index_image.shape[-2:]
            hs, ws = -(-h // ROOM_STRIDE), -(-w // ROOM_STRIDE)
            unmatched = density[b, 0, :hs, :ws].sum()
            pb = p[b, :, :hs, :ws]
            masks, labels = room_masks(index_image[b, 0, :h, :w])
            if len(masks) == 0:
                scores.append(index_image[b].sum() * 0.0)
                rooms.append((labels, index_image.new_zeros(0), index_image.new_zeros(0)))
                counts.append(unmatched)
                continue
            area = masks.flatten(1).sum(1)
            small = nnf.adaptive_avg_pool2d(masks[:, None], (hs, ws))
            ring = torch.relu(nnf.max_pool2d(small, 3, stride=1, padding=1) - small)
            inside = (small * pb[None]).flatten(2).sum(2) / (small.flatten(2).sum(2) + 1e-3)
            peak = (small * pb[None]).flatten(2).amax(2)
            around = (ring * pb[None]).flatten(2).sum(2) / (ring.flatten(2).sum(2) + 1e-3)
            scene = pb.mean(dim=(1, 2)).expand(len(masks), -1)
            pooled = [inside, peak, around, scene]
            if self.interior_pool:
                interior = -nnf.max_pool2d(-small, 3, stride=1, padding=1)
                border = small - interior
                pooled += [
                    (interior * pb[None]).flatten(2).sum(2) / (interior.flatten(2).sum(2) + 1e-3),
                    (interior * pb[None]).flatten(2).amax(2),
                    (border * pb[None]).flatten(2).sum(2) / (border.flatten(2).sum(2) + 1e-3),
                ]
            if self.room_evidence:
                pooled.append(room_evidence(masks, maps[b, :, :h, :w].clamp(0.0, 1.0)))  # type: ignore[index]
            x = torch.cat([*pooled, torch.log1p(area)[:, None] / 8.0], dim=1)
            q, e = torch.sigmoid(self.room_head(x)).unbind(1)
            denominator = unmatched + e.sum()
            scores.append((q * e).sum() / (denominator + 1e-3))
            rooms.append((labels, q, e))
            counts.append(denominator)
        return torch.stack(scores), rooms, torch.stack(counts)

    def forward(self, maps: torch.Tensor, index_image: torch.Tensor) -> torch.Tensor:
        check_inputs(maps, index_image, self.evidence_channels)
        return self.parts(self.encode(maps), index_image, maps=maps)[0]


def resample_index(index_image: torch.Tensor, size: tuple[int, int]) -> torch.Tensor:
    """F (B, 1, H, W) at ``size`` (area averaging when shrinking, bilinear when growing), differentiable."""
    if tuple(index_image.shape[-2:]) == tuple(size):
        return index_image
    if size[0] <= index_image.shape[-2] and size[1] <= index_image.shape[-1]:
        return nnf.interpolate(index_image, size=size, mode="area")
    return nnf.interpolate(index_image, size=size, mode="bilinear", align_corners=False)


class EvidenceMetric:
    """The pipeline's ``SceneMetric`` for an evidence network: holds the map's ``Evidence``.

    ``metric(density, index_image, window)`` (the ``SceneMetric`` call; ``density`` is ignored, the
    evidence is used instead) crops the evidence channels at ``window`` (u0, v0, u1, v1) of the full map,
    resamples them and F to the network's working resolution and returns f as a scalar tensor.
    """

    def __init__(self, network: MetricNetwork, evidence, device: torch.device | str | None = None) -> None:
        from models.segmenter import evidence_channels

        self.network = network
        self.device = device if device is not None else next(network.parameters()).device
        self.channels = evidence_channels(evidence)
        work = network.metres_per_pixel or evidence.metres_per_pixel
        self.scale = evidence.metres_per_pixel / work
        self._cache: dict[tuple, torch.Tensor] = {}

    def maps(self, window: tuple[int, int, int, int]) -> torch.Tensor:
        """The network's map input (1, C, h, w) for ``window`` at the working resolution (cached)."""
        if window not in self._cache:
            from models.segmenter import resample

            u0, v0, u1, v1 = window
            crop = np.ascontiguousarray(self.channels[:, v0:v1, u0:u1])
            maps = resample(crop, self.scale) if crop.shape[1] >= 8 and crop.shape[2] >= 8 else crop
            if len(self._cache) > 64:
                self._cache.clear()
            self._cache[window] = torch.from_numpy(np.ascontiguousarray(maps))[None].to(self.device)
        return self._cache[window]

    def encoded(self, window: tuple[int, int, int, int]) -> torch.Tensor:
        """A room network's evidence features of ``window`` (they do not depend on F; cached, no gradient)."""
        key = ("encoded", *window)
        if key not in self._cache:
            maps = self.maps(window)
            with torch.no_grad():
                self._cache[key] = self.network.encode(maps)  # type: ignore[assignment]
        return self._cache[key]  # type: ignore[return-value]

    def __call__(self, density: torch.Tensor, index_image: torch.Tensor, window: tuple[int, int, int, int]):
        window = tuple(int(x) for x in window)
        maps = self.maps(window)
        index = resample_index(index_image[None, None].to(maps.dtype), tuple(maps.shape[-2:]))
        if isinstance(self.network, RoomMetricNetwork) and not self.network.training:
            return self.network.parts(self.encoded(window), index, maps=maps)[0][0]
        return self.network(maps, index)[0]


def load_metric_network(device: torch.device | str | None = None, path: Path | None = None) -> MetricNetwork:
    """The shipped metric network in eval mode on ``device`` (default: CUDA if present), loaded once per process."""
    return load_network("metric", Path(path) if path is not None else WEIGHTS, _build_metric, device)  # type: ignore[return-value]


def _build_metric(checkpoint: dict) -> MetricNetwork | RoomMetricNetwork:
    config = dict(checkpoint.get("config", {}))
    arch = config.pop("arch", "global")
    if arch not in ARCHS:
        raise ModelError(f"unknown metric network architecture {arch!r} (known: {', '.join(ARCHS)})")
    return ARCHS[arch](**config)


ARCHS: dict[str, type[nn.Module]] = {"global": MetricNetwork, "rooms": RoomMetricNetwork}
