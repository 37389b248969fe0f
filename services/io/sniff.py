"""Format detection from a file's first bytes, not its suffix.

Recognised by content: PLY (``ply`` line), LAS/LAZ (``LASF``), E57 (``ASTM-E57``), PCD (a
``# .PCD`` comment or a ``VERSION``/``FIELDS`` first line), NPY (``\\x93NUMPY``), NPZ (a zip of
``.npy`` members), PNG, JPEG, TIFF, BMP, PGM/PPM (``P2``/``P5``/``P3``/``P6``), a ROS map YAML
(``image:`` and ``resolution:`` keys) and text point clouds (lines of numbers). Raw float32
``.bin`` files have no signature: a file that is none of the above is read as raw only when its
suffix is ``.bin``; anything else is an InputError.
"""

from __future__ import annotations

import zipfile
from pathlib import Path
from typing import Literal

import numpy as np

from services.errors import InputError

POINT_FORMATS = frozenset({"ply", "las", "laz", "e57", "pcd", "npy", "npz", "text", "bin"})
IMAGE_FORMATS = frozenset({"png", "jpeg", "tiff", "bmp", "pnm"})
InputKind = Literal["pointcloud", "density", "occupancy"]

_HEAD = 4096
_MAGIC = (
    (b"ply\n", "ply"), (b"ply\r\n", "ply"), (b"ASTM-E57", "e57"), (b"\x93NUMPY", "npy"), (b"PK\x03\x04", "zip"),
    (b"\x89PNG\r\n\x1a\n", "png"), (b"\xff\xd8\xff", "jpeg"), (b"II*\x00", "tiff"), (b"MM\x00*", "tiff"),
)  # fmt: skip


def _text_kind(head: bytes) -> str | None:
    """'ros_yaml' or 'text' for a text head, None when it is binary or not one of those."""
    if b"\x00" in head:
        return None
    try:
        text = head.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        if exc.start < len(head) - 4:  # a multibyte character cut at the end of the head is fine
            return None
        text = head[: exc.start].decode("utf-8-sig")
    lines = [ln.strip() for ln in text.splitlines() if ln.strip()]
    if not lines:
        return None
    keys = {ln.split(":", 1)[0].strip() for ln in lines if ":" in ln}
    if {"image", "resolution"} <= keys:
        return "ros_yaml"
    data = [ln for ln in lines[:50] if not ln.startswith(("#", "//", "%"))]
    numeric = 0
    for line in data[:20]:
        tokens = line.replace(",", " ").replace(";", " ").split()
        try:
            [float(t) for t in tokens]
        except ValueError:
            continue
        numeric += len(tokens) >= 3
    return "text" if numeric >= 1 and numeric >= len(data[:20]) // 2 else None


def _is_pcd(head: bytes) -> bool:
    """A PCD header: a ``# .PCD`` comment or a VERSION / FIELDS line first (binary data may follow)."""
    for raw in head.split(b"\n")[:3]:
        line = raw.strip().upper()
        if not line:
            continue
        if line.startswith(b"#"):
            if b".PCD" in line:
                return True
            continue
        return line.split()[0] in (b"VERSION", b"FIELDS")
    return False


def _las_kind(path: Path) -> str:
    """'laz' when the point data format id has the compression bit (bit 7 or 6), else 'las'."""
    with open(path, "rb") as fh:
        fh.seek(104)
        byte = fh.read(1)
    return "laz" if byte and byte[0] & 0xC0 else "las"


def sniff_format(path: str | Path) -> str:
    """The file's format from its content: one of POINT_FORMATS, IMAGE_FORMATS or 'ros_yaml'."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: no such file")
    with open(path, "rb") as fh:
        head = fh.read(_HEAD)
    if not head:
        raise InputError(f"{path}: the file is empty")
    if head.startswith(b"LASF"):
        return _las_kind(path)
    for magic, name in _MAGIC:
        if head.startswith(magic):
            return _zip_kind(path) if name == "zip" else name
    if head[:2] in (b"P2", b"P5", b"P3", b"P6") and head[2:3].isspace():
        return "pnm"
    if head[:2] == b"BM" and len(head) >= 26:
        return "bmp"
    if _is_pcd(head):
        return "pcd"
    kind = _text_kind(head)
    if kind is not None:
        return kind
    if path.suffix.lower() == ".bin":
        return "bin"
    raise InputError(
        f"{path}: unrecognised format (not PLY, LAS/LAZ, E57, PCD, NPY/NPZ, text points, an image or a ROS map; "
        "raw float32 files must end in .bin)"
    )


def _zip_kind(path: Path) -> str:
    try:
        with zipfile.ZipFile(path) as archive:
            names = archive.namelist()
    except zipfile.BadZipFile as exc:
        raise InputError(f"{path}: a damaged or truncated zip archive ({exc})") from exc
    if names and all(n.endswith(".npy") for n in names):
        return "npz"
    raise InputError(f"{path}: a zip archive that is not an NPZ of arrays (holds {names[:5]})")


def _npy_kind(path: Path) -> InputKind:
    """A 2-D (H, W) array with W > 7 is a density map; (N, 3..7) or structured is a point cloud."""
    try:
        array = np.load(path, mmap_mode="r", allow_pickle=False)
    except Exception as exc:
        raise InputError(f"{path}: malformed NPY: {exc}") from exc
    if array.dtype.names is None and array.ndim == 2 and array.shape[1] > 7:
        return "density"
    return "pointcloud"


def detect_input_kind(path: str | Path, override: InputKind | None = None) -> InputKind:
    """'pointcloud', 'density' or 'occupancy' for a file (``override`` wins when given).

    Images: an occupancy map is mostly white (free) with black strokes (walls) and grey
    (unknown); a density map is mostly dark with bright strokes. The two are told apart by
    whether near-white or near-black pixels are more common (see ``raster.image_kind``).
    """
    if override is not None:
        if override not in ("pointcloud", "density", "occupancy"):
            raise InputError(f"unknown input kind {override!r} (pointcloud, density or occupancy)")
        return override
    fmt = sniff_format(path)
    if fmt == "ros_yaml":
        return "occupancy"
    if fmt == "npy":
        return _npy_kind(Path(path))
    if fmt in POINT_FORMATS:
        return "pointcloud"
    from services.io.raster import image_kind, load_image  # noqa: PLC0415 - raster imports this module

    return image_kind(load_image(path))
