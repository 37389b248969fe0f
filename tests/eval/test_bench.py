"""The floor-plan benchmark harness on tiny synthetic folders (no pipeline needed)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from PIL import Image
from shapely.geometry import box

from bench import floorplan as bench
from services.errors import InputError
from services.floorplan.plan import FloorPlan, Room
from services.floorplan.transform import PixelTransform
from services.io.geojson import read_plan, write_plan
from services.io.ply import write_ply


@pytest.fixture
def scenes(tmp_path: Path) -> Path:
    folder = tmp_path / "sim"
    folder.mkdir()
    rng = np.random.default_rng(0)
    for k in range(3):
        rooms = [Room(box(0, 0, 4, 3)), Room(box(4.2, 0, 8, 3)), Room(box(0, 3.2, 8, 6 + k))]
        plan = FloorPlan(rooms)
        if k == 0:  # one scene carries its evaluation frame, the others get a fitted one
            plan.metadata["transform"] = PixelTransform(-1.0, 8.0, 0.04, 256, 256).to_dict()
        write_plan(plan, folder / f"scene_{k:05d}.geojson")
        write_ply(folder / f"scene_{k:05d}.ply", rng.random((200, 3)) * [8, 6, 3])
    (folder / "notes.geojson").write_text("{}")  # truth without a scan is not a scene
    return folder


def test_oracle_scores_100_and_the_json_is_written(scenes: Path, tmp_path: Path, capsys) -> None:
    out = tmp_path / "result.json"
    assert bench.main(["--data", str(scenes), "--methods", "oracle", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "oracle" in printed and "100.0/100.0/100.0" in printed and "MonteFloor room 0.96/0.94" in printed
    row = json.loads(out.read_text())["rows"][0]
    assert row["scenes"] == 3 and row["failures"] == []
    assert row["report"]["room"]["f1"] == 1.0 and row["report"]["angle"]["f1"] == 1.0
    assert row["report"]["mean_iou"] == pytest.approx(1.0)
    assert row["seconds"]["median"] is not None and row["peak_memory_mib"] >= 0


def test_a_method_missing_a_room_and_a_failing_method(scenes: Path) -> None:
    def drop_last(scene: Path) -> FloorPlan:
        return FloorPlan(read_plan(scene.with_suffix(".geojson")).rooms[:2])

    def broken(scene: Path) -> FloorPlan:
        raise InputError("cannot read this scan")

    pairs = bench.find_scenes(scenes)
    assert [p[0].name for p in pairs] == ["scene_00000.ply", "scene_00001.ply", "scene_00002.ply"]
    partial = bench.run_scenes("partial", drop_last, pairs, "sim").summary()
    assert partial["report"]["room"]["recall"] == pytest.approx(2 / 3)
    assert partial["report"]["room"]["precision"] == 1.0
    failed = bench.run_scenes("broken", broken, pairs, "sim").summary()
    assert len(failed["failures"]) == 3 and "cannot read this scan" in failed["failures"][0]
    assert failed["report"]["room"]["f1"] == 0.0 and failed["seconds"]["median"] is None
    table = bench.format_table([partial, failed])
    assert "100.0/66.7/80.0" in table and table.splitlines()[-1].rstrip().endswith("3")


def test_real_map_path_with_a_synthetic_map(tmp_path: Path, capsys) -> None:
    maps = tmp_path / "maps"
    maps.mkdir()
    grey = np.full((60, 90), 180, np.uint8)
    grey[5:55, 5:40] = 255
    grey[5:55, 42:85] = 255
    grey[20:30, 55:65] = 0  # a pillar: a room with a hole
    Image.fromarray(grey).save(maps / "tiny_gt_segmentation.png")
    Image.fromarray(np.where(grey == 255, 255, 0).astype(np.uint8)).save(maps / "tiny.png")
    out = tmp_path / "maps.json"
    assert bench.main(["--no-sim", "--real-maps", str(maps), "--methods", "oracle", "--out", str(out)]) == 0
    row = json.loads(out.read_text())["rows"][0]
    assert row["data"] == "real occupancy maps" and row["report"]["corner"] is None
    assert row["report"]["room"]["f1"] == 1.0 and row["report"]["mean_iou"] == 1.0
    assert row["bormann"] == {"recall": 1.0, "precision": 1.0}
    assert "Bormann R 100.0" in capsys.readouterr().out


def test_missing_real_maps_are_skipped_with_a_message(tmp_path: Path, capsys) -> None:
    out = tmp_path / "none.json"
    assert (
        bench.main(["--no-sim", "--real-maps", str(tmp_path / "absent"), "--methods", "oracle", "--out", str(out)]) == 0
    )
    assert "real maps skipped" in capsys.readouterr().out


def test_bad_options(tmp_path: Path) -> None:
    with pytest.raises(InputError, match="unknown method"):
        bench.build_methods(["magic"], 10, 0)
    with pytest.raises(InputError, match="no scenes"):
        bench.find_scenes(tmp_path)
