"""Job kinds and the pipelines that run them: ``kind -> runner``, imported lazily.

A runner gets a :class:`RunContext` (input file, options, output folder, progress and cancellation
callables) and returns a :class:`RunOutput` naming the files it wrote. The built-in runners live in
``services.jobs.runners`` and import their pipeline only when a job of that kind runs.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from services.errors import InputError


@dataclass
class RunContext:
    """Everything a runner needs; ``progress(stage, fraction 0-1, message)``, ``cancelled() -> bool``."""

    input_path: Path
    options: dict[str, Any]
    out_dir: Path
    progress: Callable[[str, float, str], None]
    cancelled: Callable[[], bool]


@dataclass
class RunOutput:
    """Files a runner wrote into ``out_dir``: the result and named artifacts (name -> media type)."""

    result_name: str
    result_media_type: str
    artifacts: dict[str, str] = field(default_factory=dict)
    timings: dict[str, float] = field(default_factory=dict)


Runner = Callable[[RunContext], RunOutput]

BUILTIN: dict[str, str] = {"floorplan": "services.jobs.runners:run_floorplan_job"}
PIPELINES: dict[str, str] = {"floorplan": "services.floorplan.pipeline"}
_registered: dict[str, Runner] = {}


def register(kind: str, runner: Runner) -> None:
    """Use ``runner`` for jobs of ``kind`` in this process (replaces the built-in one)."""
    _registered[kind] = runner


def unregister(kind: str) -> None:
    _registered.pop(kind, None)


def runner_for(kind: str) -> Runner:
    """The runner of a job kind; the built-in one is imported on first use."""
    if kind in _registered:
        return _registered[kind]
    if kind not in BUILTIN:
        raise InputError(f"no pipeline runs jobs of kind {kind!r}")
    module, _, name = BUILTIN[kind].partition(":")
    runner: Runner = getattr(importlib.import_module(module), name)
    return runner


def preload(kinds: list[str]) -> list[str]:
    """Import the pipelines of ``kinds`` now (a worker does it before forking); returns failures."""
    failed = []
    for kind in kinds:
        if kind in PIPELINES and kind not in _registered:
            try:
                importlib.import_module(PIPELINES[kind])
            except Exception as exc:
                failed.append(f"{kind}: {type(exc).__name__}: {exc}")
    return failed
