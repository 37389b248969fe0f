"""``montescan floorplan`` and ``montescan demo``: outputs, summary, exit codes on bad input."""

from __future__ import annotations

import json

import numpy as np

from cli.main import main
from tests.floorplan.synthetic import draw_map, rect


def _map(tmp_path):
    rooms = [rect(10, 10, 60, 50), rect(60, 10, 110, 50)]
    image = draw_map((64, 120), rooms, doors=[((60, 25), (60, 35))])
    path = tmp_path / "map.npy"
    np.save(path, image)
    return path


def test_floorplan_cli_writes_geojson_and_preview(tmp_path, capsys):
    out, png = tmp_path / "plan.geojson", tmp_path / "plan.png"
    code = main(
        ["floorplan", str(_map(tmp_path)), "-o", str(out), "--preview", str(png), "--iterations", "20",
         "--method", "mcts", "--resolution", "0.05", "--quiet"]
    )  # fmt: skip
    assert code == 0
    data = json.loads(out.read_text())
    assert data["type"] == "FeatureCollection" and len(data["features"]) == 2
    assert data["montescan"]["settings"]["iterations"] == 20
    assert data["montescan"]["settings"]["seconds"] == 90.0  # the search's default time budget
    assert png.read_bytes()[:4] == b"\x89PNG"
    printed = capsys.readouterr().out
    assert "rooms: 2" in printed and "time:" in printed


def test_floorplan_cli_exit_codes_on_bad_input(tmp_path, capsys):
    out = str(tmp_path / "plan.geojson")
    assert main(["floorplan", str(tmp_path / "missing.ply"), "-o", out]) == 2
    assert "no such file" in capsys.readouterr().err
    garbage = tmp_path / "scan.ply"
    garbage.write_bytes(b"\x00\x01 not a point cloud at all \xff" * 10)
    assert main(["floorplan", str(garbage), "-o", out, "--quiet"]) == 2
    empty = tmp_path / "empty.npy"
    np.save(empty, np.zeros((64, 64)))
    assert main(["floorplan", str(empty), "-o", out, "--quiet"]) == 2
    assert "error" in capsys.readouterr().err
    assert not (tmp_path / "plan.geojson").exists()


def test_demo_writes_out_folder(tmp_path, capsys):
    code = main(["demo", "--iterations", "10", "--method", "mcts", "--out", str(tmp_path / "out")])
    assert code == 0
    assert (tmp_path / "out" / "demo_plan.geojson").is_file()
    assert (tmp_path / "out" / "demo_preview.png").is_file()
    assert "against the simulated truth" in capsys.readouterr().out
