"""Shared helpers of the benchmark scripts: timing summaries and peak-memory measurement."""

from __future__ import annotations

import resource
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
RESULTS = ROOT / "bench" / "results"
_STATM = Path("/proc/self/statm")
_PAGE = resource.getpagesize()


def seconds_summary(seconds: list[float]) -> dict[str, float | None]:
    """Median, 90th percentile, maximum and mean of per-item wall-clock seconds (None when empty)."""
    if not seconds:
        return {"median": None, "p90": None, "max": None, "mean": None}
    values = np.asarray(seconds, dtype=np.float64)
    return {
        "median": float(np.median(values)),
        "p90": float(np.percentile(values, 90)),
        "max": float(values.max()),
        "mean": float(values.mean()),
    }


def _rss_bytes() -> int | None:
    try:
        return int(_STATM.read_text().split()[1]) * _PAGE
    except (OSError, IndexError, ValueError):
        return None


def max_rss_bytes() -> int:
    """The process's maximum resident set size so far (bytes)."""
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return int(peak if sys.platform == "darwin" else peak * 1024)


class PeakMemory:
    """Context manager: the peak growth of the resident set size (bytes) while the block runs.

    A background thread samples ``/proc/self/statm`` every ``interval`` seconds, so NumPy, PyTorch
    and Python allocations all count and the timed code is not slowed down. Without ``/proc`` it
    falls back to the growth of ``ru_maxrss`` (only visible when the block sets a new process peak).
    """

    def __init__(self, interval: float = 0.005) -> None:
        self.interval = interval
        self.peak_bytes = 0
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._start_rss: int | None = None
        self._start_max = 0

    def _sample(self) -> None:
        while not self._stop.is_set():
            rss = _rss_bytes()
            if rss is not None and self._start_rss is not None:
                self.peak_bytes = max(self.peak_bytes, rss - self._start_rss)
            self._stop.wait(self.interval)

    def __enter__(self) -> PeakMemory:
        self._start_rss = _rss_bytes()
        self._start_max = max_rss_bytes()
        if self._start_rss is not None:
            self._thread = threading.Thread(target=self._sample, daemon=True)
            self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join()
            rss = _rss_bytes()
            if rss is not None and self._start_rss is not None:
                self.peak_bytes = max(self.peak_bytes, rss - self._start_rss)
        else:
            self.peak_bytes = max(0, max_rss_bytes() - self._start_max)


def timed(fn, *args, **kwargs):
    """(result, seconds, peak bytes) of one call."""
    with PeakMemory() as memory:
        start = time.perf_counter()
        result = fn(*args, **kwargs)
        seconds = time.perf_counter() - start
    return result, seconds, memory.peak_bytes


def run_main(main: Callable[[], int], script: str) -> None:
    """Exit with ``main()``'s status; a MonteScanError becomes a one-line message and its exit code."""
    from services.errors import MonteScanError  # noqa: PLC0415 - callers put the repo on sys.path first

    try:
        sys.exit(main())
    except MonteScanError as exc:
        print(f"{script}: error: {exc}", file=sys.stderr)
        sys.exit(exc.exit_code)
