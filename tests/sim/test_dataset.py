"""``montescan sim`` datasets: files readable, ground truth in metres with the evaluation frame."""

from __future__ import annotations

import json

import numpy as np
import pytest
from plyfile import PlyData

from cli.main import main
from services.errors import InputError, LimitExceeded
from services.floorplan.density import density_map
from services.floorplan.transform import PixelTransform
from services.io.geojson import read_plan
from services.sim import generate_scene, write_dataset


def read_ply(path) -> tuple[np.ndarray, np.ndarray]:
    vertex = PlyData.read(str(path))["vertex"]
    assert vertex["x"].dtype == np.float32 and vertex["red"].dtype == np.uint8
    xyz = np.column_stack([vertex["x"], vertex["y"], vertex["z"]])
    return xyz, np.column_stack([vertex["red"], vertex["green"], vertex["blue"]])


def test_cli_writes_scans_plans_density_and_index(tmp_path, capsys) -> None:
    out = tmp_path / "data"
    assert main(["sim", "--preset", "s3d-like", "--count", "2", "--seed", "3", "--out", str(out), "--density"]) == 0
    index = json.loads((out / "index.json").read_text())
    assert index["preset"] == "s3d-like" and index["seed"] == 3 and index["count"] == 2
    assert [s["index"] for s in index["scenes"]] == [0, 1]
    for stats in index["scenes"]:
        stem = out / f"scene_{stats['index']:05d}"
        xyz, rgb = read_ply(stem.with_suffix(".ply"))
        assert len(xyz) == stats["points"] and 200_000 <= len(xyz) <= 600_000
        plan = read_plan(stem.with_suffix(".geojson"))
        meta = plan.metadata
        assert (meta["preset"], meta["seed"], meta["index"], meta["units"]) == ("s3d-like", 3, stats["index"], "m")
        assert len(plan.rooms) == stats["rooms"] and 3 <= len(plan.rooms) <= 15
        transform = PixelTransform.from_dict(meta["transform"])
        assert transform == density_map(xyz, size=256).transform  # the evaluator can rebuild the frame
        image = np.load(f"{stem}_density.npy")
        assert image.shape == (256, 256) and np.array_equal(image, density_map(xyz, transform=transform).image)
        corners = transform.to_pixels(np.asarray(plan.rooms[0].polygon.exterior.coords))
        assert corners.min() > 0 and corners.max() < 255  # the plan lies inside the frame
    assert json.loads(capsys.readouterr().out)["count"] == 2


def test_scene_i_does_not_depend_on_the_count(tmp_path) -> None:
    write_dataset("rings", 1, 11, tmp_path / "one")
    write_dataset("rings", 2, 11, tmp_path / "two", workers=2)
    for suffix in (".ply", ".geojson"):
        assert (tmp_path / "one" / f"scene_00000{suffix}").read_bytes() == (
            tmp_path / "two" / f"scene_00000{suffix}"
        ).read_bytes()
    assert (tmp_path / "two" / "scene_00001.ply").read_bytes() != (tmp_path / "two" / "scene_00000.ply").read_bytes()


def test_two_storey_ground_truth_carries_levels(tmp_path) -> None:
    scene = generate_scene("two-storey", 0, 1)
    assert {room.level for room in scene.plan.rooms} == {0, 1}
    storeys = scene.plan.metadata["storeys"]
    assert storeys[1]["floor_z"] > storeys[0]["ceiling_m"]


@pytest.mark.parametrize(
    "argv, code, message",
    [
        (["--count", "0", "--out", "OUT"], 2, "count must be at least 1"),
        (["--count", "100001", "--out", "OUT"], 3, "exceeds the limit"),
        (["--count", "1"], 2, "--out DIR is required"),
    ],
)
def test_cli_bad_input_gets_a_clear_message(tmp_path, capsys, argv, code, message) -> None:
    argv = [str(tmp_path) if a == "OUT" else a for a in argv]
    assert main(["sim", "--preset", "s3d-like", *argv]) == code
    assert message in capsys.readouterr().err


def test_unknown_preset_is_rejected(tmp_path) -> None:
    with pytest.raises(SystemExit):
        main(["sim", "--preset", "nope", "--out", str(tmp_path)])
    with pytest.raises(InputError):
        write_dataset("nope", 1, 0, tmp_path)
    with pytest.raises(LimitExceeded):
        write_dataset("s3d-like", 10**9, 0, tmp_path)


@pytest.mark.real_data
def test_s3d_plans_scene(real_data) -> None:
    scene = generate_scene("s3d-plans", 0, 0)
    assert scene.plan.metadata["source_scene"] == "03250" and len(scene.points) > 100_000


def test_rooms_with_holes_survive_the_geojson_round_trip(tmp_path) -> None:
    write_dataset("rings", 1, 5, tmp_path)
    plan = read_plan(tmp_path / "scene_00000.geojson")
    scene = generate_scene("rings", 5, 0)
    assert sum(len(r.polygon.interiors) for r in plan.rooms) == sum(len(r.polygon.interiors) for r in scene.plan.rooms)
    assert sum(len(r.polygon.interiors) for r in plan.rooms) >= 1
    for read, made in zip(plan.rooms, scene.plan.rooms, strict=True):
        assert read.polygon.symmetric_difference(made.polygon).area < 1e-6


@pytest.mark.real_data
def test_real_shapes_preset_uses_matterport_outlines(real_data) -> None:
    scene = generate_scene("real-shapes", 0, 2)
    assert 3 <= len(scene.plan.rooms) <= 12 and len(scene.points) > 100_000
