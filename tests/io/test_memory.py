"""Chunked reading keeps memory bounded: a 2-million-point LAZ streams in far less than it takes whole.

Peak resident memory (VmHWM, which also sees lazrs's Rust allocations that tracemalloc cannot) is
measured in fresh subprocesses, reset after the imports (``/proc/self/clear_refs``) so that only
the reading counts.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import laspy
import numpy as np
import pytest

N_POINTS = 2_000_000
ROOT = Path(__file__).resolve().parents[2]

_MEASURE = """
import json, sys
import numpy as np
from services.io.pointcloud import iter_points, read_points

def status(key):
    with open("/proc/self/status") as fh:
        return next(int(line.split()[1]) for line in fh if line.startswith(key))

with open("/proc/self/clear_refs", "w") as fh:
    fh.write("5")  # reset the peak (VmHWM) to the current resident size
base = status("VmRSS")
path, mode = sys.argv[1], sys.argv[2]
if mode == "stream":
    n, top = 0, -np.inf
    for chunk in iter_points(path, chunk_size=200_000, up_axis="z"):
        n += len(chunk)
        top = max(top, float(chunk[:, 2].max()))
else:
    pc = read_points(path, up_axis="z")
    n, top = len(pc), float(pc.xyz[:, 2].max())
peak = status("VmHWM")
print(json.dumps({"n": n, "top": top, "growth_mb": (peak - base) / 1024}))
"""


def _write_laz(path: Path, rng: np.random.Generator) -> None:
    header = laspy.LasHeader(point_format=0, version="1.2")
    header.scales = np.array([0.001] * 3)
    header.offsets = np.zeros(3)
    with laspy.open(str(path), mode="w", header=header, do_compress=True) as writer:
        for _ in range(N_POINTS // 500_000):
            record = laspy.ScaleAwarePointRecord.zeros(500_000, header=header)
            xyz = rng.random((500_000, 3)) * [20.0, 15.0, 3.0]
            record.x, record.y, record.z = xyz[:, 0], xyz[:, 1], xyz[:, 2]
            writer.write_points(record)


def _measure(path: Path, mode: str) -> dict:
    out = subprocess.run(
        [sys.executable, "-c", _MEASURE, str(path), mode], cwd=ROOT, capture_output=True, text=True, timeout=120
    )
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout.strip().splitlines()[-1])


@pytest.mark.slow
@pytest.mark.skipif(not Path("/proc/self/clear_refs").exists(), reason="needs Linux /proc to measure peak memory")
def test_chunked_laz_memory_is_bounded(tmp_path: Path) -> None:
    path = tmp_path / "big.laz"
    _write_laz(path, np.random.default_rng(0))
    stream = _measure(path, "stream")
    whole = _measure(path, "whole")
    assert stream["n"] == whole["n"] == N_POINTS
    assert stream["top"] == whole["top"]
    growth = f"stream {stream['growth_mb']:.0f} MB, whole {whole['growth_mb']:.0f} MB"
    print(f"peak memory growth, {N_POINTS:,} points: {growth}")
    # whole: 2M x 3 x (8 + 4) bytes = 72 MB of coordinates plus laspy's records; a stream holds one chunk
    assert whole["growth_mb"] > 90
    assert stream["growth_mb"] < 60
