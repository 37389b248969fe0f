"""``montescan train``: a tiny run end to end writes loadable weights, a curve and a history."""

from __future__ import annotations

import json

from cli.main import main
from models.metric import load_metric_network


def test_train_metric_command_writes_weights_and_curve(tmp_path):
    out = tmp_path / "metric.pt"
    curve = tmp_path / "metric_curve.png"
    argv = ["train", "metric", "--steps", "2", "--train-scenes", "2", "--val-scenes", "1", "--batch-size", "2"]
    code = main([*argv, "--out", str(out), "--curve", str(curve), "--cache", str(tmp_path / "cache"), "--no-progress"])
    assert code == 0
    assert curve.stat().st_size > 1000 and load_metric_network("cpu", path=out) is not None
    history = json.loads((tmp_path / "metric_history.json").read_text())
    assert history["step"][-1] == 2 and "rmse" in history["final"]


def test_bad_arguments_are_reported(capsys):
    assert main(["train", "metric", "--steps", "0"]) == 2
    assert "must be positive" in capsys.readouterr().err


def test_room_evidence_flag_sets_the_metric_option_only(capsys):
    import argparse

    from cli.train import _config, register

    parser = argparse.ArgumentParser()
    register(parser.add_subparsers())
    assert _config(parser.parse_args(["train", "metric"])).room_evidence is True  # the shipped recipe
    assert _config(parser.parse_args(["train", "metric", "--no-room-evidence"])).room_evidence is False
    assert main(["train", "segmenter", "--room-evidence"]) == 2
    assert "metric network only" in capsys.readouterr().err
