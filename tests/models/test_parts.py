"""The learned parts by name (``models.parts``), in the CLI and the bench."""

from __future__ import annotations

import json

import pytest

from bench import floorplan as bench
from cli.main import main
from models.parts import learned_parts
from models.segmenter import LearnedSegmenter
from services.errors import InputError
from services.floorplan.metric import NetworkMetric
from tests.floorplan.test_cli import _map


def test_parts_by_name() -> None:
    assert learned_parts() == {}
    parts = learned_parts("learned", "network", device="cpu")
    assert isinstance(parts["segmenter"], LearnedSegmenter) and isinstance(parts["metric"], NetworkMetric)
    with pytest.raises(InputError, match="unknown segmenter"):
        learned_parts("magic")
    with pytest.raises(InputError, match="unknown metric"):
        learned_parts(metric="magic")


def test_bench_methods_take_learned_variants() -> None:
    assert set(bench.build_methods(["full", "full+learned", "dp+seg", "mcts+metric"], 10, 0)) == {
        "full",
        "full+learned",
        "dp+seg",
        "mcts+metric",
    }
    with pytest.raises(InputError, match="unknown method"):
        bench.build_methods(["full+magic"], 10, 0)


def test_floorplan_cli_runs_with_the_learned_parts(tmp_path) -> None:
    out = tmp_path / "plan.geojson"
    code = main(
        ["floorplan", str(_map(tmp_path)), "-o", str(out), "--iterations", "10", "--method", "mcts",
         "--resolution", "0.05", "--segmenter", "learned", "--metric", "network", "--quiet"]
    )  # fmt: skip
    assert code == 0
    data = json.loads(out.read_text())
    settings = data["montescan"]["settings"]
    assert settings["segmenter"] == "LearnedSegmenter" and settings["metric"] == "NetworkMetric"
    assert len(data["features"]) >= 1
