"""Rooms completed through unscanned corners, not through walls (services/floorplan/complete.py)."""

from __future__ import annotations

import numpy as np
from shapely.affinity import rotate
from shapely.geometry import Polygon, box

from services.floorplan.complete import complete_rooms


def _room_walls(size: int = 120) -> np.ndarray:
    """Walls of an 80 x 60 px room at (20, 20)-(100, 80), one pixel thick."""
    wall = np.zeros((size, size), bool)
    wall[20, 20:101] = wall[80, 20:101] = True
    wall[20:81, 20] = wall[20:81, 100] = True
    return wall


def test_unscanned_corner_is_filled_to_the_walls() -> None:
    room = box(20, 20, 100, 80).difference(box(85, 20, 100, 35))  # the scan missed the top-right corner
    (done,) = complete_rooms([room], _room_walls(), theta=0.0)
    assert done.symmetric_difference(box(20, 20, 100, 80)).area < 1e-6
    assert len(done.exterior.coords) == 5


def test_l_shaped_room_outlined_by_walls_keeps_its_notch() -> None:
    wall = _room_walls()
    wall[20:36, 84] = True  # the notch is walled: an L-shaped room
    wall[35, 84:101] = True
    room = box(20, 20, 100, 80).difference(box(85, 20, 100, 35))
    (done,) = complete_rooms([room], wall, theta=0.0)
    assert done.equals(room)


def test_completion_does_not_take_a_neighbours_area() -> None:
    room = box(20, 20, 100, 80).difference(box(85, 20, 100, 35))
    neighbour = box(84, 20, 100, 36)
    done, other = complete_rooms([room, neighbour], _room_walls(), theta=0.0)
    assert done.equals(room) and other.equals(neighbour)


def test_rooms_far_from_a_rectangle_are_left_alone() -> None:
    l_shape = box(20, 20, 100, 80).difference(box(60, 20, 100, 50))  # fills 75% of its rectangle
    (done,) = complete_rooms([l_shape], np.zeros((120, 120), bool), theta=0.0)
    assert done.equals(l_shape)


def test_completion_follows_the_dominant_direction() -> None:
    theta = np.radians(20.0)
    room = box(20, 20, 100, 80).difference(box(85, 20, 100, 35))
    turned = rotate(room, theta, origin=(0.0, 0.0), use_radians=True)
    (done,) = complete_rooms([turned], np.zeros((200, 200), bool), theta=theta)
    expected = rotate(box(20, 20, 100, 80), theta, origin=(0.0, 0.0), use_radians=True)
    assert isinstance(done, Polygon) and done.symmetric_difference(expected).area < 1.0
