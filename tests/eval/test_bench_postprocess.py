"""bench/postprocess.py: post-processing variants replayed on one search per scene."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from bench import postprocess as bench
from services.errors import InputError
from services.eval.floorplan import aggregate, evaluate_plan
from services.floorplan.pipeline import FloorplanOptions, run_floorplan, with_method
from services.io.geojson import read_plan
from services.sim.dataset import write_dataset


@pytest.fixture(scope="module")
def scenes(tmp_path_factory: pytest.TempPathFactory) -> Path:
    folder = tmp_path_factory.mktemp("sim")
    write_dataset("s3d-like", 2, 3, folder)
    return folder


def test_baseline_reproduces_the_pipeline_and_variants_apply(scenes: Path, tmp_path: Path, capsys) -> None:
    out = tmp_path / "pp.json"
    args = ["--data", str(scenes), "--method", "classical", "--variant", "none:min_room_m2=1000", "--out", str(out)]
    assert bench.main(args) == 0
    rows = {row["variant"]: row for row in json.loads(out.read_text())["rows"]}
    assert "baseline" in capsys.readouterr().out
    options = with_method(FloorplanOptions(), "classical")
    direct = [
        evaluate_plan(run_floorplan(truth.with_suffix(".ply"), options).plan, read_plan(truth))
        for truth in sorted(scenes.glob("scene_*.geojson"))
    ]
    assert rows["baseline"]["report"] == aggregate(direct).to_dict()
    assert rows["baseline"]["report"]["totals"]["pred_rooms"] > 0
    assert rows["none"]["report"]["totals"]["pred_rooms"] == 0  # every room under 1000 m2 is dropped


def test_bad_variants_are_rejected() -> None:
    assert bench.parse_variant("tight:merge_px=3,complete=false") == ("tight", {"merge_px": 3.0, "complete": False})
    with pytest.raises(InputError, match="not a PostprocessConfig field"):
        bench.parse_variant("x:no_such=1")
    with pytest.raises(InputError, match="no name"):
        bench.parse_variant(":merge_px=3")
