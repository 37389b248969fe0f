"""Write or check ``openapi.yaml`` from the app: ``python -m api.openapi [--check] [PATH]``."""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path
from typing import Any

import yaml

ROOT = Path(__file__).resolve().parent.parent


def spec() -> dict[str, Any]:
    """The OpenAPI 3.1 document of the app (independent of settings and data)."""
    from api.app import create_app
    from services.jobs.store import JobStore
    from services.settings import Settings

    with tempfile.TemporaryDirectory() as tmp:
        app = create_app(Settings(storage_dir=Path(tmp)), JobStore.from_url("sqlite://"), lambda job_id, kind: None)
        return app.openapi()


def render() -> str:
    return yaml.safe_dump(spec(), sort_keys=False, allow_unicode=True, width=120)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("path", nargs="?", type=Path, default=ROOT / "openapi.yaml")
    parser.add_argument("--check", action="store_true", help="fail when the file differs from the app")
    args = parser.parse_args(argv)
    text = render()
    if args.check:
        same = args.path.is_file() and args.path.read_text() == text
        print(f"{args.path}: {'up to date' if same else 'differs from the app; run python -m api.openapi'}")
        return 0 if same else 1
    args.path.write_text(text)
    print(f"wrote {args.path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
