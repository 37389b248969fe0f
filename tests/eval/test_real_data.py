"""The evaluator against the published evaluator's totals on real data (../shared/real_data).

Structured3D plans (Structured3D terms of use, non-commercial research) and RoomFormer-like
predictions from woodfrog/poly-diffuse (GPL-3); occupancy maps from ipa320/ipa_coverage_planning
(LGPL, academic and non-commercial use). Nothing is copied into the repository.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from cli.main import main
from services.eval.floorplan import ROOMFORMER_FILTER, aggregate, evaluate_masks
from services.eval.inputs import evaluate_folders
from services.eval.masks import room_labels_from_png
from services.eval.segmentation import bormann_scores

pytestmark = pytest.mark.real_data


def _percent(report) -> list[str]:
    return [f"{100 * v:.1f}" for m in (report.room, report.corner, report.angle) for v in (m.precision, m.recall, m.f1)]


@pytest.fixture
def s3d(real_data: Path) -> Path:
    folder = real_data / "structured3d_test"
    if not folder.is_dir():
        pytest.skip(f"{folder} is absent")
    return folder


def test_roomformer_predictions_reproduce_the_published_totals(s3d: Path) -> None:
    scores, missing = evaluate_folders(s3d / "roomformer_like_predictions", s3d / "gt", **ROOMFORMER_FILTER)
    report = aggregate(scores)
    assert missing == [] and report.scenes == 241
    assert _percent(report) == ["96.9", "96.2", "96.6", "90.1", "86.7", "88.4", "85.7", "82.5", "84.0"]
    assert report.totals == {
        "gt_rooms": 1651,
        "pred_rooms": 1639,
        "correct_rooms": 1572,
        "gt_vertices": 9412,
        "pred_vertices": 9007,
        "corner_hits": 7996,
        "angle_hits": 7564,
    }


def test_roomformer_predictions_without_the_filter(s3d: Path) -> None:
    report = aggregate(evaluate_folders(s3d / "roomformer_like_predictions", s3d / "gt")[0])
    assert _percent(report) == ["96.3", "96.2", "96.3", "89.7", "86.7", "88.2", "85.3", "82.5", "83.9"]


def test_ground_truth_against_itself(s3d: Path) -> None:
    report = aggregate(evaluate_folders(s3d / "gt", s3d / "gt")[0])
    assert report.room.precision == report.room.recall == 1.0 and report.mean_iou == 1.0
    for metric in (report.corner, report.angle):  # 24 repeated vertices in the plans cost a little
        assert {f"{100 * metric.precision:.1f}", f"{100 * metric.recall:.1f}"} <= {"99.5", "99.6", "99.7"}
        assert metric.precision < 1.0


def test_cli_prints_the_published_row(s3d: Path, tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    out = tmp_path / "eval.json"
    code = main(
        ["eval", str(s3d / "roomformer_like_predictions"), str(s3d / "gt"), "--roomformer-filter"]
        + ["--json", str(out)]
    )
    printed = capsys.readouterr().out
    assert code == 0
    assert "corner           90.1     86.7     88.4" in printed
    assert "corner_hits 7,996" in printed and out.is_file()


def test_occupancy_map_segmentations_against_themselves(real_data: Path) -> None:
    folder = real_data / "occupancy_maps"
    if not folder.is_dir():
        pytest.skip(f"{folder} is absent")
    path = folder / "lab_a_scan_gt_segmentation.png"
    labels = room_labels_from_png(path)
    assert labels.max() >= 10  # many rooms, not one blob of free space
    score = evaluate_masks(labels, labels)
    assert score.room_precision == score.room_recall == 1.0 and score.mean_iou == 1.0
    bormann = bormann_scores(labels, labels)
    assert bormann.recall == bormann.precision == 1.0
