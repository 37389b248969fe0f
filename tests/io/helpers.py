"""Synthetic scenes and writers the input-layer tests share (an LZF compressor and a PCD writer)."""

from __future__ import annotations

from pathlib import Path

import numpy as np


def box_surface(lo: np.ndarray, hi: np.ndarray, per_m2: float, rng: np.random.Generator,
                faces: tuple[str, ...] = ("x0", "x1", "y0", "y1", "z0", "z1")) -> np.ndarray:  # fmt: skip
    """Points (n, 3) sampled uniformly on the chosen faces of an axis-aligned box."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    size = hi - lo
    parts = []
    for face in faces:
        axis, side = "xyz".index(face[0]), int(face[1])
        others = [a for a in range(3) if a != axis]
        n = max(1, int(per_m2 * size[others[0]] * size[others[1]]))
        pts = lo + rng.random((n, 3)) * size
        pts[:, axis] = hi[axis] if side else lo[axis]
        parts.append(pts)
    return np.concatenate(parts)


def box_room(rng: np.random.Generator, size=(6.0, 4.5, 2.7), per_m2: float = 150.0, furniture: bool = True,
             ceiling: bool = True, z0: float = 0.0, noise: float = 0.005) -> np.ndarray:  # fmt: skip
    """A z-up room (n, 3) metres: floor, walls, optional ceiling, a table and a cabinet."""
    w, d, h = size
    faces = ("x0", "x1", "y0", "y1", "z0") + (("z1",) if ceiling else ())
    parts = [box_surface([0, 0, z0], [w, d, z0 + h], per_m2, rng, faces)]
    if furniture:
        parts.append(box_surface([1.0, 1.0, z0], [2.6, 1.9, z0 + 0.75], per_m2, rng, ("x0", "x1", "y0", "y1", "z1")))
        parts.append(box_surface([4.2, 0.2, z0], [5.6, 0.8, z0 + 1.1], per_m2, rng, ("x0", "x1", "y0", "y1", "z1")))
    pts = np.concatenate(parts)
    return pts + rng.normal(0, noise, pts.shape)


def two_storeys(rng: np.random.Generator) -> np.ndarray:
    """Two stacked rooms: storey 0 from z 0 to 2.8, a 0.3 m slab, storey 1 from 3.1 to 5.9."""
    return np.concatenate([box_room(rng, (6.0, 4.5, 2.8)), box_room(rng, (6.0, 4.5, 2.8), z0=3.1)])


def lzf_compress(data: bytes) -> bytes:
    """A greedy LZF compressor (liblzf's format): literal runs and back references, 3-byte hash."""
    out, literal, table = bytearray(), bytearray(), {}
    i, n = 0, len(data)

    def flush() -> None:
        while literal:
            out.append(min(len(literal), 32) - 1)
            out.extend(literal[:32])
            del literal[:32]

    while i < n:
        if i + 2 < n:
            key = data[i : i + 3]
            ref = table.get(key)
            table[key] = i
            if ref is not None and i - ref - 1 < 8192:
                length, limit = 3, min(264, n - i)
                while length < limit and data[ref + length] == data[i + length]:
                    length += 1
                flush()
                offset, code = i - ref - 1, length - 2
                if code < 7:
                    out.append((code << 5) | (offset >> 8))
                else:
                    out += bytes([(7 << 5) | (offset >> 8), code - 7])
                out.append(offset & 0xFF)
                i += length
                continue
        literal.append(data[i])
        i += 1
    flush()
    return bytes(out)


def write_pcd(path: Path, xyz: np.ndarray, rgb: np.ndarray | None, data: str) -> None:
    """Write a PCD v0.7 file with float x y z (and packed float rgb) as ascii, binary or binary_compressed."""
    n = len(xyz)
    fields = [("x", "<f4"), ("y", "<f4"), ("z", "<f4")] + ([("rgb", "<f4")] if rgb is not None else [])
    rec = np.empty(n, dtype=fields)
    rec["x"], rec["y"], rec["z"] = xyz[:, 0], xyz[:, 1], xyz[:, 2]
    if rgb is not None:
        packed = (rgb[:, 0].astype(np.uint32) << 16) | (rgb[:, 1].astype(np.uint32) << 8) | rgb[:, 2]
        rec["rgb"] = packed.view(np.float32)
    names = " ".join(f for f, _ in fields)
    k = len(fields)
    header = (f"# .PCD v0.7 - Point Cloud Data file format\nVERSION 0.7\nFIELDS {names}\nSIZE {' '.join(['4'] * k)}\n"
              f"TYPE {' '.join(['F'] * k)}\nCOUNT {' '.join(['1'] * k)}\nWIDTH {n}\nHEIGHT 1\n"
              f"VIEWPOINT 0 0 0 1 0 0 0\nPOINTS {n}\nDATA {data}\n")  # fmt: skip
    with open(path, "wb") as fh:
        fh.write(header.encode("ascii"))
        if data == "ascii":
            for row in rec:
                values = [repr(float(row[f])) for f in ("x", "y", "z")]
                if rgb is not None:
                    values.append(str(int(np.float32(row["rgb"]).view(np.uint32))))
                fh.write((" ".join(values) + "\n").encode("ascii"))
        elif data == "binary":
            fh.write(rec.tobytes())
        else:
            raw = b"".join(np.ascontiguousarray(rec[f]).tobytes() for f, _ in fields)
            packed = lzf_compress(raw)
            fh.write(np.array([len(packed), len(raw)], "<u4").tobytes() + packed)
