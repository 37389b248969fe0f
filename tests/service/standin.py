"""Test-only stand-in for the MonteFloor pipeline, injected through ``services.jobs.registry``.

It sleeps in small steps (one per "iteration"), reports progress, honours cancellation and
writes the bounding box of the points as a one-room plan. Used only while the real pipeline is
absent, and by tests that need a job of controllable length (cancellation, killed workers).
"""

from __future__ import annotations

import io
import json
import sys
import time
from pathlib import Path

import numpy as np
from plyfile import PlyData
from shapely.geometry import box

from services.errors import Cancelled
from services.floorplan.plan import FloorPlan, Room
from services.io.geojson import plan_to_geojson
from services.jobs.registry import RunContext, RunOutput, register

STEP_S = 0.02
RUNS_LOG = "standin-runs.log"


def run_standin(ctx: RunContext) -> RunOutput:
    vertex = PlyData.read(str(ctx.input_path))["vertex"]
    xyz = np.stack([vertex["x"], vertex["y"], vertex["z"]], axis=1)
    iterations = int(ctx.options.get("iterations") or 10)
    ctx.progress("density", 0.05, f"{len(xyz)} points")
    for i in range(iterations):
        if ctx.cancelled():
            raise Cancelled("stand-in search canceled")
        time.sleep(STEP_S)
        ctx.progress("search", 0.1 + 0.85 * (i + 1) / iterations, f"iteration {i + 1}/{iterations}")
    lo, hi = xyz.min(axis=0), xyz.max(axis=0)
    plan = FloorPlan([Room(box(lo[0], lo[1], hi[0], hi[1]), score=1.0)], metadata={"pipeline": "stand-in"})
    (ctx.out_dir / "plan.geojson").write_text(json.dumps(plan_to_geojson(plan)))
    from PIL import Image

    buffer = io.BytesIO()
    Image.new("L", (8, 8), 128).save(buffer, format="PNG")
    (ctx.out_dir / "preview.png").write_bytes(buffer.getvalue())
    with (ctx.out_dir.parents[2] / RUNS_LOG).open("a") as log:  # <storage>/jobs/<id>/attempt-n
        log.write(f"{ctx.out_dir.parent.name}\n")
    return RunOutput("plan.geojson", "application/geo+json", {"preview.png": "image/png"}, {"search": 0.0})


def completed_runs(storage_dir: Path) -> list[str]:
    """Job ids of every stand-in run that completed, one per completion."""
    path = storage_dir / RUNS_LOG
    return path.read_text().split() if path.is_file() else []


def install() -> None:
    register("floorplan", run_standin)


if __name__ == "__main__":  # python -m tests.service.standin worker ... : a worker that runs the stand-in
    install()
    from cli.main import main

    sys.exit(main(sys.argv[1:]))
