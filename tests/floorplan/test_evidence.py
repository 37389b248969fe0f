"""Wall evidence: virtual walls across wall openings, dotted walls, walls from a point cloud's top band."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from services.floorplan.evidence import (
    EvidenceConfig,
    bridge_openings,
    compute_evidence,
    dominant_angle,
    enclosed_by,
    join_dotted_walls,
    prune_spurs,
    slanted_angles,
    upper_band,
    wall_orientation,
)
from tests.floorplan.synthetic import draw_map, rect


def _drawn_walls(size: int, lines: list[tuple[tuple[int, int], tuple[int, int]]]) -> np.ndarray:
    """A (size, size) uint8 image: an outer wall 20 px inside the border and ``lines``, all 3 px thick."""
    img = np.zeros((size, size), np.uint8)
    cv2.rectangle(img, (20, 20), (size - 20, size - 20), 1, 3)
    for start, end in lines:
        cv2.line(img, start, end, 1, 3)
    return img


def _walls(angle_deg: float) -> np.ndarray:
    """A 160 px square with a wall across it opened over x 80-120 (y 100), a wall along y 140 (a
    40 px corridor below it), a wall standing on that one at x 60 (two T-junctions) and a wall
    hanging from the top at x 150 that ends free 40 px above the opened wall (an opening too)."""
    lines = [((20, 100), (80, 100)), ((120, 100), (180, 100)), ((20, 140), (180, 140))]
    img = _drawn_walls(200, [*lines, ((60, 140), (60, 180)), ((150, 20), (150, 60))])
    rotation = cv2.getRotationMatrix2D((100, 100), angle_deg, 1.0)
    return cv2.warpAffine(img, rotation, (200, 200), flags=cv2.INTER_NEAREST) > 0


@pytest.mark.parametrize("angle", [0.0, 25.0])
def test_openings_are_bridged_but_corridors_and_junctions_are_not(angle: float) -> None:
    wall = _walls(angle)
    bridged = bridge_openings(wall, max_gap_px=50, min_run_px=20)
    rotation = cv2.getRotationMatrix2D((100, 100), angle, 1.0)

    def at(x: float, y: float) -> bool:
        u, v = rotation @ np.array([x, y, 1.0])
        return bool(bridged[int(round(v)) - 1 : int(round(v)) + 2, int(round(u)) - 1 : int(round(u)) + 2].any())

    assert at(100, 100)  # the 40 px opening in the wall line
    assert at(150, 80)  # a free wall end 40 px from a crossing wall
    assert not at(100, 120)  # the corridor between two parallel walls stays open...
    assert not at(60, 120)  # ...and no wall line goes on through a T-junction
    assert bridged.sum() < 0.02 * bridged.size


def _turned(image: np.ndarray, angle: float) -> tuple[np.ndarray, np.ndarray]:
    """``image`` (H, W) bool rotated by ``angle`` degrees about its centre on a canvas 1.5 times as large
    (nearest neighbour), and the 2 x 3 matrix taking its (x, y) pixels there."""
    h, w = image.shape
    size = int(1.5 * max(h, w))
    matrix = cv2.getRotationMatrix2D((w / 2, h / 2), angle, 1.0)
    matrix[:, 2] += (size - w) / 2, (size - h) / 2
    turned = cv2.warpAffine(image.astype(np.uint8), matrix, (size, size), flags=cv2.INTER_NEAREST) > 0
    return turned, matrix


def _hits(bridged: np.ndarray, matrix: np.ndarray, points: list[tuple[float, float]]) -> list[bool]:
    """Whether ``bridged`` holds a pixel within 2 px of each point (x, y) of the unturned layout."""
    out = []
    for x, y in points:
        u, v = np.rint(matrix @ np.array([x, y, 1.0])).astype(int)
        out.append(bool(bridged[v - 2 : v + 3, u - 2 : u + 3].any()))
    return out


def _corridor_with_double_doors() -> tuple[np.ndarray, np.ndarray]:
    """Rooms above a 40 px corridor (y 100-140), a row below it; each wall between two upper rooms (x 140, 260)
    ends in the corridor's wall between two doors, one into each room (as on the real map lab_a): its end is
    free, and its line goes on across the corridor to the far wall. Returns (wall, free)."""
    img = np.zeros((200, 400), np.uint8)
    cv2.rectangle(img, (20, 20), (380, 180), 1, 3)
    lines = [((140, 20), (140, 100)), ((260, 20), (260, 100)), ((20, 140), (380, 140))]
    lines += [((20, 100), (118, 100)), ((162, 100), (238, 100)), ((282, 100), (380, 100))]
    for start, end in lines:
        cv2.line(img, start, end, 1, 3)
    wall = img > 0
    free = np.zeros_like(wall)
    free[22:179, 22:379] = True
    return wall, free & ~wall


@pytest.mark.parametrize("angle", [0.0, 30.0, 45.0])
def test_a_wall_line_across_a_corridor_is_no_door_but_the_doors_beside_it_are(angle: float) -> None:
    layout, open_floor = _corridor_with_double_doors()
    wall, matrix = _turned(layout, angle)
    free = _turned(open_floor, angle)[0] & ~wall
    options = {"max_gap_px": 50, "min_run_px": 20, "theta": np.radians(-angle)}
    crossings = [(x, y) for x in (140, 260) for y in (110, 120, 130)]
    doors = [(129, 100), (151, 100), (249, 100), (271, 100)]
    plain = bridge_openings(wall, **options)
    assert sum(_hits(plain, matrix, crossings)) >= 4  # the geometry alone bridges them
    bridged = bridge_openings(wall, **options, free=free, corridor_slack_px=1.5)
    assert not any(_hits(bridged, matrix, crossings))
    assert all(_hits(bridged, matrix, doors))


@pytest.mark.parametrize("angle", [0.0, 30.0, 45.0])
def test_an_opening_between_jambs_in_a_narrow_strip_stays_a_door(angle: float) -> None:
    """Two rooms as wide as the opening between them but for its 3 px jambs (s3d-plans scene 1): the walls do
    not go on straight through the opening's ends, so it is a door, not a corridor."""
    layout = np.zeros((200, 240), bool)
    layout[18:22, 18:222] = layout[178:182, 18:222] = layout[18:182, 18:22] = layout[18:182, 218:222] = True
    layout[18:182, 98:102] = layout[18:182, 130:134] = True  # a strip 28 px wide
    layout[98:102, 102:105] = layout[98:102, 127:130] = True  # the wall across it, opened but for its two jambs
    open_floor = np.zeros_like(layout)
    open_floor[22:178, 22:218] = True
    wall, matrix = _turned(layout, angle)
    free = _turned(open_floor, angle)[0] & ~wall
    options = {"max_gap_px": 50, "min_run_px": 20, "theta": np.radians(-angle), "jamb_px": 10, "jamb_min_px": 2}
    opening = [(x, 100) for x in (108, 116, 124)]
    assert all(_hits(bridge_openings(wall, **options), matrix, opening))
    assert all(_hits(bridge_openings(wall, **options, free=free, corridor_slack_px=1.5), matrix, opening))


@pytest.mark.parametrize("stub_px", [16, 17])
def test_open_front_of_a_cubicle_is_bridged(stub_px: int) -> None:
    """A cubicle "]" open at the top: the stub of its right wall ends free, and the left wall stops
    a pixel short of the stub's row (as on the real map lab_a). Even and odd stub lengths alike."""
    wall = np.zeros((120, 160), bool)
    wall[40:100, 20:24] = True  # left wall, top at row 40
    wall[39:42, 120 - stub_px : 120] = True  # the stub, rows 39-41
    wall[39:100, 120:124] = True  # right wall
    wall[96:100, 20:124] = True  # back wall
    bridged = bridge_openings(wall, max_gap_px=100, min_run_px=12, corner_px=2, theta=0.0)
    assert bridged[39:42, 30 : 110 - stub_px].all(axis=1).any()  # the front is closed on one row at least
    assert not bridged[50:90, 30:110].any()  # and nothing inside the cubicle


def _open_side_wall(stub_px: int) -> np.ndarray:
    """Two rooms stacked on the left, one room on the right; the wall between the lower-left room and
    the right room is missing but for a stub of ``stub_px`` standing on the bottom wall, in the line
    of the wall between the upper-left room and the right room (which ends in a T-junction)."""
    wall = np.zeros((200, 200), bool)
    wall[20:24, 20:180] = wall[176:180, 20:180] = True  # top and bottom walls
    wall[20:180, 20:24] = wall[20:180, 176:180] = True  # left and right walls
    wall[98:102, 20:100] = True  # between the two left rooms, ending in the wall below
    wall[20:102, 98:102] = True  # between the upper-left room and the right room: T-junction at row 100
    wall[176 - stub_px : 176, 98:102] = True  # the jamb on the bottom wall
    return wall


@pytest.mark.parametrize("angle", [0.0, 30.0])
def test_opening_between_a_t_junction_and_a_jamb_is_bridged(angle: float) -> None:
    rotation = cv2.getRotationMatrix2D((100, 100), angle, 1.0)
    turn = cv2.warpAffine(_open_side_wall(10).astype(np.uint8), rotation, (200, 200), flags=cv2.INTER_NEAREST) > 0
    bridged = bridge_openings(turn, max_gap_px=80, min_run_px=20, corner_px=2, theta=np.radians(-angle), jamb_px=15)

    def at(x: float, y: float) -> bool:
        u, v = rotation @ np.array([x, y, 1.0])
        return bool(bridged[int(round(v)) - 2 : int(round(v)) + 3, int(round(u)) - 2 : int(round(u)) + 3].any())

    assert all(at(100, y) for y in range(108, 162, 6))  # the missing wall's line is closed
    assert not at(60, 140) and not at(140, 60)  # nothing else inside the rooms


def test_t_junction_without_a_jamb_opposite_is_not_bridged() -> None:
    without_stub = bridge_openings(_open_side_wall(0), max_gap_px=80, min_run_px=20, corner_px=2, theta=0.0, jamb_px=15)
    assert not without_stub[104:172, 95:105].any()  # a room's wall ending in a T-junction does not cross the room
    no_jamb_rule = bridge_openings(_open_side_wall(10), max_gap_px=80, min_run_px=20, corner_px=2, theta=0.0)
    assert not no_jamb_rule[104:164, 95:105].any()


def test_a_bump_on_the_far_wall_is_no_jamb() -> None:
    kwargs = dict(max_gap_px=80, min_run_px=20, corner_px=2, theta=0.0, jamb_px=15, jamb_min_px=3)
    assert not bridge_openings(_open_side_wall(2), **kwargs)[104:172, 95:105].any()  # a 2 px bump
    assert bridge_openings(_open_side_wall(10), **kwargs)[108:162, 98:102].all()  # a 10 px stub


def test_a_wall_opened_but_for_its_two_jambs_is_bridged_between_them() -> None:
    """Two rooms side by side; the wall between them is gone but for 8 px jambs on the top and bottom walls."""
    wall = np.zeros((200, 200), bool)
    wall[20:24, 20:180] = wall[176:180, 20:180] = wall[20:180, 20:24] = wall[20:180, 176:180] = True
    wall[24:32, 98:102] = wall[168:176, 98:102] = True
    kwargs = dict(max_gap_px=160, min_run_px=20, corner_px=2, theta=0.0, jamb_px=15, jamb_min_px=3)
    assert bridge_openings(wall, **kwargs)[34:166, 98:102].all()
    wall[24:32, 98:102] = wall[168:176, 98:102] = False
    wall[24:26, 98:102] = wall[174:176, 98:102] = True  # two bumps facing each other are no jambs
    assert not bridge_openings(wall, **kwargs)[30:170, 95:105].any()


def _slanted_corridor() -> np.ndarray:
    """Rooms whose axis-aligned walls end on the two walls of a corridor slanted at 40 degrees (24 px
    wide): a wall from the top on the upper one, its continuation and a wall from the right on the lower
    one; one wall standing on the bottom ends free 40 px below the latter (a real opening)."""
    corridor = [((20, 170), (220, 2)), ((20, 205), (220, 37))]
    rooms = [((100, 20), (100, 102)), ((100, 137), (100, 220)), ((121, 120), (220, 120)), ((160, 220), (160, 180))]
    return _drawn_walls(240, corridor + rooms) > 0


def test_walls_ending_on_a_slanted_wall_are_not_bridged_across_the_corridor() -> None:
    bridged = bridge_openings(_slanted_corridor(), max_gap_px=60, min_run_px=20, corner_px=2, theta=0.0, jamb_px=10)
    assert not bridged[104:136, 97:104].any()  # the wall from the top does not go on across the corridor
    assert not bridged[116:125, 60:120].any()  # nor does the wall from the right
    assert bridged[125:178, 158:163].all(axis=1).mean() > 0.9  # the free wall end is still bridged
    assert not bridged[:, :150].any()


def _slanted_junction(thickness: int, dx: int = 0, dy: int = 0) -> np.ndarray:
    """A wall along the rows from the right (y 100) that ends in a wall slanted at 60 degrees, both overshooting
    the junction by a few pixels as scanned walls do; the slanted wall shifted by (dx, dy) px."""
    img = _drawn_walls(200, [])
    cv2.line(img, (96, 100), (180, 100), 1, thickness)
    cv2.line(img, (98 + dx, 96 + dy), (160 + dx, 203 + dy), 1, thickness)
    return img > 0


JUNCTION_KWARGS = dict(max_gap_px=100, min_run_px=12, corner_px=2, theta=0.0, jamb_px=10, jamb_min_px=2, hollow_px=8)


def test_the_spurs_of_a_slanted_junction_are_no_free_wall_ends() -> None:
    """The skeleton of such a junction grows spurs into its corners; they must not cut the room on the left
    along the wall's line. Before spurs were told apart, all 27 variants (three thicknesses, one-pixel
    shifts) were bridged; the rule is a pixel-level one, so a few still are."""
    variants = [(t, dx, dy) for t in (3, 4, 5) for dx in (-1, 0, 1) for dy in (-1, 0, 1)]
    bridged = [
        bridge_openings(_slanted_junction(*v), spur_px=5, **JUNCTION_KWARGS)[95:106, 25:92].any() for v in variants
    ]
    assert sum(bridged) <= 6
    assert not bridge_openings(_slanted_junction(4), spur_px=5, **JUNCTION_KWARGS)[95:106, 25:92].any()


def test_a_free_wall_end_beside_a_slanted_junction_is_still_bridged() -> None:
    wall = _slanted_junction(4)
    wall[95:106, 60:73] = False  # an opening over x 60-72: the wall's piece on the right ends free at x 73
    wall[98:103, 20:60] = True
    assert bridge_openings(wall, spur_px=5, **JUNCTION_KWARGS)[98:103, 62:71].all(axis=1).any()


def test_prune_spurs_drops_short_branches_and_keeps_long_ones_whole() -> None:
    skeleton = np.zeros((40, 60), np.uint8)
    skeleton[20, 5:55] = 1  # a long wall
    skeleton[17:20, 30] = 1  # a 3 px spur
    skeleton[5:20, 45] = 1  # a 15 px branch
    pruned = prune_spurs(skeleton, 4)
    assert not pruned[17:19, 30].any()  # what is left of it is no tip: a bump on the wall line
    assert (pruned[20, 5:55] == 1).all() and (pruned[5:20, 45] == 1).all()


def _diagonal_wall_with_a_door() -> np.ndarray:
    """A square room crossed by a wall at 45 degrees, opened over 30 px in its middle (a door)."""
    return _drawn_walls(200, [((20, 180), (85, 115)), ((115, 85), (180, 20))]) > 0


def test_a_door_in_a_slanted_wall_is_bridged_along_the_slanted_direction() -> None:
    wall = _diagonal_wall_with_a_door()
    slanted = slanted_angles(wall, 0.0)
    assert len(slanted) == 1 and np.degrees(slanted[0]) == pytest.approx(45.0, abs=2.0)
    kwargs = dict(max_gap_px=60, min_run_px=12, corner_px=2, theta=0.0, hollow_px=8, spur_px=5)
    assert not bridge_openings(wall, **kwargs).any()  # the two dominant directions alone miss it
    bridged = bridge_openings(wall, slanted=slanted, **kwargs)
    diagonal = [bridged[v - 2 : v + 3, 200 - v - 2 : 200 - v + 3].any() for v in range(90, 111)]
    assert all(diagonal) and bridged.sum() < 150


def test_manhattan_walls_have_no_slanted_directions() -> None:
    for angle in (0.0, 25.0):
        wall = _walls(angle)
        assert slanted_angles(wall, dominant_angle(wall)) == []


def test_a_wall_scanned_as_its_two_faces_is_bridged_at_its_free_end() -> None:
    """A thick wall seen as the outlines of its faces (hollow, 6 px thick), opened over x 80-120."""
    wall = np.zeros((200, 200), bool)
    wall[20:24, 20:180] = wall[176:180, 20:180] = wall[20:180, 20:24] = wall[20:180, 176:180] = True
    for x0, x1 in ((20, 80), (120, 180)):
        wall[97, x0:x1] = wall[103, x0:x1] = True
        wall[97:104, x0] = wall[97:104, x1 - 1] = True
    bridged = bridge_openings(wall, max_gap_px=60, min_run_px=20, corner_px=2, theta=0.0, hollow_px=8)
    assert bridged[97:104, 82:118].all(axis=1).any()


def test_dotted_walls_are_joined_along_the_walls_only() -> None:
    wall = np.zeros((100, 200), bool)
    wall[50, 10:190:4] = True  # a wall sampled every 4 px (3 px gaps)
    wall[50, 100:116] = False  # a 16 px door
    rr = np.arange(56, 96)
    wall[rr, rr + 40] = True  # a diagonal (slanted) wall below it
    joined = join_dotted_walls(wall, gap_px=5, min_run_px=12, theta=0.0)
    assert joined[50, 10:98].all() and joined[50, 118:186].all()
    assert not joined[50, 101:115].any()  # the door stays open
    assert not joined[[49, 51]].any()  # the wall does not grow sideways
    assert (joined[56:] == wall[56:]).all()  # a slanted wall is left as it was


def test_a_dotted_wall_in_a_slanted_direction_is_joined_along_it() -> None:
    """A slanted wall far from the stations is dotted like any other: joined along its own direction when the
    walls have one, and left as it was by the dominant pair alone."""
    wall = np.zeros((120, 120), bool)
    wall[60, 70:115] = True  # a wall along the dominant direction
    rr = np.arange(10, 110)
    dotted = rr[(rr // 4) % 2 == 0]  # a 45-degree wall sampled in 4 px dashes with 4 px gaps
    wall[dotted, dotted] = True
    span = np.arange(dotted[0], dotted[-1] + 1)
    joined = join_dotted_walls(wall, gap_px=6, min_run_px=12, theta=0.0, slanted=[np.pi / 4])
    assert joined[span, span].all()
    assert (join_dotted_walls(wall, gap_px=6, min_run_px=12, theta=0.0)[span, span] == wall[span, span]).all()
    assert not joined[span[:-1] + 1, span[:-1]].any()  # not grown sideways


def test_a_sparsely_dotted_wall_is_joined_across_long_gaps_but_a_door_stays_open() -> None:
    """A far wall of a sparse scan: 2 px dots 12 px apart (10 px gaps, 0.5 m at 0.05 m/px), one dot missing
    where a 22 px door is."""
    wall = np.zeros((100, 240), bool)
    for x in range(10, 227, 12):
        wall[50, x : x + 2] = x != 118
    short = join_dotted_walls(wall, gap_px=5, min_run_px=12, theta=0.0)
    joined = join_dotted_walls(wall, gap_px=5, min_run_px=12, theta=0.0, long_gap_px=12, sigma_px=8)
    assert (short == wall).all()  # the short join alone leaves the dots as they were
    assert joined[50, 10:108].all() and joined[50, 130:228].all()
    assert not joined[50, 108:130].any()  # the door, wider than the long gap, stays open
    assert not joined[[49, 51]].any()  # the wall does not grow sideways


def test_long_gaps_are_not_closed_in_a_dotted_face_beside_a_solid_wall() -> None:
    """A solid wall (rows 50-51, x 20-219) with its second face seen as dots 12 px apart two rows below it: joining the
    dots would only thicken the wall, so the long join leaves them; the same dots alone are joined."""
    dots = np.zeros((100, 240), bool)
    for x in range(22, 216, 12):
        dots[53, x : x + 2] = True
    solid = dots.copy()
    solid[50:52, 20:220] = True
    args = {"gap_px": 5, "min_run_px": 12, "theta": 0.0, "long_gap_px": 12, "sigma_px": 8, "side_px": 2}
    assert (join_dotted_walls(solid, **args) == join_dotted_walls(solid, 5, 12, 0.0)).all()
    assert join_dotted_walls(dots, **args)[53, 22:216].all()


def test_long_gaps_are_not_closed_across_the_corner_of_two_walls_at_an_acute_angle() -> None:
    """Two 3 px walls meeting at 40 degrees: a long join along the rows would cut the corner between them, but
    the pixels there run in the walls' own directions (``wall_orientation``), so the long join adds nothing."""
    img = np.zeros((160, 200), np.uint8)
    angle = np.radians(40.0)
    cv2.line(img, (20, 140), (180, 140), 1, 3)
    cv2.line(img, (20, 140), (int(20 + 170 * np.cos(angle)), int(140 - 170 * np.sin(angle))), 1, 3)
    wall = img > 0
    short = join_dotted_walls(wall, gap_px=5, min_run_px=12, theta=0.0)
    joined = join_dotted_walls(wall, gap_px=5, min_run_px=12, theta=0.0, long_gap_px=12, sigma_px=8)
    assert (joined == short).all()
    assert not (join_dotted_walls(wall, gap_px=12, min_run_px=12, theta=0.0) == short).all()  # a plain long close
    along = np.degrees(wall_orientation(wall, sigma_px=8))
    assert abs(along[140, 120]) < 3
    assert abs(abs(along[int(140 - 100 * np.sin(angle)), int(20 + 100 * np.cos(angle))]) - 40) < 3


def test_upper_band_sits_above_furniture_and_below_the_ceiling() -> None:
    lo, hi = upper_band(0.0, 2.7)
    assert lo == pytest.approx(2.25) and hi == pytest.approx(2.6)
    lo, hi = upper_band(10.0, 12.4)  # a low storey: the band stays 0.2 m deep
    assert lo == pytest.approx(12.1) and hi == pytest.approx(12.3)


def test_walls_of_the_top_band_drop_furniture_but_keep_walls() -> None:
    shape = (80, 80)
    extent = np.zeros(shape)
    extent[10:70, 10:12] = extent[10:70, 68:70] = 20  # two walls, floor to ceiling
    extent[30:50, 30:32] = 15  # a wardrobe's side
    upper = np.zeros(shape)
    upper[10:70, 10:12] = upper[10:70, 68:70] = 3
    density = np.where(extent > 0, 1.0, 0.1)
    with_band = compute_evidence(density, 0.05, wall_extent=extent, upper_extent=upper)
    without = compute_evidence(density, 0.05, wall_extent=extent)
    assert without.wall[40, 30] and not with_band.wall[40, 30]
    assert with_band.wall[40, 10] and with_band.wall[40, 69]


def test_top_band_that_misses_the_walls_is_ignored() -> None:
    shape = (80, 80)
    extent = np.zeros(shape)
    extent[10:70, 10:12] = extent[10:70, 68:70] = 20
    upper = np.zeros(shape)
    upper[10:20, 10:12] = 3  # the upper walls went unscanned: only a stub reaches the band
    density = np.where(extent > 0, 1.0, 0.1)
    evidence = compute_evidence(density, 0.05, wall_extent=extent, upper_extent=upper)
    assert evidence.wall[40, 10] and evidence.wall[40, 69]


@pytest.mark.parametrize("angle", [0.0, 5.0, 12.0, 30.0, 44.7, 88.0])
def test_dominant_direction_ignores_slanted_walls(angle: float) -> None:
    """Two diagonal walls across a rectangle of walls used to pull the estimate 2.5-3 degrees off."""
    img = np.zeros((400, 400), np.uint8)
    cv2.rectangle(img, (60, 60), (340, 300), 1, 3)
    cv2.line(img, (60, 300), (340, 60), 1, 3)
    cv2.line(img, (60, 200), (200, 60), 1, 3)
    rotation = cv2.getRotationMatrix2D((200, 200), angle, 1.0)
    wall = cv2.warpAffine(img, rotation, (400, 400), flags=cv2.INTER_LINEAR) > 0
    estimate = np.degrees(dominant_angle(wall))
    assert abs((estimate - (-angle) % 90.0 + 45.0) % 90.0 - 45.0) < 0.5


def test_enclosed_by_keeps_walls_near_the_image_border_apart_from_it() -> None:
    wall = np.zeros((60, 80), bool)
    wall[3, 3:77] = wall[56, 3:77] = wall[3:57, 3] = wall[3:57, 76] = True  # a room 3 px from the border
    wall[30, 3:30] = True
    enclosed = enclosed_by(wall, closing_px=10)
    assert enclosed[10:50, 10:70].all()
    assert not enclosed[0, :].any() and not enclosed[:, 0].any()  # the outside stays outside


def test_unscanned_floor_enclosed_by_walls_and_a_wide_door_is_interior() -> None:
    """A 1.5 m door (wider than the enclosure's closing) between two rooms; a 1.4 m square of the left
    room's floor against its walls has no points."""
    image = draw_map((80, 160), [rect(10, 10, 90, 70), rect(90, 10, 150, 70)], doors=[((90, 25), (90, 55))])
    image[12:40, 12:40] = 0.0
    with_doors = compute_evidence(image, 0.05)
    without = compute_evidence(image, 0.05, config=EvidenceConfig(enclose_openings=False))
    assert with_doors.interior[15:38, 15:38].all()
    assert not without.interior[20:33, 20:33].any()
    assert not with_doors.interior[:, :8].any() and not with_doors.interior[:8].any()  # nothing outside


def test_evidence_lists_the_slanted_wall_directions_that_room_outlines_keep() -> None:
    walls = _diagonal_wall_with_a_door()
    image = np.zeros(walls.shape, np.float32)
    image[20:181, 20:181] = 0.15
    manhattan = compute_evidence(np.where(_drawn_walls(200, []) > 0, 1.0, image), 0.05)
    assert manhattan.slanted == ()
    evidence = compute_evidence(np.where(walls, 1.0, image), 0.05)
    assert len(evidence.slanted) == 1 and np.degrees(evidence.slanted[0]) == pytest.approx(45.0, abs=2.0)
