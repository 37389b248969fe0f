"""Benchmark of services.floorplan.density: time and peak memory of one density map of N points.

Cases: one-shot (an (N, 3) float32 array in memory), chunked (a callable yielding 1M-point chunks
from a small pre-made pool, bounds found in a first pass), chunked with given bounds (one pass), and
chunked counting distinct 0.1 m height bins per pixel (``z_bin_m``).
Peak memory: tracemalloc (numpy allocations, excluding the input array for the one-shot case) and
the process's maximum resident set size (resource.getrusage).

    .venv/bin/python bench/density.py [--points 50000000] [--size 256 | --resolution 0.05]

Prints a table (wall-clock and CPU seconds: on a shared machine the CPU time is the steadier figure)
and writes bench/results/density.json.
"""

from __future__ import annotations

import argparse
import json
import platform
import resource
import sys
import time
import tracemalloc
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from services.errors import LimitExceeded  # noqa: E402
from services.floorplan.density import density_map  # noqa: E402

RESULTS = Path(__file__).resolve().parent / "results" / "density.json"
CHUNK = 1_000_000
POOL = 8


def _chunk(seed: int, n: int, extent_m: float) -> np.ndarray:
    rng = np.random.default_rng(seed)
    points = rng.random((n, 3), dtype=np.float32)
    points[:, :2] *= extent_m
    points[:, 2] *= 3.0
    return points


def _source(total: int, extent_m: float):
    """A re-iterable source of ``total`` points: a pool of POOL pre-made chunks, cycled (no generation cost)."""
    pool = [_chunk(index, CHUNK, extent_m) for index in range(POOL)]

    def chunks():
        for index, start in enumerate(range(0, total, CHUNK)):
            yield pool[index % POOL][: min(CHUNK, total - start)]

    return chunks


def _measure(name: str, fn) -> dict:
    tracemalloc.start()
    start, cpu = time.perf_counter(), time.process_time()
    try:
        result = fn()
    except LimitExceeded as exc:
        tracemalloc.stop()
        return {"case": name, "refused": str(exc)}
    seconds, cpu = time.perf_counter() - start, time.process_time() - cpu
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    return {
        "case": name,
        "seconds": round(seconds, 3),
        "cpu_seconds": round(cpu, 3),
        "peak_traced_mb": round(peak / 2**20, 1),
        "max_rss_mb": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1),
        "shape": list(result.shape),
        "binned": result.points,
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--points", type=int, default=50_000_000)
    parser.add_argument("--extent", type=float, default=40.0, help="scene side in metres")
    framing = parser.add_mutually_exclusive_group()
    framing.add_argument("--size", type=int, default=None)
    framing.add_argument("--resolution", type=float, default=None)
    args = parser.parse_args()
    frame = {"resolution_m": args.resolution} if args.resolution else {"size": args.size or 256}
    source = _source(args.points, args.extent)
    bounds = (0.0, 0.0, args.extent, args.extent)

    rows = [
        _measure("chunked, bounds pass", lambda: density_map(source, **frame)),
        _measure("chunked, bounds given", lambda: density_map(source, bounds=bounds, **frame)),
        _measure(
            "chunked, z bins 0.1 m",
            lambda: density_map(source, bounds=bounds, z_range=(0.0, 3.0), z_bin_m=0.1, **frame),
        ),
    ]
    # the one-shot case last: its input array raises the process's maximum RSS for good
    array = np.concatenate(list(source()))
    rows.append(_measure("one-shot array", lambda: density_map(array, **frame)))
    rows[-1]["input_mb"] = round(array.nbytes / 2**20, 1)
    print(f"density map of {args.points:,} points, {frame}, chunks of {CHUNK:,} points")
    print(f"{'case':<26}{'seconds':>10}{'CPU s':>8}{'peak traced MB':>16}{'max RSS MB':>12}  shape")
    for row in rows:
        if "refused" in row:
            print(f"{row['case']:<26}refused: {row['refused']}")
            continue
        memory = f"{row['peak_traced_mb']:>16.1f}{row['max_rss_mb']:>12.1f}"
        print(f"{row['case']:<26}{row['seconds']:>10.2f}{row['cpu_seconds']:>8.2f}{memory}  {row['shape']}")
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text(
        json.dumps(
            {
                "points": args.points,
                "frame": frame,
                "chunk": CHUNK,
                "pool_chunks": POOL,
                "machine": platform.platform(),
                "python": platform.python_version(),
                "numpy": np.__version__,
                "rows": rows,
            },
            indent=1,
        )
    )
    print(f"wrote {RESULTS}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
