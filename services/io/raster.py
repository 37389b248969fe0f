"""Top-view maps given directly: density maps and occupancy maps, as one ``TopViewMap``.

A *density map* (HEAT / RoomFormer style: PNG 8 or 16 bit, or NPY float) is bright where
points are dense (walls); it is normalised by its maximum to [0, 1].

An *occupancy map* (ROS map_server style: PNG/PGM, black = occupied, white = free, grey =
unknown) is the same evidence seen the other way round. Each pixel's occupancy probability is
``p = (255 - v) / 255`` (``v / 255`` with ``negate: 1``); ``p > occupied_thresh`` is occupied,
``p < free_thresh`` free, the rest unknown (ROS defaults 0.65 and 0.196). Wall evidence
(``density`` = 1) is: occupied pixels; non-free structures thinner than ``thin_wall_m`` (walls
drawn in grey or anti-aliased, as in rendered floor maps); and the edge of unknown space along
free space (the limit of what the sensor saw). ``free`` and ``unknown`` keep the other classes.

Geometry: a ROS ``map.yaml`` (beside the image as ``NAME.yaml``, or given) sets the resolution
and ``origin: [x, y, yaw]``, the world position of the *lower-left corner* of the image.
Without one the resolution is ``resolution_m`` (default 0.05 m/px, ``Settings.resolution_m``)
and the lower-left corner is at (0, 0). Either way the result is a ``PixelTransform`` whose
origin is the centre of the top-left pixel: ``origin_x = x0 + res / 2``,
``origin_y = y0 + (H - 1/2) res``. A non-zero yaw is ignored with a warning, as most of ROS does.
"""

from __future__ import annotations

import logging
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Literal

import cv2
import numpy as np
import yaml
from PIL import Image, UnidentifiedImageError

from services.errors import InputError, LimitExceeded
from services.floorplan.transform import PixelTransform
from services.io.sniff import IMAGE_FORMATS, sniff_format

if TYPE_CHECKING:
    from services.floorplan.density import DensityMap

log = logging.getLogger(__name__)

DEFAULT_RESOLUTION_M = 0.05
DEFAULT_MAX_PIXELS = 16_000_000  # Settings.max_raster_pixels
MapKind = Literal["density", "occupancy"]


@dataclass
class TopViewMap:
    """A top-view map: ``density`` (H, W) float32 in [0, 1], 1 = wall evidence.

    ``free``/``unknown``: (H, W) bool masks of known free and unknown space (occupancy maps
    only, else None). ``transform``: pixel <-> metre map. ``kind``: what the input was.
    """

    density: np.ndarray
    transform: PixelTransform
    free: np.ndarray | None = None
    unknown: np.ndarray | None = None
    kind: MapKind = "density"

    @property
    def shape(self) -> tuple[int, int]:
        return self.density.shape  # type: ignore[return-value]

    def density_map(self) -> DensityMap:
        """The map as the pipeline's ``DensityMap`` (no point counts: the input was an image)."""
        from services.floorplan.density import DensityMap  # noqa: PLC0415 - floorplan imports io lazily too

        return DensityMap(self.density, self.transform, np.zeros(self.shape, np.int64), 0, 0)

    def free_mask(self) -> np.ndarray | None:
        """Known free space (occupancy maps), else None."""
        return self.free


@dataclass(frozen=True)
class RosMapInfo:
    """The fields of a ROS map_server YAML file (``image`` resolved against the YAML's folder)."""

    image: Path
    resolution: float
    origin: tuple[float, float, float]
    negate: bool = False
    occupied_thresh: float = 0.65
    free_thresh: float = 0.196
    mode: str = "trinary"


def read_ros_map_yaml(path: str | Path) -> RosMapInfo:
    """Parse a ROS ``map.yaml``; InputError naming the missing or bad key."""
    path = Path(path)
    try:
        data = yaml.safe_load(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, yaml.YAMLError) as exc:
        raise InputError(f"{path}: unreadable map YAML: {exc}") from exc
    if not isinstance(data, dict):
        raise InputError(f"{path}: a map YAML must be a mapping of keys")
    try:
        image = path.parent / str(data["image"])
        resolution = float(data["resolution"])
        origin = tuple(float(v) for v in data.get("origin", (0.0, 0.0, 0.0)))
        info = RosMapInfo(
            image=image,
            resolution=resolution,
            origin=(origin + (0.0,))[:3] if len(origin) == 2 else origin,  # type: ignore[arg-type]
            negate=bool(int(data.get("negate", 0))),
            occupied_thresh=float(data.get("occupied_thresh", 0.65)),
            free_thresh=float(data.get("free_thresh", 0.196)),
            mode=str(data.get("mode", "trinary")),
        )
    except KeyError as exc:
        raise InputError(f"{path}: map YAML has no {exc.args[0]!r} key") from exc
    except (TypeError, ValueError) as exc:
        raise InputError(f"{path}: map YAML has a malformed value: {exc}") from exc
    if len(info.origin) != 3:
        raise InputError(f"{path}: origin must be [x, y, yaw], got {info.origin}")
    if not (np.isfinite(info.resolution) and info.resolution > 0):
        raise InputError(f"{path}: resolution must be a positive number of metres per pixel")
    if not 0 <= info.free_thresh < info.occupied_thresh <= 1:
        raise InputError(f"{path}: need 0 <= free_thresh < occupied_thresh <= 1")
    if info.mode not in ("trinary", "scale", "raw"):
        raise InputError(f"{path}: unknown map mode {info.mode!r}")
    return info


def ros_transform(resolution: float, origin_x: float, origin_y: float, width: int, height: int) -> PixelTransform:
    """PixelTransform of an image whose lower-left corner is at (origin_x, origin_y) metres."""
    return PixelTransform(origin_x + resolution / 2, origin_y + (height - 0.5) * resolution, resolution, width, height)


def load_image(path: str | Path, max_pixels: int = DEFAULT_MAX_PIXELS) -> np.ndarray:
    """An image or 2-D NPY as brightness (H, W) float32 in [0, 1] (colour converted to grey).

    Integer images are divided by their type's maximum; float arrays by their maximum when it
    exceeds 1. LimitExceeded above ``max_pixels``; InputError for truncated or unreadable data.
    """
    path = Path(path)
    fmt = sniff_format(path)
    if fmt == "npy":
        return _load_npy(path, max_pixels)
    if fmt not in IMAGE_FORMATS:
        raise InputError(f"{path}: a {fmt} file is not an image")
    try:
        with Image.open(path) as image:
            width, height = image.size
            if width * height > max_pixels:
                raise LimitExceeded(f"{path}: {width}x{height} pixels exceed the limit of {max_pixels:,}")
            image.load()
            if image.mode in ("I;16", "I;16B", "I;16L", "I"):
                array = np.asarray(image, dtype=np.float64) / 65535.0
            elif image.mode == "F":
                array = np.asarray(image, dtype=np.float64)
            else:
                array = np.asarray(image.convert("L"), dtype=np.float64) / 255.0
    except LimitExceeded:
        raise
    except (OSError, UnidentifiedImageError, SyntaxError, ValueError, Image.DecompressionBombError) as exc:
        raise InputError(f"{path}: truncated or unreadable image: {exc}") from exc
    return _brightness(array, path)


def _load_npy(path: Path, max_pixels: int) -> np.ndarray:
    try:
        array = np.load(path, mmap_mode="r", allow_pickle=False)
    except Exception as exc:
        raise InputError(f"{path}: malformed or truncated NPY: {exc}") from exc
    if array.dtype.names is not None or array.ndim != 2 or array.dtype.kind not in "fiub":
        raise InputError(f"{path}: a density map must be a 2-D numeric array, got {array.dtype} {array.shape}")
    if array.size > max_pixels:
        raise LimitExceeded(f"{path}: {array.shape[1]}x{array.shape[0]} pixels exceed the limit of {max_pixels:,}")
    values = np.asarray(array, dtype=np.float64)
    if array.dtype.kind in "ui":
        values = values / np.iinfo(array.dtype).max
    return _brightness(values, path)


def _brightness(values: np.ndarray, path: Path) -> np.ndarray:
    if values.size == 0:
        raise InputError(f"{path}: the image has no pixels")
    if not np.isfinite(values).all():
        raise InputError(f"{path}: the map holds NaN or infinite values")
    if values.min() < 0:
        raise InputError(f"{path}: the map holds negative values")
    top = float(values.max())
    if top > 1.0:
        values = values / top
    return values.astype(np.float32)


def image_kind(brightness: np.ndarray) -> MapKind:
    """'occupancy' when near-white pixels outnumber near-black ones (white free space, black walls),
    else 'density' (dark background, bright walls)."""
    white = int((brightness >= 0.9).sum())
    black = int((brightness <= 0.1).sum())
    return "occupancy" if white > black else "density"


def occupancy_classes(
    brightness: np.ndarray, *, negate: bool = False, occupied_thresh: float = 0.65, free_thresh: float = 0.196,
    mode: str = "trinary",
) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
    """(occupied, free) bool masks (H, W) by ROS map_server's rule (see the module docstring)."""
    if mode == "raw":
        value = np.round(brightness * 255.0)
        return (value >= occupied_thresh * 100) & (value <= 100), value <= free_thresh * 100
    p = brightness if negate else 1.0 - brightness
    value8 = np.round(p * 255.0) / 255.0  # compare on the 8-bit grid, as map_server does
    return value8 > occupied_thresh, value8 < free_thresh


def occupancy_evidence(
    occupied: np.ndarray, free: np.ndarray, metres_per_pixel: float, thin_wall_m: float = 0.3
) -> tuple[np.ndarray, np.ndarray]:
    """(wall, unknown) masks: walls = occupied | thin non-free structures | unknown edges along free space."""
    unknown = ~occupied & ~free
    radius = max(1, int(round(thin_wall_m / metres_per_pixel / 2)))
    disk = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * radius + 1, 2 * radius + 1))
    wide = cv2.morphologyEx(unknown.astype(np.uint8), cv2.MORPH_OPEN, disk).astype(bool)
    near_free = cv2.dilate(free.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
    wall = occupied | (unknown & ~wide) | (wide & near_free)
    return wall, wide & ~wall


def _find_yaml(image_path: Path) -> Path | None:
    for candidate in (image_path.with_suffix(".yaml"), image_path.with_suffix(".yml")):
        if candidate.is_file():
            return candidate
    for candidate in sorted(image_path.parent.glob("*.y*ml")):
        try:
            info = read_ros_map_yaml(candidate)
        except InputError:
            continue
        if info.image.resolve() == image_path.resolve():
            return candidate
    return None


def read_top_view(
    path: str | Path,
    *,
    kind: MapKind | None = None,
    resolution_m: float = DEFAULT_RESOLUTION_M,
    map_yaml: str | Path | None = None,
    max_pixels: int = DEFAULT_MAX_PIXELS,
    thin_wall_m: float = 0.3,
) -> TopViewMap:
    """Read a density or occupancy map (image, 2-D NPY, or a ROS map YAML naming its image).

    ``kind`` forces density or occupancy (else ``image_kind`` decides; a ROS YAML means
    occupancy). ``map_yaml`` gives the ROS YAML; otherwise one beside the image is used when it
    exists, else ``resolution_m`` with the lower-left corner at (0, 0).
    """
    path = Path(path)
    if sniff_format(path) == "ros_yaml":
        map_yaml, path = path, read_ros_map_yaml(path).image
        kind = kind or "occupancy"
    yaml_path = Path(map_yaml) if map_yaml is not None else _find_yaml(path)
    info = read_ros_map_yaml(yaml_path) if yaml_path is not None else None
    if info is not None and map_yaml is not None and info.image.resolve() != path.resolve():
        log.info("%s names image %s; reading %s with its geometry", yaml_path, info.image, path)
    resolution = info.resolution if info is not None else float(resolution_m)
    if not (np.isfinite(resolution) and resolution > 0):
        raise InputError(f"resolution must be a positive number of metres per pixel, got {resolution}")
    origin = info.origin if info is not None else (0.0, 0.0, 0.0)
    if abs(origin[2]) > 1e-9:
        warnings.warn(f"{yaml_path}: map yaw {origin[2]} rad is ignored", stacklevel=2)
    brightness = load_image(path, max_pixels)
    height, width = brightness.shape
    transform = ros_transform(resolution, origin[0], origin[1], width, height)
    kind = kind or image_kind(brightness)
    if kind == "density":
        top = float(brightness.max())
        if top <= 0:
            raise InputError(f"{path}: the density map is empty (all zero)")
        return TopViewMap((brightness / top).astype(np.float32), transform, kind="density")
    if kind != "occupancy":
        raise InputError(f"unknown map kind {kind!r} (density or occupancy)")
    settings = {} if info is None else {
        "negate": info.negate, "occupied_thresh": info.occupied_thresh, "free_thresh": info.free_thresh,
        "mode": info.mode,
    }  # fmt: skip
    occupied, free = occupancy_classes(brightness, **settings)
    wall, unknown = occupancy_evidence(occupied, free, resolution, thin_wall_m)
    if not wall.any():
        raise InputError(f"{path}: the occupancy map shows no walls or obstacles")
    if not free.any():
        raise InputError(f"{path}: the occupancy map shows no free space")
    return TopViewMap(wall.astype(np.float32), transform, free=free, unknown=unknown, kind="occupancy")


def write_density_png(path: str | Path, density: np.ndarray, bits: Literal[8, 16] = 8) -> None:
    """Write a density map (H, W) in [0, 1] as an 8- or 16-bit grey PNG (bright = dense)."""
    scale, dtype = (255, np.uint8) if bits == 8 else (65535, np.uint16)
    values = np.round(np.clip(np.asarray(density, np.float64), 0, 1) * scale).astype(dtype)
    if not cv2.imwrite(str(path), values):
        raise InputError(f"{path}: cannot write PNG")


def write_ros_map(image_path: str | Path, occupied: np.ndarray, free: np.ndarray, transform: PixelTransform) -> Path:
    """Write an occupancy map as a ROS trinary PGM/PNG (0 occupied, 254 free, 205 unknown) plus its YAML."""
    image_path = Path(image_path)
    grey = np.full(occupied.shape, 205, np.uint8)
    grey[free] = 254
    grey[occupied] = 0
    if not cv2.imwrite(str(image_path), grey):
        raise InputError(f"{image_path}: cannot write the map image")
    res = transform.metres_per_pixel
    origin = [transform.origin_x - res / 2, transform.origin_y - (transform.height - 0.5) * res, 0.0]
    yaml_path = image_path.with_suffix(".yaml")
    yaml_path.write_text(
        yaml.safe_dump({"image": image_path.name, "resolution": res, "origin": origin, "negate": 0,
                        "occupied_thresh": 0.65, "free_thresh": 0.196, "mode": "trinary"}, sort_keys=False),
        encoding="utf-8",
    )  # fmt: skip
    return yaml_path
