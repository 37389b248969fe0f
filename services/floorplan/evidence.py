"""Wall and free-space evidence read off a top-view density (or occupancy) map.

Every later stage of MonteFloor looks at the scene through these maps: the classical segmenter
cuts the free space into rooms, and the classical metric (``metric.py``) asks whether room
boundaries lie on walls and room interiors on free space. Lengths are given in metres and turned
into pixels with the map's resolution, so the same settings work at any scale.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np
from scipy import ndimage
from skimage.filters import threshold_otsu
from skimage.measure import regionprops
from skimage.morphology import skeletonize

from services.floorplan.transform import PixelTransform

GAP_DIRECTIONS = tuple(np.radians(np.arange(0.0, 180.0, 5.0)))  # line directions searched by ``floor_gaps``


@dataclass(frozen=True)
class EvidenceConfig:
    """Lengths in metres; ``wall_quantile`` picks the robust "full wall" density level."""

    wall_quantile: float = 0.98
    footprint_closing_m: float = 0.25
    footprint_fill: float = 0.2
    max_filled_hole_m2: float = 3.0
    wall_blur_m: float = 0.1
    height_bin_m: float = 0.1
    enclosure_closing_m: float = 0.5
    structural_wall_m: float = 2.0
    max_opening_m: float = 2.5  # bridge wall openings up to this width (virtual walls); 0: off
    virtual_wall: float = 0.5
    corridor_slack_m: float = 0.075  # bridges across corridors go (drop_corridor_crossings; < jamb_min_m); 0: off
    min_wall_run_m: float = 0.6
    corner_m: float = 0.1  # a wall run ending this close to a crossing wall is a corner, not an opening
    jamb_m: float = 0.5  # ... unless the other side is a stub sticking out of a wall by up to this; 0: off
    jamb_min_m: float = 0.1  # ... and by more than this (bumps on a wall's face are no jambs)
    hollow_wall_m: float = 0.4  # a wall seen as its two faces up to this far apart is one wall (its tips)
    slanted_share: float = 0.1  # wall directions holding this share of the walls are bridged too; 0: two only
    outline_slanted_share: float = 0.05  # ... this share: ``Evidence.slanted``, room edges along them stay slanted
    spur_m: float = 0.25  # skeleton branches up to this long are no wall tips (spurs into a junction's corners)
    wall_min_extent_m: float = 0.2
    upper_reach_m: float = 0.1
    upper_min_coverage: float = 0.5
    wall_closing_m: float = 0.08
    dotted_gap_m: float = 0.25  # join collinear wall pieces this close along the dominant directions; 0: off
    dotted_long_gap_m: float = 0.6  # ... and this close where the pieces run along the direction (sparse scans); 0: off
    orientation_sigma_m: float = 0.4  # the scale of a wall pixel's local direction (structure tensor)
    orientation_tolerance_deg: float = 15.0  # ... within this of a wall direction: the pixel runs along it
    dotted_side_m: float = 0.1  # ... and the joined pixels lie farther than this across the line from other walls
    max_footprint_hole_m2: float = 12.0
    enclose_openings: bool = True  # unscanned floor enclosed by walls and bridged openings is floor
    floor_gap_m: float = 1.0  # unscanned lines this long between scanned floor are walls (point clouds); 0: off
    floor_gap_side_m: float = 0.2  # ... with scanned floor this far to either side of the line
    sparse_floor_m: float = 0.25  # floor and ceiling points up to twice this apart are scanned floor; 0: off


@dataclass
class Evidence:
    """Per-pixel evidence, all (H, W).

    ``density``: the map scaled so that a typical wall is 1 (clipped to [0, 1]);
    ``wall``: boolean wall pixels; ``free``: boolean free floor (footprint, not wall);
    ``interior``: ``free`` with small holes (furniture, clutter) filled, the area rooms should cover;
    ``footprint``: the scanned area and the floor its walls and bridged openings enclose;
    ``wall_soft``: the blurred whole wall in [0, 1], the boundary evidence of occupancy maps and of room
    scores; ``virtual``: bridges across wall openings (doors, wide openings) between collinear wall pieces,
    the room separations a person draws where there is no wall;
    ``direction``: the long walls' dominant direction modulo 90 degrees (radians, ``dominant_angle``);
    ``slanted``: further directions of long walls modulo 90 degrees (radians, ``slanted_angles``), each holding
    ``outline_slanted_share`` of them at least: post-processing keeps room edges along them slanted;
    ``seen``: pixels holding points of the floor or the ceiling (point clouds; None: not known, e.g. maps);
    ``faces``: whether wall pixels hold the walls' scanned faces (point clouds, density maps), not the whole
    wall as an occupancy map draws it.
    """

    density: np.ndarray
    wall: np.ndarray
    free: np.ndarray
    interior: np.ndarray
    footprint: np.ndarray
    wall_soft: np.ndarray
    metres_per_pixel: float
    virtual: np.ndarray | None = None
    direction: float = 0.0
    slanted: tuple[float, ...] = ()
    seen: np.ndarray | None = None
    faces: bool = True

    @property
    def shape(self) -> tuple[int, int]:
        return self.density.shape  # type: ignore[return-value]

    @property
    def bridged(self) -> bool:
        """Whether the evidence has virtual walls across openings."""
        return self.virtual is not None and bool(self.virtual.any())


def _disk(radius_px: float) -> np.ndarray:
    r = max(1, int(round(radius_px)))
    return cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))


def fill_small_holes(mask: np.ndarray, max_area_px: float, min_solidity: float = 0.3) -> np.ndarray:
    """``mask`` with every compact hole filled: a background component not touching the border, of at
    most ``max_area_px`` pixels and solidity (area / convex hull area) at least ``min_solidity``.
    Furniture and clutter are compact blobs; a free-standing block of walls (the rooms inside a ring
    corridor) is a thin outline of low solidity and stays."""
    labels, count = ndimage.label(~mask)
    if count == 0:
        return mask.copy()
    sizes = np.bincount(labels.ravel(), minlength=count + 1)
    border = np.unique(np.concatenate([labels[0], labels[-1], labels[:, 0], labels[:, -1]]))
    small = sizes <= max_area_px
    small[0] = False
    small[border] = False
    for region in regionprops(np.where(small[labels], labels, 0)):
        if region.area >= 16 and region.solidity < min_solidity:
            small[region.label] = False
    return mask | small[labels]


def long_walls(wall: np.ndarray, min_extent_px: float) -> np.ndarray:
    """Wall pixels of the 8-connected wall components whose bounding-box diagonal reaches ``min_extent_px``:
    the building's walls, as opposed to furniture sides and clutter."""
    count, labels, stats, _ = cv2.connectedComponentsWithStats(wall.astype(np.uint8), connectivity=8)
    if count <= 1:
        return np.zeros_like(wall, dtype=bool)
    diagonal = np.hypot(stats[:, cv2.CC_STAT_WIDTH], stats[:, cv2.CC_STAT_HEIGHT])
    keep = diagonal >= min_extent_px
    keep[0] = False
    return keep[labels]


def _orientations(wall: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Gradient orientations of the blurred wall mask modulo 90 degrees (degrees) and their magnitudes."""
    blurred = cv2.GaussianBlur(wall.astype(np.float32), (0, 0), 1.5)
    gx = cv2.Sobel(blurred, cv2.CV_32F, 1, 0)
    gy = cv2.Sobel(blurred, cv2.CV_32F, 0, 1)
    mag = np.hypot(gx, gy)
    strong = mag > 1e-3 * max(float(mag.max()), 1e-12)
    return np.degrees(np.arctan2(gy[strong], gx[strong])) % 90.0, mag[strong].astype(np.float64)


def _smoothed_histogram(quad: np.ndarray, weights: np.ndarray, half: int) -> np.ndarray:
    """(90,) weights of orientations per degree, summed over +-``half`` degrees (circular modulo 90)."""
    hist = np.bincount(np.minimum(quad.astype(int), 89), weights, minlength=90)
    return np.convolve(np.concatenate([hist[-half:], hist, hist[:half]]), np.ones(2 * half + 1), mode="valid")


def _refine(quad: np.ndarray, weights: np.ndarray, estimate: float, window_deg: float, rounds: int) -> float:
    """``rounds`` times the weighted circular mean (modulo 90) of the orientations within ``window_deg``."""
    for _ in range(rounds):
        delta = (quad - estimate + 45.0) % 90.0 - 45.0
        near = np.abs(delta) <= window_deg
        if not near.any():
            break
        estimate += float(np.average(delta[near], weights=weights[near]))
    return estimate % 90.0


def dominant_angle(wall: np.ndarray, window_deg: float = 12.0, rounds: int = 4) -> float:
    """The walls' dominant direction modulo 90 degrees (radians in [0, pi/2)), from the gradient
    orientations of the blurred wall mask (modulo 90 degrees, weighted by gradient magnitude): the
    peak of their histogram smoothed over ``window_deg``, then ``rounds`` times the weighted circular
    mean of the orientations within ``window_deg`` of the estimate. Slanted walls form peaks of their
    own and do not pull the main direction off; the raster's stair steps average out around it."""
    quad, weights = _orientations(wall)
    if quad.size == 0:
        return 0.0
    smooth = _smoothed_histogram(quad, weights, int(window_deg))
    return float(np.radians(_refine(quad, weights, float(np.argmax(smooth)) + 0.5, window_deg, rounds)))


def slanted_angles(
    wall: np.ndarray, theta: float, min_share: float = 0.1, min_apart_deg: float = 20.0, window_deg: float = 6.0
) -> list[float]:
    """Directions of slanted walls modulo 90 degrees (radians): peaks of the walls' orientation histogram
    (as ``dominant_angle``, smoothed over ``window_deg``) at least ``min_apart_deg`` from ``theta`` and
    from each other, each holding at least ``min_share`` of the walls' gradient weight."""
    quad, weights = _orientations(wall)
    if quad.size == 0:
        return []
    half = int(window_deg)
    smooth = _smoothed_histogram(quad, weights, half)
    total = float(weights.sum())
    found = [np.degrees(theta) % 90.0]
    out = []
    degrees = np.arange(90) + 0.5
    while True:
        apart = np.ones(90, bool)
        for f in found:
            apart &= np.abs((degrees - f + 45.0) % 90.0 - 45.0) >= min_apart_deg
        peak = int(np.argmax(np.where(apart, smooth, -1.0)))
        if not apart[peak] or smooth[peak] < min_share * total:
            break
        estimate = _refine(quad, weights, float(degrees[peak]), window_deg, 4)
        found.append(estimate)
        out.append(float(np.radians(estimate)))
    return out


def wall_directions(theta: float, slanted: Sequence[float] = ()) -> list[float]:
    """The line directions (radians) of walls along ``theta`` and each of ``slanted`` (modulo 90 degrees): each
    direction and its perpendicular."""
    return [a + quarter for a in (theta, *slanted) for quarter in (0.0, np.pi / 2)]


def line_kernel(length_px: float, angle: float) -> np.ndarray:
    """A one-pixel line of ``length_px`` through the centre of a square kernel, at ``angle`` (radians)."""
    half = max(1, int(round(length_px / 2)))
    kernel = np.zeros((2 * half + 1, 2 * half + 1), np.uint8)
    du, dv = half * np.cos(angle), half * np.sin(angle)
    cv2.line(kernel, (int(round(half - du)), int(round(half - dv))), (int(round(half + du)), int(round(half + dv))), 1)
    return kernel


def line_mean(image: np.ndarray, kernel: np.ndarray) -> np.ndarray:
    """The mean of ``image`` (H, W) over the pixels set in ``kernel`` (square, odd side), centred on each pixel,
    zero outside the image: ``cv2.filter2D`` with the normalised kernel, summed shift by shift (a line kernel has
    only a side's worth of taps, where filter2D would transform the whole square)."""
    radius = kernel.shape[0] // 2
    padded = np.pad(image, radius)
    h, w = image.shape
    rows, cols = np.nonzero(kernel)
    total = np.zeros(image.shape, np.float32)
    for r, c in zip(rows, cols, strict=True):
        total += padded[r : r + h, c : c + w]
    return total / len(rows)


def floor_gaps(
    seen: np.ndarray,
    length_px: float,
    side_px: float,
    directions: Sequence[float],
    contrast: float = 0.2,
    min_side: float = 0.45,
) -> np.ndarray:
    """(H, W) bool: straight unscanned lines between scanned floor, the shadows of walls whose own points are
    missing (dark, glass or unscanned wall faces). ``seen`` (H, W) bool: pixels holding floor or ceiling points.
    A pixel is on such a line where, along one of ``directions`` (radians), the ``length_px`` line through it
    holds at most ``contrast`` times the share of ``seen`` pixels of the parallel lines ``side_px`` to either
    side, and these hold at least ``min_side``. Random sampling gaps of sparse floors are not straight, the
    shadows of furniture are wider than ``2 * side_px``, and an unscanned room has no floor beyond its wall."""
    occ = seen.astype(np.float32)
    gaps = np.zeros(occ.shape, bool)
    offset = max(int(round(side_px)), 2)
    for angle in directions:
        along = line_mean(occ, line_kernel(length_px, angle))
        du, dv = -np.sin(angle) * offset, np.cos(angle) * offset
        left, right = (
            cv2.warpAffine(along, np.float32([[1, 0, sign * du], [0, 1, sign * dv]]), along.shape[::-1])
            for sign in (1.0, -1.0)
        )
        side = np.minimum(left, right)
        line = ((along <= contrast * side) & (side >= min_side)).astype(np.uint8)
        gaps |= cv2.morphologyEx(line, cv2.MORPH_OPEN, line_kernel(length_px / 2, angle)) > 0
    return cv2.dilate(gaps.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool) & ~seen


def touching(mask: np.ndarray, other: np.ndarray, reach_px: int) -> np.ndarray:
    """The connected components (8-connected) of ``mask`` (H, W) bool within ``reach_px`` of ``other``."""
    count, labels = cv2.connectedComponents(mask.astype(np.uint8), connectivity=8)
    near = cv2.dilate(other.astype(np.uint8), np.ones((2 * reach_px + 1,) * 2, np.uint8)) > 0
    keep = np.zeros(count, bool)
    keep[np.unique(labels[near & mask])] = True
    keep[0] = False
    return keep[labels]


def wall_orientation(wall: np.ndarray, sigma_px: float) -> np.ndarray:
    """(H, W) radians in [-pi/2, pi/2): the local direction along the walls of ``wall`` (H, W) bool, from the
    structure tensor of the mask smoothed over ``sigma_px``. The dots of a dotted wall take the direction of the
    line they form; where two walls meet at an angle, each keeps its own direction."""
    mask = wall.astype(np.float32)
    gu = cv2.Sobel(mask, cv2.CV_32F, 1, 0, ksize=3)
    gv = cv2.Sobel(mask, cv2.CV_32F, 0, 1, ksize=3)
    juu, jvv, juv = (cv2.GaussianBlur(g, (0, 0), sigma_px) for g in (gu * gu, gv * gv, gu * gv))
    across = 0.5 * np.arctan2(2.0 * juv, juu - jvv)
    return (across + np.pi) % np.pi - np.pi / 2


def join_dotted_walls(
    wall: np.ndarray,
    gap_px: float,
    min_run_px: float,
    theta: float,
    slanted: Sequence[float] = (),
    long_gap_px: float = 0.0,
    sigma_px: float = 8.0,
    tolerance: float = np.radians(15.0),
    side_px: int = 2,
) -> np.ndarray:
    """``wall`` (H, W) bool with gaps of up to ``gap_px`` closed along the directions ``theta`` and
    ``theta + pi/2`` (and those of ``slanted``, modulo 90 degrees, radians), where the closed line is a straight
    run of at least ``min_run_px``: walls far from every station are sampled as dotted lines. Closing along
    the wall joins the dots without growing the wall sideways or closing doors wider than the gap; the run
    test keeps the stair steps of walls in other directions and clutter as they were.

    Gaps of up to ``long_gap_px`` (sparse scans) are closed between the pixels whose local direction
    (``wall_orientation`` over ``sigma_px``) is within ``tolerance`` of the line's: across a wider gap the run
    test alone would also join two walls that meet at an acute angle, cutting the corner between them. A pixel
    this adds lies more than ``side_px`` across the line from other walls: a wall's dotted second face
    beside its solid first one is no gap in a wall, and joining it would only thicken the wall."""
    src = wall.astype(np.uint8)
    joined = wall.copy()
    along = wall_orientation(wall, sigma_px) if long_gap_px > gap_px else None
    for angle in wall_directions(theta, slanted):
        closed = cv2.morphologyEx(src, cv2.MORPH_CLOSE, line_kernel(gap_px, angle))
        joined |= cv2.morphologyEx(closed, cv2.MORPH_OPEN, line_kernel(min_run_px, angle)) > 0
        if along is not None:
            off = np.abs((along - angle + np.pi / 2) % np.pi - np.pi / 2)
            pieces = ((closed > 0) & (off < tolerance)).astype(np.uint8)
            bridged = cv2.morphologyEx(pieces, cv2.MORPH_CLOSE, line_kernel(long_gap_px, angle))
            bridged = cv2.morphologyEx(bridged, cv2.MORPH_OPEN, line_kernel(min_run_px, angle)) > 0
            beside = cv2.dilate(src, line_kernel(2 * side_px + 1, angle + np.pi / 2)) > 0
            joined |= bridged & ((closed > 0) | ~beside)
    return joined


def _skeleton_tips(skeleton: np.ndarray) -> np.ndarray:
    """End points of a one-pixel skeleton (H, W) uint8: pixels with exactly one 8-neighbour."""
    neighbours = cv2.filter2D(skeleton, -1, np.ones((3, 3), np.float32), borderType=cv2.BORDER_CONSTANT)
    return (skeleton > 0) & (neighbours == 2)


def prune_spurs(skeleton: np.ndarray, length_px: int) -> np.ndarray:
    """``skeleton`` (H, W) uint8 without its branches of up to ``length_px`` pixels that end in a tip, longer
    branches kept whole: ``length_px`` rounds of removing tips, then the tips left grown back along the
    skeleton as many times."""
    pruned = skeleton.copy()
    for _ in range(length_px):
        pruned[_skeleton_tips(pruned)] = 0
    grown = _skeleton_tips(pruned).astype(np.uint8)
    for _ in range(length_px):
        grown = cv2.dilate(grown, np.ones((3, 3), np.uint8)) & skeleton
    return pruned | grown


def _near_wall_tips(wall: np.ndarray, run: int, hollow_px: float = 0.0, spur_px: float = 0.0) -> np.ndarray:
    """Pixels within half a wall run of a wall's tip along the rows, (H, W) bool: an end point of the walls'
    skeleton, once walls seen as their two faces (hollow, up to ``hollow_px`` thick) are closed, that ends a
    row run of the skeleton (five pixels or more, a pixel's wander across the rows allowed: within about 30
    degrees of the rows). A wall that ends in a crossing wall at any angle (a slanted corridor wall, a
    curved wall) has a junction there, no tip. The skeleton of a thick junction grows spurs into its
    corners: branches of up to ``spur_px`` are pruned (``prune_spurs``), longer ones that leave across the
    rows are no tips along them."""
    solid = wall.astype(np.uint8)
    if hollow_px > 0:
        solid = cv2.morphologyEx(solid, cv2.MORPH_CLOSE, _disk(hollow_px / 2))
    skeleton = skeletonize(solid > 0).astype(np.uint8)
    if spur_px >= 1:
        skeleton = prune_spurs(skeleton, int(round(spur_px)))
    tips = _skeleton_tips(skeleton)
    band = cv2.dilate(skeleton, np.ones((3, 1), np.uint8))  # a skeleton along the rows wanders by a pixel
    tips &= cv2.morphologyEx(band, cv2.MORPH_OPEN, np.ones((1, 5), np.uint8)) > 0
    return cv2.dilate(tips.astype(np.uint8), np.ones((run, run), np.uint8)) > 0


def _row_bridges(
    wall: np.ndarray,
    max_gap_px: float,
    min_run_px: float,
    corner_px: float,
    jamb_px: float = 0.0,
    jamb_min_px: float = 0.0,
    hollow_px: float = 0.0,
    spur_px: float = 0.0,
) -> np.ndarray:
    """Row gaps of at most ``max_gap_px`` between two wall pixels of which at least one is the free
    end of a wall along the row: part of a row run of ``min_run_px``, not of a column run (at a
    T-junction the wall along the row ends in a crossing wall, and its line does not go on), and near
    a tip of the walls' skeleton (not ending in a slanted or curved wall; ``_near_wall_tips``). The
    other side may be the end of a crossing wall that stops up to ``corner_px`` short of the row
    (a wall drawn one pixel shorter than its neighbour). A row run that ends at a T-junction is
    bridged too where the other side is a jamb: a stub sticking out of a crossing wall by up to
    ``jamb_px`` along the row and by more than ``jamb_min_px`` (a bump on the crossing wall's face is
    no jamb), the wall's line going on beyond the opening; so is the gap between two jambs facing each
    other (a wall opened over its whole length but for its jambs): (H, W) bool."""
    run = max(3, int(round(min_run_px))) | 1  # odd kernels: an even one shifts the opening by a pixel
    corner = max(1, int(round(corner_px)))
    src = wall.astype(np.uint8)
    along = cv2.morphologyEx(src, cv2.MORPH_OPEN, np.ones((1, run), np.uint8)) > 0
    across = cv2.morphologyEx(src, cv2.MORPH_OPEN, np.ones((run, 1), np.uint8))
    reach = 2 * corner + 1  # a corner's end pixel may stick out past the crossing wall
    free_end = (
        along
        & ~(cv2.dilate(across, np.ones((3, reach), np.uint8)) > 0)
        & _near_wall_tips(wall, run, hollow_px, spur_px)
    )
    free_end = cv2.dilate(free_end.astype(np.uint8), np.ones((1, 3), np.uint8)) > 0  # the run's last pixel
    target = wall | (cv2.dilate(across, np.ones((2 * corner + 1, 1), np.uint8)) > 0)
    h, w = wall.shape
    cols = np.broadcast_to(np.arange(w), (h, w))
    left = np.maximum.accumulate(np.where(target, cols, -1), axis=1)
    right = np.minimum.accumulate(np.where(target, cols, w)[:, ::-1], axis=1)[:, ::-1]
    inside = (left >= 0) & (right < w) & ~target
    rows = np.broadcast_to(np.arange(h)[:, None], (h, w))
    lo, hi = np.clip(left, 0, w - 1), np.clip(right, 0, w - 1)
    ends = free_end[rows, lo] | free_end[rows, hi]
    if jamb_px > 0:
        reach_jamb = 2 * int(round(jamb_px)) + 1
        # The crossing wall a jamb stands on is straight over twice a run: the edges of a slanted wall
        # (a staircase of pixels in this frame) are no jambs.
        straight = cv2.morphologyEx(src, cv2.MORPH_OPEN, np.ones((2 * run + 1, 1), np.uint8))
        jamb = wall & ~along & ~(across > 0) & (cv2.dilate(straight, np.ones((1, reach_jamb), np.uint8)) > 0)
        # A bump on the crossing wall's face (up to ``jamb_min_px``) is no jamb: bridges to bumps split
        # rooms at random.
        stub = ~(cv2.dilate(straight, np.ones((1, 2 * int(round(jamb_min_px)) + 1), np.uint8)) > 0)
        jamb &= stub
        jamb_lo, jamb_hi = jamb[rows, lo], jamb[rows, hi]
        ends |= (along[rows, lo] & jamb_hi) | (jamb_lo & along[rows, hi]) | (jamb_lo & jamb_hi)
    return inside & (right - left - 1 <= max_gap_px) & ends


def bridge_openings(
    wall: np.ndarray,
    max_gap_px: float,
    min_run_px: float,
    corner_px: float = 2.0,
    theta: float | None = None,
    jamb_px: float = 0.0,
    jamb_min_px: float = 0.0,
    hollow_px: float = 0.0,
    spur_px: float = 0.0,
    slanted: Sequence[float] = (),
    free: np.ndarray | None = None,
    corridor_slack_px: float = 0.0,
) -> np.ndarray:
    """Virtual walls: gaps of up to ``max_gap_px`` in a wall line (a wall run of at least ``min_run_px``
    on one side, a wall on the other), along the two dominant wall directions (and ``slanted`` ones);
    bridging pixels only.
    A run ending within ``corner_px`` of a crossing wall is a corner or a T-junction, not an opening,
    unless the other side is a jamb sticking out of a crossing wall by more than ``jamb_min_px`` and up
    to ``jamb_px`` (``_row_bridges``). A run ending in a wall at any other angle has no free end either
    (walls scanned as two faces up to ``hollow_px`` apart count as one).
    Two parallel walls (a corridor) are never bridged: neither runs across the gap between them.
    ``theta``: the dominant direction (default: ``dominant_angle(wall)``); ``slanted``: further wall
    directions modulo 90 degrees (radians, ``slanted_angles``), bridged the same way. With ``free`` (H, W) bool
    and ``corridor_slack_px`` > 0, bridges across corridors are dropped (``drop_corridor_crossings``)."""
    if not wall.any():
        return np.zeros_like(wall, dtype=bool)
    theta = dominant_angle(wall) if theta is None else theta
    h, w = wall.shape
    size = int(np.ceil(np.hypot(h, w))) + 2
    bridged = np.zeros(wall.shape, bool)
    for angle in wall_directions(theta, slanted):
        # Rotate the direction onto the rows, bridge row gaps, rotate back (nearest neighbour).
        forward = cv2.getRotationMatrix2D((w / 2, h / 2), np.degrees(angle), 1.0)
        forward[:, 2] += (size - w) / 2, (size - h) / 2
        turned = cv2.warpAffine(wall.astype(np.uint8), forward, (size, size), flags=cv2.INTER_NEAREST) > 0
        rows = _row_bridges(turned, max_gap_px, min_run_px, corner_px, jamb_px, jamb_min_px, hollow_px, spur_px)
        rows = rows.astype(np.uint8)
        flags = cv2.INTER_NEAREST | cv2.WARP_INVERSE_MAP
        back = cv2.warpAffine(rows, forward, (w, h), flags=flags, borderValue=0) > 0
        if free is not None and corridor_slack_px > 0:
            direction = np.array([np.cos(angle), np.sin(angle)])  # the rows' direction in (x, y) image pixels
            back = drop_corridor_crossings(back & ~wall, free, direction, corridor_slack_px)
        bridged |= back
    return bridged & ~wall


def _free_extent(
    free: np.ndarray, point: np.ndarray, direction: np.ndarray, limit: float
) -> tuple[float, float] | None:
    """How far (pixels) the free space (``free``, (H, W) bool) runs from ``point`` along ``-direction`` and
    ``direction`` (unit, (x, y)), in half-pixel steps: (-back, forward); None if ``point`` is not free or a run
    passes ``limit``."""
    h, w = free.shape
    steps = np.arange(0.0, limit, 0.5)
    reach = []
    for sign in (-1.0, 1.0):
        x, y = np.rint(point[:, None] + sign * direction[:, None] * steps).astype(int)
        inside = (x >= 0) & (x < w) & (y >= 0) & (y < h)
        ok = inside.copy()
        ok[inside] = free[y[inside], x[inside]]
        if ok.all():
            return None
        first = int(np.argmin(ok))
        if first == 0:
            return None
        reach.append(sign * steps[first])
    return reach[0], reach[1]


CORRIDOR_OFFSETS = (0.5, 0.75, 1.0, 1.5, 2.0)  # where the free space beside a bridge is measured, in bridge lengths


def _continuing_offsets(free: np.ndarray, xy: np.ndarray, along: np.ndarray, slack_px: float) -> tuple[int, int]:
    """On each side (+1, -1 along the normal of ``along``) of the bridge of pixels ``xy`` (N, 2): at how many
    ``CORRIDOR_OFFSETS`` the free space runs along the bridge from where the opening starts to where it ends
    (within ``slack_px``; both measured by ``_free_extent``, so their rounding cancels)."""
    centre = xy.mean(axis=0)
    normal = np.array([-along[1], along[0]])
    length = float(np.ptp((xy - centre) @ along)) + 1.0
    limit = length / 2 + 2 * slack_px + 2.0
    opening = _free_extent(free, centre, along, limit)
    if opening is None:
        return 0, 0
    hits = [0, 0]
    for k, side in enumerate((1.0, -1.0)):
        for offset in CORRIDOR_OFFSETS:
            reach = _free_extent(free, centre + side * offset * length * normal, along, limit)
            if reach is not None and max(abs(reach[0] - opening[0]), abs(reach[1] - opening[1])) <= slack_px:
                hits[k] += 1
    return hits[0], hits[1]


def drop_corridor_crossings(
    bridges: np.ndarray, free: np.ndarray, direction: np.ndarray, slack_px: float = 1.5, min_offsets: int = 3
) -> np.ndarray:
    """``bridges`` (H, W) bool, the bridges along one wall ``direction`` (unit, (x, y)), without those that cut
    across a corridor: on both sides of a bridge, at ``min_offsets`` or more of the ``CORRIDOR_OFFSETS`` (in
    bridge lengths), the free space (``free``, (H, W) bool; the opening itself is free) runs along it from where
    the opening starts to where it ends (within ``slack_px``), i.e. walls go on straight through both of its
    ends (door gaps in them miss a few offsets); jambs beside an opening stick out further than ``slack_px``.
    A door joins a room or a corridor to a wider space; a wall's line extended across a corridor (where doors
    open right beside the wall's end) is no door."""
    labels, _ = ndimage.label(bridges, structure=np.ones((3, 3)))
    out = bridges.copy()
    along = np.asarray(direction, dtype=np.float64)
    for k, box in enumerate(ndimage.find_objects(labels), start=1):
        piece = labels[box] == k
        vs, us = np.nonzero(piece)
        if len(vs) < 3:
            continue
        xy = np.column_stack([us + box[1].start, vs + box[0].start]).astype(np.float64)
        if min(_continuing_offsets(free, xy, along, slack_px)) >= min_offsets:
            out[box][piece] = False
    return out


def wall_threshold(density: np.ndarray) -> float:
    """Density level separating walls from floor: Otsu's threshold on the non-empty pixels' log density."""
    values = density[density > 0]
    if values.size < 16 or np.ptp(values) <= 0:
        return 0.5
    logs = np.log(values)
    return float(np.exp(threshold_otsu(logs)))


def enclosed_by(wall: np.ndarray, closing_px: float) -> np.ndarray:
    """Pixels enclosed by the walls once gaps (doors, windows) up to ``2 * closing_px`` are closed."""
    pad = int(np.ceil(closing_px)) + 1  # cv2's erosion treats the border as wall: keep walls off it
    padded = np.pad(wall.astype(np.uint8), pad)
    closed = cv2.morphologyEx(padded, cv2.MORPH_CLOSE, _disk(closing_px)) > 0
    return ndimage.binary_fill_holes(closed)[pad:-pad, pad:-pad]


def scanned_footprint(image: np.ndarray, mpp: float, config: EvidenceConfig) -> np.ndarray:
    """Pixels whose neighbourhood (Gaussian, sigma = footprint_closing_m / 2) is mostly non-empty: the
    scanned floor, without the isolated outlier points around it; then closed to bridge sampling gaps."""
    occupied = (image > 0).astype(np.float32)
    sigma = max(0.5 * config.footprint_closing_m / mpp, 0.7)
    footprint = cv2.GaussianBlur(occupied, (0, 0), sigma) > config.footprint_fill
    closed = cv2.morphologyEx(footprint.astype(np.uint8), cv2.MORPH_CLOSE, _disk(config.footprint_closing_m / mpp))
    return closed.astype(bool)


def slab_footprint(slab_seen: np.ndarray, mpp: float, config: EvidenceConfig) -> np.ndarray:
    """Floor or ceiling seen, however sparsely: ``slab_seen`` (H, W) bool closed by a disk of
    ``sparse_floor_m``, then opened by half of it (isolated points and thin lines are no floor). Far from
    every station the floor is sampled a point per few pixels, too sparse for ``scanned_footprint``."""
    radius = config.sparse_floor_m / mpp
    closed = cv2.morphologyEx(np.asarray(slab_seen, dtype=np.uint8), cv2.MORPH_CLOSE, _disk(radius))
    return cv2.morphologyEx(closed, cv2.MORPH_OPEN, _disk(radius / 2)).astype(bool)


def vertical_extent(points: np.ndarray, transform: PixelTransform, floor_z: float, bin_m: float = 0.1) -> np.ndarray:
    """(H, W) int: per pixel, the number of distinct ``bin_m`` height bins holding points (N, 3) metres.

    The Structured3D density recipe counts distinct (x, y, z-bin) cells for the same reason: a wall
    fills a whole column of heights, a floor, a table top or a stray point only one or two.
    """
    h, w = transform.height, transform.width
    uv = np.rint(transform.to_pixels(points[:, :2])).astype(np.int64)
    inside = (uv[:, 0] >= 0) & (uv[:, 0] < w) & (uv[:, 1] >= 0) & (uv[:, 1] < h)
    z = np.floor((points[inside, 2] - floor_z) / bin_m).astype(np.int64)
    z -= z.min(initial=0)
    keys = (uv[inside, 1] * w + uv[inside, 0]) * (int(z.max(initial=0)) + 1) + z
    cells = np.unique(keys) // (int(z.max(initial=0)) + 1)
    return np.bincount(cells, minlength=h * w).reshape(h, w)


CEILING_MARGIN_M = 0.1
FURNITURE_TOP_M = 2.25


def upper_band(floor_z: float, ceiling_z: float) -> tuple[float, float]:
    """Heights (metres) of a storey's top band: from ``FURNITURE_TOP_M`` above the floor (at least
    0.2 m below the band's top, and in any case in the room's upper half) up to
    ``CEILING_MARGIN_M`` below the ceiling. Walls and door lintels reach into it, furniture does not."""
    hi = ceiling_z - CEILING_MARGIN_M
    return max(floor_z + 0.5 * (ceiling_z - floor_z), min(floor_z + FURNITURE_TOP_M, hi - 0.2)), hi


def _upper_walls(
    upper_extent: np.ndarray, extent_wall: np.ndarray, mpp: float, config: EvidenceConfig
) -> np.ndarray | None:
    """The walls (``extent_wall``, (H, W) bool) that reach the top band (``upper_extent`` > 0 nearby:
    the band is sampled sparsely far from the stations), or None when these miss more than
    ``1 - upper_min_coverage`` of the long walls (scans whose upper walls went unscanned)."""
    reach = cv2.dilate((np.asarray(upper_extent) > 0).astype(np.uint8), _disk(config.upper_reach_m / mpp)) > 0
    upper = extent_wall & reach
    structural = long_walls(extent_wall, config.structural_wall_m / mpp)
    if not structural.any():
        return None
    return upper if (upper & structural).sum() >= config.upper_min_coverage * structural.sum() else None


def compute_evidence(
    image: np.ndarray,
    metres_per_pixel: float,
    known_free: np.ndarray | None = None,
    config: EvidenceConfig = EvidenceConfig(),
    wall_extent: np.ndarray | None = None,
    upper_extent: np.ndarray | None = None,
    slab_seen: np.ndarray | None = None,
) -> Evidence:
    """Evidence from a density map ``image`` (H, W) >= 0 (walls dense).

    ``known_free`` (H, W) bool marks pixels known to be free (occupancy maps); ``wall_extent`` (H, W)
    is the vertical extent of the points between floor and ceiling (point clouds),
    in ``height_bin_m`` bins (``vertical_extent``): walls are then the pixels spanning at least
    ``wall_min_extent_m``, which a scanner's dense floor near its station cannot fake, and the scanned
    footprint comes from ``image``. ``upper_extent`` (H, W), the same for the storey's top band
    (``upper_band``), then decides: walls are those of them that reach the band (furniture is free
    floor, door lintels close doors) unless that drops more than ``1 - upper_min_coverage`` of the
    long walls. Otherwise walls are the dense pixels of ``image`` (Otsu). ``slab_seen`` (H, W) bool, the
    pixels holding floor or ceiling points (point clouds), adds the walls whose own points are missing: the
    straight unscanned lines between scanned floor that touch a wall (``floor_gaps``, ``floor_gap_m``), and
    the floor sampled too sparsely for the scanned footprint (``slab_footprint``, ``sparse_floor_m``).
    """
    image = np.nan_to_num(np.asarray(image, dtype=np.float64), nan=0.0, posinf=0.0, neginf=0.0)
    image = np.clip(image, 0.0, None)
    mpp = float(metres_per_pixel)
    filled_px = config.max_filled_hole_m2 / mpp**2
    if known_free is not None:
        free = np.asarray(known_free, dtype=bool) & (image < 0.5 * max(float(image.max()), 1e-9))
        wall = (image > 0) & ~free
        level = float(np.quantile(image[wall], config.wall_quantile)) if wall.any() else 1.0
        footprint = free | wall
    elif wall_extent is not None:
        extent = np.asarray(wall_extent, dtype=np.float64)
        wall = extent * config.height_bin_m >= config.wall_min_extent_m
        # Far walls are sampled sparsely (dotted lines): close gaps of a pixel or two.
        wall = cv2.morphologyEx(wall.astype(np.uint8), cv2.MORPH_CLOSE, _disk(config.wall_closing_m / mpp)) > 0
        upper = None if upper_extent is None else _upper_walls(upper_extent, wall, mpp, config)
        if upper is not None:
            wall = upper
        footprint = scanned_footprint(image, mpp, config) | enclosed_by(wall, config.enclosure_closing_m / mpp)
        if slab_seen is not None and config.sparse_floor_m > 0:
            footprint |= slab_footprint(slab_seen, mpp, config)
        # Sparsely scanned floor (far from every station) leaves holes inside the scanned area: fill them.
        footprint = fill_small_holes(footprint, config.max_footprint_hole_m2 / mpp**2, min_solidity=0.0)
        free = footprint & ~wall
        full = max(float(np.quantile(extent[wall], config.wall_quantile)) if wall.any() else 1.0, 1.0)
        image = np.minimum(extent / full, 1.0)
        level = 1.0
    else:
        nonzero = image[image > 0]
        level = float(np.quantile(nonzero, config.wall_quantile)) if nonzero.size else 1.0
        scaled = image / max(level, 1e-12)
        wall = scaled >= wall_threshold(np.clip(scaled, 0, 1))
        footprint = scanned_footprint(image, mpp, config)
        # A map with walls but (almost) no floor points: the free space is what the walls enclose.
        enclosed = enclosed_by(wall, config.footprint_closing_m / mpp)
        if enclosed.sum() > 0 and (footprint & enclosed & ~wall).sum() < 0.3 * (enclosed & ~wall).sum():
            footprint = enclosed | footprint
        free = footprint & ~wall
    density = np.clip(image / max(level, 1e-12), 0.0, 1.0)
    structural = long_walls(wall, config.structural_wall_m / mpp)
    direction = dominant_angle(structural)
    if config.floor_gap_m > 0 and slab_seen is not None and wall_extent is not None:
        seen = np.asarray(slab_seen, dtype=bool)
        gaps = floor_gaps(seen, config.floor_gap_m / mpp, config.floor_gap_side_m / mpp, GAP_DIRECTIONS)
        gaps = touching(gaps, wall, 2)  # a wall's shadow goes on from the wall's scanned pieces
        wall = wall | gaps
        free &= ~gaps
    if config.dotted_gap_m > 0 and known_free is None:  # occupancy maps draw walls as solid lines
        slanted = slanted_angles(structural, direction, config.slanted_share) if config.slanted_share > 0 else []
        joined = join_dotted_walls(
            wall,
            config.dotted_gap_m / mpp,
            config.min_wall_run_m / mpp,
            direction,
            slanted,
            config.dotted_long_gap_m / mpp,
            config.orientation_sigma_m / mpp,
            np.radians(config.orientation_tolerance_deg),
            max(1, int(round(config.dotted_side_m / mpp))),
        )
        free &= ~joined
        wall = joined
        structural = long_walls(wall, config.structural_wall_m / mpp)
    bridges = (
        bridge_openings(
            structural,
            config.max_opening_m / mpp,
            config.min_wall_run_m / mpp,
            config.corner_m / mpp,
            direction,
            config.jamb_m / mpp,
            config.jamb_min_m / mpp,
            config.hollow_wall_m / mpp,
            config.spur_m / mpp,
            slanted_angles(structural, direction, config.slanted_share) if config.slanted_share > 0 else (),
            free,
            config.corridor_slack_m / mpp,
        )
        if config.max_opening_m > 0
        else None
    )
    if bridges is not None and config.enclose_openings and known_free is None:
        # Unscanned floor in a room whose walls and door bridges enclose it is the room's floor.
        footprint = footprint | enclosed_by(wall | bridges, config.enclosure_closing_m / mpp)
        free = footprint & ~wall
    free = cv2.morphologyEx(free.astype(np.uint8), cv2.MORPH_OPEN, _disk(0.5)).astype(bool)
    interior = fill_small_holes(free, filled_px) & ~structural
    virtual = None if bridges is None else bridges & interior
    wall_soft = np.maximum(density, wall.astype(np.float64))
    if virtual is not None:
        wall_soft = np.maximum(wall_soft, config.virtual_wall * virtual)
    sigma = max(config.wall_blur_m / mpp, 0.5)
    wall_soft = cv2.GaussianBlur(wall_soft, (0, 0), sigma)
    wall_soft = wall_soft / max(float(wall_soft.max()), 1e-12)
    return Evidence(
        density=density.astype(np.float32),
        wall=wall,
        free=free,
        interior=interior,
        footprint=footprint,
        wall_soft=wall_soft.astype(np.float32),
        metres_per_pixel=mpp,
        virtual=virtual,
        direction=direction,
        slanted=tuple(slanted_angles(structural, direction, config.outline_slanted_share)),
        seen=None if slab_seen is None else np.asarray(slab_seen, dtype=bool),
        faces=known_free is None,
    )
