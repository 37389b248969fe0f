"""``montescan bench NAME [ARGS...]``: run a benchmark script from ``bench/``."""

from __future__ import annotations

import argparse
import runpy
import sys
from pathlib import Path

from services.errors import InputError

BENCH_DIR = Path(__file__).resolve().parent.parent / "bench"


def available() -> list[str]:
    """Names of the benchmark scripts in ``bench/`` (empty for a non-editable install)."""
    if not BENCH_DIR.is_dir():
        return []
    return sorted(p.stem for p in BENCH_DIR.glob("*.py") if not p.stem.startswith("_") and p.stem != "common")


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("bench", help="run a benchmark from bench/ (prints a table, writes JSON)")
    parser.add_argument("name", nargs="?", help="benchmark name; omit to list them")
    parser.add_argument("args", nargs=argparse.REMAINDER, help="arguments passed to the benchmark")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    names = available()
    if not args.name:
        print("benchmarks: " + (", ".join(names) if names else "none (bench/ ships with the source tree only)"))
        return 0
    if args.name not in names:
        raise InputError(f"unknown benchmark {args.name!r}; available: {', '.join(names) or 'none'}")
    script = BENCH_DIR / f"{args.name}.py"
    sys.argv = [str(script), *args.args]
    sys.path.insert(0, str(BENCH_DIR.parent))
    try:
        runpy.run_path(str(script), run_name="__main__")
    except SystemExit as exc:
        return int(exc.code or 0) if not isinstance(exc.code, str) else 1
    return 0
