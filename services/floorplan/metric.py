"""The metric f(I, F(P)) of MonteFloor's scene loss (paper l.358): how well a floor plan fits the map.

The paper trains a network to predict the IoU of a plan against the ground truth from the density
map I and the index image F(P) = sum_i i R(P_i). Anything with the ``SceneMetric`` signature can
play that role: ``NetworkMetric`` wraps the learned network (``models.metric.MetricNetwork``),
``ClassicalMetric`` is the stand-in that needs no training.

ClassicalMetric (documented stand-in, not the paper's network). From the evidence of the map it
scores a plan by two IoU-like terms in [0, 1]:

- region agreement: the soft IoU between the rooms' occupancy clamp(F, 0, 1) and the interior
  evidence E (free floor, small clutter holes filled, and in a scan the first wall pixel off it: the wall
  points lie on the wall's face, and a room runs up to that face). Covering walls or unscanned space, or
  missing free floor, lowers it; a covered wall pixel (beyond the face) counts ``1 + gamma`` times in the
  union, so a room drawn across the wall between two rooms pays for it. Its gradient pushes each edge outward
  over free floor and stops it at walls (a region-based active contour);
- boundary agreement: the mean blurred wall evidence under the soft room outlines tanh(|dF/du|) and
  tanh(|dF/dv|), each read between the two pixels it parts (``edge_mean``), i.e. "edges lie on walls,
  corners on wall corners". It separates a room split in two (the split line crosses free floor) from
  the true room, and pulls edges onto walls: in a scan onto the wall faces (``face_evidence``), in an
  occupancy map onto the drawn walls (``Evidence.wall_soft``).

f = (1 - beta) * region + beta * boundary - rho * necked - rho_walls * inner_walls, two shape checks
without gradient (``shape_penalties``): rooms that an erosion by half a wide opening splits into
lobes, and walls inside a room's interior that part it (floor on both sides). Two rooms joined
through a door explain the free floor about as well as the rooms apart; these priors tell them apart
(the learned network would learn them from data). It behaves like an IoU (1 for a plan whose rooms exactly
fill the free floor and whose outlines all lie on walls) but it is *not* a learned estimate of the
IoU against a ground truth: it cannot know about rooms the scan does not show.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import cv2
import numpy as np
import torch
from scipy import ndimage

from services.errors import InputError
from services.floorplan.evidence import Evidence

Window = tuple[int, int, int, int]  # (u0, v0, u1, v1) pixels, end-exclusive


class SceneMetric(Protocol):
    """f(I, F(P)) -> predicted IoU (scalar tensor in [0, 1]), differentiable w.r.t. ``index_image``.

    ``density`` and ``index_image`` are (h, w) crops of the map at ``window`` of the full map.
    """

    def __call__(self, density: torch.Tensor, index_image: torch.Tensor, window: Window) -> torch.Tensor: ...


def soft_edges(image: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """The soft outlines of an (h, w) image: tanh(|d/du|), (h, w - 1), and tanh(|d/dv|), (h - 1, w), each
    on the half-pixel grid between the two pixels whose difference it takes (forward differences)."""
    return torch.tanh((image[:, 1:] - image[:, :-1]).abs()), torch.tanh((image[1:, :] - image[:-1, :]).abs())


def between_pixels(image: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """An (h, w) image on the half-pixel grids of ``soft_edges``: the means of horizontal neighbours, (h, w - 1),
    and of vertical neighbours, (h - 1, w)."""
    return 0.5 * (image[:, 1:] + image[:, :-1]), 0.5 * (image[1:, :] + image[:-1, :])


def edge_mean(edges: tuple[torch.Tensor, torch.Tensor], between: tuple[torch.Tensor, torch.Tensor]) -> torch.Tensor:
    """The mean of an image under ``soft_edges``, each edge reading the image between the two pixels it parts
    (``between``: the image's ``between_pixels``), not half a pixel to their left or above."""
    (du, dv), (across_u, across_v) = edges, between
    return ((du * across_u).sum() + (dv * across_v).sum()) / (du.sum() + dv.sum()).clamp(min=1e-6)


def one_lobe(mask: np.ndarray, kernel_px: int) -> bool:
    """Whether an erosion of a uint8 mask by a kernel ``kernel_px`` wide leaves at most one lobe (besides a few
    pixels at acute tips), known without eroding: its largest region is convex up to its pixel staircase (no
    convexity defect deeper than a pixel) and has no holes, and its other regions (where the soft boundaries of
    F pass through this room's index) are each narrower than the kernel, so the erosion removes them."""
    contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    if not contours:
        return True
    outline = max(contours, key=cv2.contourArea)
    if any(min(cv2.boundingRect(c)[2:]) >= kernel_px for c in contours if c is not outline):
        return False
    try:
        defects = cv2.convexityDefects(outline, cv2.convexHull(outline, returnPoints=False))
    except cv2.error:  # a self-touching outline
        return False
    if defects is not None and defects[:, 0, 3].max() > 256:  # depths in 1/256 px
        return False
    filled = cv2.drawContours(np.zeros_like(mask), [outline], -1, 1, thickness=-1)
    return not bool((filled > mask).any())


def room_side(interior: np.ndarray, wall: np.ndarray, face_px: int) -> np.ndarray:
    """``interior`` (H, W) bool grown by ``face_px`` pixels into ``wall`` (H, W) bool: the wall pixels next to
    the floor hold the wall's face, where a room's outline lies (Structured3D's convention); 0: ``interior``.
    A wall with floor within ``face_px`` on both sides of a pixel (along a row or a column) stays wall: there it
    is the whole wall between two rooms, not one room's face."""
    if face_px <= 0:
        return interior.copy()
    kernel = np.ones((2 * face_px + 1, 2 * face_px + 1), np.uint8)
    floor = interior.astype(np.uint8)
    thin = between_floor(floor, face_px)
    return interior | (wall & (cv2.dilate(floor, kernel) > 0) & ~thin)


def between_floor(floor: np.ndarray, reach_px: int) -> np.ndarray:
    """(H, W) bool: the pixels with ``floor`` (H, W) uint8 within ``reach_px`` pixels on both sides, along
    a row (left and right) or a column (above and below)."""
    reach = reach_px + 1
    left = cv2.dilate(floor, np.ones((1, reach), np.uint8), anchor=(reach - 1, 0)) > 0
    right = cv2.dilate(floor, np.ones((1, reach), np.uint8), anchor=(0, 0)) > 0
    above = cv2.dilate(floor, np.ones((reach, 1), np.uint8), anchor=(0, reach - 1)) > 0
    below = cv2.dilate(floor, np.ones((reach, 1), np.uint8), anchor=(0, 0)) > 0
    return (left & right) | (above & below)


def face_evidence(evidence: Evidence, blur_px: float, virtual_weight: float) -> np.ndarray:
    """Boundary evidence of a scan, (H, W) in [0, 1]: its wall faces (the wall pixels 8-connected to
    ``evidence.interior``, where the wall points lie) and its virtual walls at ``virtual_weight``, blurred by a
    Gaussian of ``blur_px`` sigma (at least 0.5 px) and scaled so that a straight one-pixel face reads 1 (clipped
    at 1). An outline reads it highest through a face pixel's centre, the face's expected place; the blurred whole
    wall (``Evidence.wall_soft``) peaks on the wall's centre line and pulls outlines into the wall."""
    near_floor = cv2.dilate(evidence.interior.astype(np.uint8), np.ones((3, 3), np.uint8)) > 0
    faces = (evidence.wall & near_floor).astype(np.float32)
    if evidence.virtual is not None:
        faces = np.maximum(faces, virtual_weight * evidence.virtual.astype(np.float32))
    sigma = max(blur_px, 0.5)
    line = np.zeros((1, 8 * int(np.ceil(sigma)) + 1), np.float32)  # one row of an endless vertical line
    line[0, line.shape[1] // 2] = 1.0
    peak = float(cv2.GaussianBlur(line, (0, 0), sigma).max())
    return np.minimum(cv2.GaussianBlur(faces, (0, 0), sigma) / peak, 1.0)


def room_mask(rings: list[np.ndarray], shape: tuple[int, int]) -> tuple[np.ndarray, tuple[slice, slice]]:
    """A room's filled pixel rings (exterior first, holes even-odd) as a uint8 mask over its box grown by 2 px
    and clipped to ``shape`` (H, W), with the box's (rows, cols) slices of the map."""
    h, w = shape
    pts = [np.round(r).astype(np.int32) for r in rings]
    lo = np.clip(np.min(pts[0], axis=0) - 2, 0, [w - 1, h - 1])
    hi = np.clip(np.max(pts[0], axis=0) + 3, 1, [w, h])
    mask = np.zeros((hi[1] - lo[1], hi[0] - lo[0]), np.uint8)
    cv2.fillPoly(mask, [p - lo for p in pts], 1)
    return mask, (slice(lo[1], hi[1]), slice(lo[0], hi[0]))


@dataclass
class ClassicalMetric:
    """The classical stand-in for the metric network (module docstring); ``beta`` weighs the boundary term."""

    evidence: Evidence
    beta: float = 0.5
    gamma: float = 4.0
    rho: float = 0.15
    rho_walls: float = 1.0  # a wall inside a room is strong evidence of two rooms (0.5 merged rooms across short walls)
    inner_m: float = 0.1
    inner_sides_m: float = 0.5  # ... with the room's floor this close on both sides (shape_penalties)
    virtual_inner_m: float = 0.3
    neck_m: float = 1.3
    lobe_m2: float = 0.5
    face_px: int = 1  # wall pixels off the free floor that hold the wall's face (room side; ``Evidence.faces``)
    face_blur_px: float = 1.0  # blur (sigma) of the scan's wall faces that the boundary term reads (``face_evidence``)
    virtual_face: float = 0.5  # ... and the weight of its virtual walls there (``EvidenceConfig.virtual_wall``)
    device: torch.device | str = "cpu"

    def __post_init__(self) -> None:
        ev = self.evidence
        faces = ev.faces and self.face_px > 0
        self._room_side = room_side(ev.interior, ev.wall, self.face_px if faces else 0)
        self._interior = torch.as_tensor(self._room_side, dtype=torch.float32, device=self.device)
        boundary = face_evidence(ev, self.face_blur_px, self.virtual_face) if faces else ev.wall_soft
        # The boundary evidence on the half-pixel grids of the soft outlines (``between_pixels``), once per map.
        self._boundary = between_pixels(torch.as_tensor(boundary, dtype=torch.float32, device=self.device))
        real = ev.wall & ~ev.interior
        virtual = ev.virtual if ev.virtual is not None else np.zeros_like(real)
        self._real_np = real.astype(np.uint8)
        self._virtual_np = (virtual & ~real).astype(np.uint8)
        blocked = (ev.wall & ~self._room_side).astype(np.uint8) | self._virtual_np
        self._blocked = torch.as_tensor(blocked, dtype=torch.float32, device=self.device)

    def region(self, occupancy: torch.Tensor, window: Window) -> torch.Tensor:
        u0, v0, u1, v1 = window
        interior, blocked = self._interior[v0:v1, u0:u1], self._blocked[v0:v1, u0:u1]
        interior = interior.to(occupancy)
        inter = (occupancy * interior).sum()
        union = interior.sum() + (occupancy * (1.0 - interior + self.gamma * blocked.to(occupancy))).sum()
        return inter / union.clamp(min=1.0)

    def boundary(self, edges: tuple[torch.Tensor, torch.Tensor], window: Window) -> torch.Tensor:
        u0, v0, u1, v1 = window
        across_u, across_v = self._boundary
        return edge_mean(edges, (across_u[v0:v1, u0 : u1 - 1].to(edges[0]), across_v[v0 : v1 - 1, u0:u1].to(edges[0])))

    def shape_penalties(self, index_image: torch.Tensor, window: Window) -> tuple[float, float]:
        """Two no-gradient room-shape checks on the hard labels of F, each a mean over rooms in [0, 1]:

        - necked: the room falls apart into several lobes of at least ``lobe_m2`` when eroded by
          ``neck_m / 2`` (rooms joined through a door or an opening up to ``neck_m`` wide; 1.3 m
          scored best of 0.9 / 1.3 / 1.6 on s3d-like and s3d-plans);
        - inner walls: wall pixels (not clutter) strictly inside the room (eroded by ``inner_m``; for the
          virtual walls across openings by ``virtual_inner_m``, as they are placed at a wall's end face
          while the segments meet on its centre line) per pixel of its outline, capped at 1 (a room
          drawn across the wall between two rooms). A real wall pixel counts only with the room's floor
          within ``inner_sides_m`` on both sides (``between_floor``, in the eroded room): a wall that parts
          the room, not the room's own wall that an outline a few pixels off takes in along a whole side.
        """
        labels = np.rint(index_image.detach().cpu().numpy()).astype(np.int32)
        count = int(labels.max(initial=0))
        if count == 0:
            return 0.0, 0.0
        u0, v0, u1, v1 = window
        real = self._real_np[v0:v1, u0:u1]
        virtual = self._virtual_np[v0:v1, u0:u1]
        interior = self.evidence.interior[v0:v1, u0:u1]
        has_virtual = bool(virtual.any())
        mpp = self.evidence.metres_per_pixel
        radius = max(1, int(round(self.neck_m / 2 / mpp)))
        neck = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * radius + 1, 2 * radius + 1))
        r_in = max(2, int(round(self.inner_m / mpp)))
        inner = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r_in + 1, 2 * r_in + 1))
        r_virtual = max(r_in, int(round(self.virtual_inner_m / mpp)))
        inner_virtual = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r_virtual + 1, 2 * r_virtual + 1))
        reach = max(1, int(round(self.inner_sides_m / mpp)))
        min_lobe = self.lobe_m2 / mpp**2
        # Each room is eroded in its box grown by the largest kernel radius (clipped to the window): inside it the
        # erosions equal those of the whole window, at a fraction of the cost (the floor test reads the room only).
        pad = max(radius, r_virtual) + 1
        h, w = labels.shape
        necked = walls = 0.0
        for k, box in enumerate(ndimage.find_objects(np.clip(labels, 0, None)), start=1):
            if box is None:
                continue
            rows = slice(max(0, box[0].start - pad), min(h, box[0].stop + pad))
            cols = slice(max(0, box[1].start - pad), min(w, box[1].stop + pad))
            mask = (labels[rows, cols] == k).astype(np.uint8)
            area = int(mask.sum())
            core = cv2.erode(mask, inner)
            walled = core * real[rows, cols]
            inside = 0
            if walled.any():  # most rooms hold none: skip the floor test
                floor = core * interior[rows, cols]
                inside = int((walled * between_floor(floor, reach)).sum())
            if has_virtual:
                inside += int((cv2.erode(mask, inner_virtual) * virtual[rows, cols]).sum())
            outline = area - int(cv2.erode(mask, np.ones((3, 3), np.uint8)).sum())
            walls += min(1.0, inside / max(outline, 1))
            if area >= 2 * min_lobe and not one_lobe(mask, 2 * radius + 1):
                _, _, stats, _ = cv2.connectedComponentsWithStats(cv2.erode(mask, neck), connectivity=4)
                necked += float(int((stats[1:, cv2.CC_STAT_AREA] >= min_lobe).sum()) > 1)
        return necked / count, walls / count

    def __call__(self, density: torch.Tensor, index_image: torch.Tensor, window: Window) -> torch.Tensor:
        occupancy = index_image.clamp(0.0, 1.0)
        edges = soft_edges(index_image)
        f = (1.0 - self.beta) * self.region(occupancy, window) + self.beta * self.boundary(edges, window)
        if self.rho or self.rho_walls:
            necked, walls = self.shape_penalties(index_image, window)
            f = f - self.rho * necked - self.rho_walls * walls
        return f

    def room_scores(self, rooms: list[list[np.ndarray]]) -> list[float]:
        """Each room's own fit in [0, 1]: (1 - beta) * share of its area on interior evidence (with the wall
        faces, as the region term) + beta * its outline's mean wall evidence, read by ``edge_mean`` on the whole
        blurred wall (``Evidence.wall_soft``: the scale post-processing's ``min_score`` is set on); ``rooms``: per
        room its pixel rings (exterior first)."""
        interior = self._room_side
        wall = self.evidence.wall_soft
        h, w = interior.shape
        out = []
        for rings in rooms:
            mask, crop = room_mask(rings, (h, w))
            area = float(mask.sum())
            if area <= 0:
                out.append(0.0)
                continue
            precision = float((mask * interior[crop]).sum()) / area
            edges = soft_edges(torch.as_tensor(mask, dtype=torch.float32))
            bound = float(edge_mean(edges, between_pixels(torch.as_tensor(wall[crop]))))
            out.append((1.0 - self.beta) * precision + self.beta * bound)
        return out


def seen_ratios(rooms: list[list[np.ndarray]], seen: np.ndarray | None) -> list[float]:
    """Per room, the share of its pixels (one pixel in from its outline) where the scan holds floor or ceiling
    points, over the same share of all ``rooms`` together: about 1 for rooms scanned like the rest, near 0 for
    spaces the scanner never saw (wall cavities, shafts, floor outside); ``rooms``: per room its pixel rings
    (exterior first); ``seen`` (H, W) bool, ``Evidence.seen``; all 1.0 without it."""
    if seen is None or not rooms:
        return [1.0] * len(rooms)
    counts = []
    for rings in rooms:
        mask, crop = room_mask(rings, seen.shape)
        inner = cv2.erode(mask, np.ones((3, 3), np.uint8)) > 0
        counts.append((int(seen[crop][inner].sum()), int(inner.sum())))
    total_seen, total = sum(c[0] for c in counts), sum(c[1] for c in counts)
    if total_seen == 0:
        return [1.0] * len(rooms)
    reference = total_seen / total
    return [(s / n) / reference if n else 1.0 for s, n in counts]  # no pixel to judge by: no evidence


@dataclass
class NetworkMetric:
    """Adapter of a learned metric network: a density-only one is called as forward(density (B,1,H,W),
    index (B,1,H,W)) -> (B,); one that reads the evidence gives its own metric for the map's evidence
    (``network.scene_metric(evidence)``), so it needs ``bind`` first (the pipeline binds it)."""

    network: torch.nn.Module
    evidence: Evidence | None = None

    def __post_init__(self) -> None:
        make = getattr(self.network, "scene_metric", None)
        self._scene = make(self.evidence) if make is not None and self.evidence is not None else None
        self._needs_evidence = getattr(self.network, "evidence_channels", 1) > 1

    def bind(self, evidence: Evidence) -> NetworkMetric:
        """This metric on the map of ``evidence``."""
        return NetworkMetric(self.network, evidence)

    def __call__(self, density: torch.Tensor, index_image: torch.Tensor, window: Window) -> torch.Tensor:
        if self._scene is not None:
            return self._scene(density, index_image, window)
        if self._needs_evidence:
            raise InputError("this metric network reads the map's evidence: call NetworkMetric.bind(evidence) first")
        return self.network(density[None, None], index_image[None, None])[0]
