"""``montescan eval`` and the file formats it reads."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from shapely.geometry import Polygon

from cli.main import main
from services.errors import InputError
from services.eval.inputs import evaluate_files, evaluate_folders
from services.floorplan.plan import FloorPlan, Room
from services.floorplan.transform import PixelTransform
from services.io.geojson import write_plan

TRANSFORM = PixelTransform(origin_x=2.0, origin_y=15.0, metres_per_pixel=0.06, width=256, height=256)
RINGS = [
    [[20, 20], [120, 20], [120, 100], [20, 100]],
    [[120, 20], [220, 20], [220, 100], [120, 100]],
    [[20, 100], [220, 100], [220, 200], [20, 200]],
]


def plan(rooms: list, transform: PixelTransform | None = TRANSFORM) -> FloorPlan:
    result = FloorPlan([Room(Polygon(TRANSFORM.to_metres(np.array(r, float)))) for r in rooms])
    if transform is not None:
        result.metadata["transform"] = transform.to_dict()
    return result


def test_geojson_pair_uses_the_ground_truth_transform(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    write_plan(plan(RINGS), tmp_path / "gt.geojson")
    write_plan(plan(RINGS[:2], transform=None), tmp_path / "pred.geojson")
    out = tmp_path / "out" / "eval.json"
    assert main(["eval", str(tmp_path / "pred.geojson"), str(tmp_path / "gt.geojson"), "--json", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "room            100.0     66.7     80.0" in printed
    data = json.loads(out.read_text())
    assert data["report"]["totals"]["correct_rooms"] == 2
    assert data["report"]["corner"]["recall"] == pytest.approx(8 / 12)


def test_folders_pair_by_stem_and_score_missing_scenes_zero(tmp_path: Path) -> None:
    (tmp_path / "gt").mkdir()
    (tmp_path / "pred").mkdir()
    write_plan(plan(RINGS), tmp_path / "gt" / "scene_00000.geojson")
    (tmp_path / "gt" / "scene_00001.json").write_text(json.dumps({"rooms": RINGS}))
    (tmp_path / "gt" / "scene_00001.ply").write_bytes(b"ignored")
    write_plan(plan(RINGS), tmp_path / "pred" / "scene_00000.geojson")
    scores, missing = evaluate_folders(tmp_path / "pred", tmp_path / "gt")
    assert missing == ["scene_00001"]
    assert [s.room_recall for s in scores] == [1.0, 0.0]
    np.save(tmp_path / "pred" / "scene_00001.npy", np.array([r + r[:1] for r in RINGS], dtype=np.uint8))
    scores, missing = evaluate_folders(tmp_path / "pred", tmp_path / "gt")
    assert missing == [] and scores[1].angle_hits == 12  # a regular (R, n, 2) array of closed rings


def test_pixel_json_with_holes(tmp_path: Path) -> None:
    room = [[[20, 20], [120, 20], [120, 120], [20, 120]], [[50, 50], [90, 50], [90, 90], [50, 90]]]
    (tmp_path / "gt.json").write_text(json.dumps({"rooms": [room]}))
    (tmp_path / "pred.json").write_text(json.dumps({"rooms": [room[0]]}))
    score = evaluate_files(tmp_path / "pred.json", tmp_path / "gt.json")
    assert (score.gt_vertices, score.corner_hits) == (8, 4)


@pytest.mark.parametrize(
    ("name", "content", "message"),
    [
        ("gt.json", "{not json", "cannot read JSON"),
        ("gt.json", '{"walls": []}', "expected an object"),
        ("gt.geojson", '{"type": "Feature"}', "FeatureCollection"),
        ("gt.geojson", '{"type": "FeatureCollection", "features": [{"properties": {}}]}', "malformed GeoJSON"),
        ("gt.txt", "", "unsupported file type"),
        ("gt.json", '{"rooms": [[[0, 0], [5, 5]]]}', "at least 3"),
    ],
)
def test_bad_files_are_input_errors(tmp_path: Path, name: str, content: str, message: str) -> None:
    (tmp_path / name).write_text(content)
    (tmp_path / "pred.json").write_text(json.dumps({"rooms": RINGS}))
    with pytest.raises(InputError, match=message):
        evaluate_files(tmp_path / "pred.json", tmp_path / name)


def test_metric_prediction_needs_a_transform_against_pixel_truth(tmp_path: Path) -> None:
    (tmp_path / "gt.json").write_text(json.dumps({"rooms": RINGS}))
    write_plan(plan(RINGS, transform=None), tmp_path / "pred.geojson")
    with pytest.raises(InputError, match="montescan.transform"):
        evaluate_files(tmp_path / "pred.geojson", tmp_path / "gt.json")
    write_plan(plan(RINGS), tmp_path / "pred.geojson")
    assert evaluate_files(tmp_path / "pred.geojson", tmp_path / "gt.json").room_precision == 1.0


def test_cli_reports_bad_input_with_exit_code_2(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    (tmp_path / "gt.json").write_text("[]")
    (tmp_path / "pred.json").write_text("[]")
    assert main(["eval", str(tmp_path / "pred.json"), str(tmp_path / "gt.json")]) == 2
    assert "montescan eval: error:" in capsys.readouterr().err
    assert main(["eval", str(tmp_path), str(tmp_path / "gt.json")]) == 2
