"""Built-in runners: the MonteFloor pipeline as a job (GeoJSON result, PNG preview).

``preview.png`` shows the first (lowest) level, so single-storey jobs and clients reading only it
are unchanged; a scan of several storeys adds ``preview_L0.png``, ``preview_L1.png``, ... one per
level (the GeoJSON's ``level``).
"""

from __future__ import annotations

import dataclasses
import json
import time

from services.jobs.registry import RunContext, RunOutput

FLOORPLAN_RESULT = "plan.geojson"
PREVIEW = "preview.png"


def level_preview_name(level: int) -> str:
    """The artifact name of one level's preview on a multi-storey job."""
    return f"preview_L{level}.png"


def run_floorplan_job(ctx: RunContext) -> RunOutput:
    """Run ``services.floorplan.pipeline.run_floorplan`` on the job's input; write plan and previews."""
    from services.floorplan.pipeline import FloorplanOptions, render_preview, run_floorplan
    from services.io.geojson import plan_to_geojson

    names = {f.name for f in dataclasses.fields(FloorplanOptions)}
    options = FloorplanOptions(**{k: v for k, v in ctx.options.items() if k in names and v is not None})
    result = run_floorplan(
        ctx.input_path,
        options,
        progress=lambda p: ctx.progress(p.stage, p.fraction, p.message),
        cancelled=ctx.cancelled,
    )
    started = time.perf_counter()
    (ctx.out_dir / FLOORPLAN_RESULT).write_text(json.dumps(plan_to_geojson(result.plan)))
    artifacts = {}
    (ctx.out_dir / PREVIEW).write_bytes(render_preview(result))
    artifacts[PREVIEW] = "image/png"
    if len(result.levels) > 1:
        for level in result.levels:
            name = level_preview_name(level.level)
            (ctx.out_dir / name).write_bytes(render_preview(result, level=level.level))
            artifacts[name] = "image/png"
    timings = {**{k: float(v) for k, v in result.timings.items()}, "export": time.perf_counter() - started}
    return RunOutput(FLOORPLAN_RESULT, "application/geo+json", artifacts, timings)
