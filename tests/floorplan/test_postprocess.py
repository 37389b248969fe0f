"""Post-processing of the selected rooms: spikes cut off before the polygons go to metres."""

from __future__ import annotations

import numpy as np

from services.floorplan.postprocess import PostprocessConfig, drop_spikes, postprocess
from services.floorplan.transform import PixelTransform

# A room whose two vertices refinement dragged far out along a thin sliver (s3d-plans scene 3).
SPIKED = np.array([[220, 108], [172, 103], [156, 103], [156, 30], [70, 31], [70, 95], [30, 95]], float)


def test_spike_tips_are_dropped_sharpest_first() -> None:
    out = drop_spikes(SPIKED, 12.0)
    assert len(out) == 4  # the two tips, then the vertex the sliver's base became a spike at
    assert out[:, 0].min() >= 70 and out[:, 0].max() <= 156
    square = np.array([[0, 0], [10, 0], [10, 10], [0, 10]], float)
    assert len(drop_spikes(square, 12.0)) == 4


def test_postprocessed_room_is_the_rectangle_without_its_spike() -> None:
    frame = PixelTransform(origin_x=0.0, origin_y=10.0, metres_per_pixel=0.05, width=300, height=200)
    ((poly, index),) = postprocess([[SPIKED]], [1.0], frame, PostprocessConfig(complete=False))
    assert index == 0
    assert len(poly.exterior.coords) == 5  # four corners, closed
    x0, _, x1, _ = poly.bounds
    assert x0 >= 70 * 0.05 - 1e-6 and x1 <= 156 * 0.05 + 1e-6


def _box(u0: float, v0: float, u1: float, v1: float) -> np.ndarray:
    return np.array([[u0, v0], [u1, v0], [u1, v1], [u0, v1]], float)


def test_room_wholly_inside_a_better_room_is_dropped() -> None:
    # s3d-plans scene 3: completing an L-shaped room through its corner swallowed a small room beside it.
    frame = PixelTransform(origin_x=0.0, origin_y=10.0, metres_per_pixel=0.05, width=300, height=300)
    big, inner = [_box(20, 20, 220, 220)], [_box(30, 30, 80, 80)]
    out = postprocess([big, inner], [0.8, 0.6], frame, PostprocessConfig(complete=False, regularise_deg=0))
    assert [index for _, index in out] == [0]
    assert abs(out[0][0].area - (200 * 0.05) ** 2) < 1e-6


def test_lower_scored_room_gives_up_the_shared_area() -> None:
    frame = PixelTransform(origin_x=0.0, origin_y=10.0, metres_per_pixel=0.05, width=300, height=300)
    left, right = [_box(20, 20, 120, 120)], [_box(100, 20, 220, 120)]
    config = PostprocessConfig(complete=False, regularise_deg=0)
    out = {index: poly for poly, index in postprocess([left, right], [0.6, 0.8], frame, config)}
    assert set(out) == {0, 1}
    assert out[0].intersection(out[1]).area < 1e-6
    assert abs(out[1].area - (120 * 100) * 0.05**2) < 1e-6  # the better room is kept whole
    assert abs(out[0].area - (80 * 100) * 0.05**2) < 1e-6


def test_a_small_room_the_scan_barely_supports_is_dropped() -> None:
    """A room under ``min_score_under_m2`` scoring under ``min_score`` (nonmanhattan scene 9: a 1.3 m2 sliver
    scored 0.50, walls along little of its outline) is no room; a large one is floor all the same, and
    ``min_score=0`` keeps every room."""
    frame = PixelTransform(origin_x=0.0, origin_y=10.0, metres_per_pixel=0.05, width=300, height=300)
    rooms = [[_box(20, 20, 120, 120)], [_box(140, 20, 180, 60)], [_box(140, 140, 280, 280)]]  # 25, 4, 49 m2
    config = PostprocessConfig(complete=False, regularise_deg=0)
    kept = postprocess(rooms, [0.7, 0.5, 0.5], frame, config)
    assert [index for _, index in kept] == [0, 2]
    config = PostprocessConfig(complete=False, regularise_deg=0, min_score=0.0)
    assert sorted(index for _, index in postprocess(rooms, [0.7, 0.5, 0.5], frame, config)) == [0, 1, 2]


def test_a_shallow_overlap_stays_cut_after_the_vertices_are_merged() -> None:
    """s3d-sparse scene 11: a room reaching 2.5 px into the better room over part of its side; merging the cut's
    vertices (under merge_px apart) used to put a wedge back, and the evaluator counts both rooms as unclean.
    One under ``overlap_px`` deep stays."""
    frame = PixelTransform(origin_x=0.0, origin_y=10.0, metres_per_pixel=0.05, width=300, height=300)
    better = [_box(60, 20, 140, 100)]
    config = PostprocessConfig(complete=False, regularise_deg=0)
    for depth, cut in ((2.5, True), (0.8, False)):
        worse = [np.array([[20, 100 - depth], [140, 100 - depth], [140, 160], [20, 160]], float)]
        out = {index: poly for poly, index in postprocess([better, worse], [0.8, 0.6], frame, config)}
        assert set(out) == {0, 1}
        assert abs(out[0].area - (80 * 80) * 0.05**2) < 1e-6  # the better room is kept whole
        shared = out[0].intersection(out[1])
        assert shared.area < 1e-6 if cut else 0 < shared.area < 80 * 1.0 * 0.05**2
        assert out[1].area > (120 * 60) * 0.05**2


def test_post_processing_squares_an_unsupported_diagonal_unless_walls_run_that_way() -> None:
    # A 4 x 3 m room whose corner the contour cut by a 1 m diagonal; no wall evidence under it.
    frame = PixelTransform(origin_x=0.0, origin_y=10.0, metres_per_pixel=0.05, width=120, height=80)
    ring = np.array([[0, 0], [60, 0], [80, 20], [80, 60], [0, 60]], float)
    wall = np.zeros((80, 120), bool)
    config = PostprocessConfig(complete=False)
    ((square, _),) = postprocess([[ring]], [1.0], frame, config, theta=0.0, wall=wall)
    assert len(square.exterior.coords) == 5 and abs(square.area - 4.0 * 3.0) < 1e-6
    ((kept, _),) = postprocess([[ring]], [1.0], frame, config, theta=0.0, wall=wall, slanted=[np.pi / 4])
    assert len(kept.exterior.coords) == 6


def test_no_slivers_of_vertices_where_a_room_is_cut_at_a_better_rooms_corner() -> None:
    # s3d-plans scene 8: the final cut against the better room left three vertices within 0.7 px of each other.
    frame = PixelTransform(origin_x=0.0, origin_y=20.0, metres_per_pixel=0.05, width=400, height=400)
    hall = np.array(
        [[57.2, 196.3], [57.7, 230.4], [119.2, 230.6], [124.5, 246.6], [172.2, 230.4], [172.5, 324.7], [247.3, 323.3]]
        + [[247.3, 282.1], [276.8, 281.4], [276.3, 228.9], [321.6, 228.0], [321.3, 201.6], [282.6, 202.3]]
        + [[283.8, 105.6], [196.2, 102.2], [193.5, 197.7]]
    )
    room = np.array([[143.3, 232.4], [142.5, 244.7], [128.1, 244.1], [128.0, 323.2], [172.5, 324.3], [172.6, 231.8]])

    def closest_vertices(config: PostprocessConfig) -> float:
        out = postprocess([[hall], [room]], [0.69, 0.72], frame, config)
        assert len(out) == 2
        gaps = []
        for poly, _ in out:
            px = frame.to_pixels(np.asarray(poly.exterior.coords)[:-1])
            gaps.append(np.hypot(*(np.roll(px, -1, 0) - px).T).min())
        return min(gaps)

    plain = PostprocessConfig(complete=False, regularise_deg=0)
    assert closest_vertices(plain) >= plain.tidy_px
    assert closest_vertices(PostprocessConfig(complete=False, regularise_deg=0, tidy_px=0.0)) < 1.0  # without: slivers


def test_a_short_jog_is_merged_while_snapping_so_corners_stay_right_angles() -> None:
    # s3d-like scene 8: snapping left a 2.2 px jog, whose two vertices the final clean (merge_px = 5) then merged
    # into one, tilting the edges on either side by 2-5 degrees.
    frame = PixelTransform(origin_x=0.0, origin_y=20.0, metres_per_pixel=0.05, width=300, height=300)
    refined = np.array(
        [[152.9, 110.4], [151.9, 109.5], [152.2, 154.9], [193.5, 154.4], [193.7, 118.5], [189.2, 118.6]]
        + [[189.6, 110.6], [188.8, 110.0]]
    )
    config = PostprocessConfig(complete=False)
    ((poly, _),) = postprocess([[refined]], [1.0], frame, config, theta=np.radians(89.937))
    ring = frame.to_pixels(np.asarray(poly.exterior.coords)[:-1])
    edges = np.roll(ring, -1, axis=0) - ring
    tilt = np.degrees(np.arctan2(np.abs(edges[:, 1]), np.abs(edges[:, 0])))
    assert len(ring) == 4
    assert np.all(np.minimum(tilt, 90 - tilt) < 0.5)  # every edge on the walls' two directions


def test_a_vertex_turning_by_under_8_degrees_is_no_corner() -> None:
    frame = PixelTransform(origin_x=0.0, origin_y=20.0, metres_per_pixel=0.05, width=300, height=300)
    bent = np.array([[20.0, 20.0], [120.0, 20.0], [220.0, 30.5], [220.0, 200.0], [20.0, 200.0]])  # 6 degrees at u=120
    ((poly, _),) = postprocess([[bent]], [1.0], frame, PostprocessConfig(complete=False, regularise_deg=0))
    assert len(poly.exterior.coords) - 1 == 4
    sharper = bent.copy()
    sharper[2, 1] = 45.0  # 14 degrees: a corner
    ((poly, _),) = postprocess([[sharper]], [1.0], frame, PostprocessConfig(complete=False, regularise_deg=0))
    assert len(poly.exterior.coords) - 1 == 5


def test_a_small_space_the_scanner_never_saw_is_dropped() -> None:
    """A room under ``min_seen_under_m2`` whose floor the scan saw under ``min_seen`` times as densely as all the
    rooms' together (s3d-plans scene 12: a 0.5 m wall cavity, no floor point in it) is no room; a large enclosed
    space is one, seen or not, and ``min_seen=0`` keeps every room."""
    frame = PixelTransform(origin_x=0.0, origin_y=10.0, metres_per_pixel=0.05, width=300, height=300)
    rooms = [[_box(20, 20, 120, 120)], [_box(140, 20, 180, 60)], [_box(140, 140, 280, 280)], [_box(200, 20, 240, 60)]]
    seen = [1.2, 0.2, 0.2, 0.8]  # 25 m2 seen, 4 m2 unseen, 49 m2 unseen, 4 m2 seen
    config = PostprocessConfig(complete=False, regularise_deg=0)
    assert sorted(index for _, index in postprocess(rooms, [0.7] * 4, frame, config, seen=seen)) == [0, 2, 3]
    assert len(postprocess(rooms, [0.7] * 4, frame, config)) == 4
    config = PostprocessConfig(complete=False, regularise_deg=0, min_seen=0.0)
    assert len(postprocess(rooms, [0.7] * 4, frame, config, seen=seen)) == 4


def test_the_pipeline_drops_small_rooms_whose_floor_the_scan_never_saw() -> None:
    """``compute_evidence`` keeps the floor points' pixels of a scan and ``clean_selection`` judges the rooms by
    them: of two rooms of a drawn map, the small one without floor points goes."""
    from services.floorplan.evidence import compute_evidence
    from services.floorplan.pipeline import clean_selection
    from tests.floorplan.synthetic import draw_map, rect

    image = draw_map((120, 200), [rect(10, 10, 130, 110), rect(134, 10, 190, 60)])
    seen = np.zeros(image.shape, bool)
    seen[::2, :130:2] = True  # the floor points of the large room only
    evidence = compute_evidence(image, 0.05, slab_seen=seen)
    assert evidence.seen is not None and evidence.seen.sum() == seen.sum() and evidence.faces
    assert not compute_evidence(image, 0.05, known_free=image < 0.5).faces
    frame = PixelTransform(origin_x=0.0, origin_y=6.0, metres_per_pixel=0.05, width=200, height=120)
    rooms = [[_box(12, 12, 128, 108)], [_box(136, 12, 188, 58)]]  # 29 m2 seen, 6 m2 unseen
    kept = clean_selection(rooms, [0.8, 0.8], evidence, frame, regularise_deg=0.0)
    assert [index for _, index in kept] == [0]
    evidence.seen[:60, 134:190:2] = True
    assert [index for _, index in clean_selection(rooms, [0.8, 0.8], evidence, frame, 0.0)] == [0, 1]
