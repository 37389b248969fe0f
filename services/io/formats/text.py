"""XYZ / PTS / TXT point clouds: one point per line, whitespace or comma separated.

Lines starting with ``#``, ``//`` or ``%`` and blank lines are skipped. A first line holding a
single integer is a point count (PTS). A first line of names (``x y z r g b``, ``//X,Y,Z,R,G,B``)
names the columns; otherwise columns are read by their number: 3 = x y z, 4 = x y z intensity,
6 = x y z r g b, 7 = x y z intensity r g b (the PTS order), more = x y z followed by unnamed
columns. ``fields`` (a list of names, one per column) overrides both.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from itertools import islice
from pathlib import Path
from typing import TextIO

import numpy as np

from services.errors import InputError
from services.io.formats.base import RawChunk, RawSource, rgb_to_uint8

_COMMENT = ("#", "//", "%")
_ALIASES = {
    "x": "x", "y": "y", "z": "z",
    "r": "r", "red": "r", "rf": "r", "g": "g", "green": "g", "gf": "g", "b": "b", "blue": "b", "bf": "b",
    "i": "intensity", "intensity": "intensity", "scalar_intensity": "intensity",
}  # fmt: skip
_BY_COUNT = {3: ["x", "y", "z"], 4: ["x", "y", "z", "intensity"], 6: ["x", "y", "z", "r", "g", "b"],
             7: ["x", "y", "z", "intensity", "r", "g", "b"]}  # fmt: skip


def _tokens(line: str) -> list[str]:
    return line.replace(",", " ").replace(";", " ").split()


def _is_number(token: str) -> bool:
    try:
        float(token)
    except ValueError:
        return False
    return True


def column_names(ncols: int, fields: Sequence[str] | None, header: list[str] | None, path: object) -> list[str]:
    """Canonical column names (x, y, z, r, g, b, intensity or other) for a table of ``ncols`` columns."""
    names = list(fields) if fields is not None else header
    if names is not None:
        if len(names) != ncols:
            raise InputError(f"{path}: {len(names)} column names given for {ncols} columns")
        names = [_ALIASES.get(n.strip().lstrip("/").lower(), n.strip().lower()) for n in names]
    else:
        names = _BY_COUNT.get(ncols, ["x", "y", "z"] + [f"col{i}" for i in range(3, ncols)])
    if not {"x", "y", "z"} <= set(names):
        raise InputError(f"{path}: columns {names} do not include x, y and z")
    return names


def split_columns(table: np.ndarray, names: list[str]) -> RawChunk:
    """(n, k) float table -> xyz (n, 3) float64 and rgb (n, 3) uint8 or None by column name."""
    xyz = table[:, [names.index("x"), names.index("y"), names.index("z")]]
    rgb = None
    if {"r", "g", "b"} <= set(names):
        rgb = rgb_to_uint8(table[:, [names.index("r"), names.index("g"), names.index("b")]])
    return xyz, rgb


def parse_rows(lines: list[str], ncols: int, first_line_no: int, path: object) -> np.ndarray:
    """Lines of numbers -> (n, ncols) float64; InputError naming the first bad line."""
    tokens = _tokens(" ".join(lines))
    if len(tokens) % ncols == 0:
        try:
            return np.array(tokens, dtype=np.float64).reshape(-1, ncols)
        except ValueError:
            pass
    for offset, line in enumerate(lines):
        row = _tokens(line)
        where = f"{path} line {first_line_no + offset}"
        if len(row) != ncols:
            raise InputError(f"{where}: {len(row)} values where {ncols} were expected (truncated or mixed rows?)")
        if not all(_is_number(t) for t in row):
            raise InputError(f"{where}: a value is not a number: {line.strip()[:80]!r}")
    raise InputError(f"{path}: unreadable rows near line {first_line_no}")


def iter_table(fh: TextIO, ncols: int, chunk_rows: int, first_line_no: int, path: object) -> Iterator[np.ndarray]:
    """Read the rest of ``fh`` as (n, ncols) float64 tables of at most ``chunk_rows`` rows."""
    line_no = first_line_no
    while True:
        try:
            raw = list(islice(fh, chunk_rows))
        except UnicodeDecodeError as exc:
            raise InputError(f"{path}: not a text file after line {line_no} ({exc.reason})") from exc
        if not raw:
            return
        keep = [ln for ln in raw if ln.strip() and not ln.lstrip().startswith(_COMMENT) and not _is_count(ln)]
        if keep:
            yield parse_rows(keep, ncols, line_no, path)
        line_no += len(raw)


def _is_count(line: str) -> bool:
    """A line holding one integer: a PTS scan count (a PTS file may hold several scans)."""
    return line.strip().isdigit()


def _open_text(path: Path) -> TextIO:
    return open(path, encoding="utf-8-sig", errors="strict")  # noqa: SIM115 - closed by the generator


def _preamble(path: Path) -> tuple[int | None, list[str] | None, int, int]:
    """(declared count, header names, number of lines before the data, columns of the first row)."""
    count: int | None = None
    header: list[str] | None = None
    skipped = 0
    with _open_text(path) as fh:
        try:
            for line in fh:
                tokens = _tokens(line)
                stripped = line.strip()
                if not stripped or (stripped.startswith(_COMMENT) and header is None and not _names(stripped)):
                    skipped += 1
                    continue
                if header is None and (names := _names(stripped)):
                    header = names
                    skipped += 1
                    continue
                if count is None and len(tokens) == 1 and tokens[0].isdigit():
                    count = int(tokens[0])
                    skipped += 1
                    continue
                return count, header, skipped, len(tokens)
        except UnicodeDecodeError as exc:
            raise InputError(f"{path}: not a text point cloud ({exc.reason})") from exc
    return count, header, skipped, 0


def _names(line: str) -> list[str] | None:
    """Column names of a header line like ``x y z r g b`` or ``//X,Y,Z``, else None."""
    tokens = _tokens(line.lstrip("/#% "))
    if (
        len(tokens) >= 3
        and not any(_is_number(t) for t in tokens)
        and {"x", "y", "z"} <= {_ALIASES.get(t.lower(), t.lower()) for t in tokens}
    ):
        return tokens
    return None


def open_text(path: Path, fields: Sequence[str] | None = None) -> RawSource:
    """A text point cloud; ``count`` is the PTS count line when present (otherwise unknown)."""
    count, header, skipped, ncols = _preamble(path)
    if ncols == 0:
        raise InputError(f"{path}: the text file holds no points")
    if ncols < 3:
        raise InputError(f"{path}: rows have {ncols} values; a point needs at least x y z")
    names = column_names(ncols, fields, header, path)

    def chunks(size: int) -> Iterator[RawChunk]:
        with _open_text(path) as fh:
            for _ in range(skipped):
                next(fh)
            for table in iter_table(fh, ncols, size, skipped + 1, path):
                yield split_columns(table, names)

    return RawSource("text", count, chunks)
