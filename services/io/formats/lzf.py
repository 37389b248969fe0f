"""LZF decompression (liblzf's format, used by PCD ``DATA binary_compressed``).

No maintained PyPI package decompresses LZF from bytes with a wheel for our platform
(``python-lzf`` is source-only, ``lzf-python`` only works on files), so this is a small
pure-Python decoder. Throughput is about 5-15 MB/s of output, enough for PCD files of a few
million points; it never reads or writes outside the buffers and reports corrupt data.
"""

from __future__ import annotations

from services.errors import InputError


def lzf_decompress(data: bytes | memoryview, expected_size: int) -> bytes:
    """Decode an LZF stream into exactly ``expected_size`` bytes; InputError if it is corrupt."""
    src = bytes(data)
    n_in = len(src)
    out = bytearray()
    ip = 0
    while ip < n_in:
        ctrl = src[ip]
        ip += 1
        if ctrl < 32:  # literal run of ctrl + 1 bytes
            run = ctrl + 1
            if ip + run > n_in:
                raise InputError("LZF data is truncated (a literal run runs past the end)")
            out += src[ip : ip + run]
            ip += run
        else:  # back reference: length (ctrl >> 5) + 2, offset from the high bits and the next byte
            length = ctrl >> 5
            if length == 7:
                if ip >= n_in:
                    raise InputError("LZF data is truncated (a back reference is cut)")
                length += src[ip]
                ip += 1
            if ip >= n_in:
                raise InputError("LZF data is truncated (a back reference is cut)")
            ref = len(out) - ((ctrl & 0x1F) << 8) - src[ip] - 1
            ip += 1
            length += 2
            if ref < 0:
                raise InputError("LZF data is corrupt (a back reference points before the start)")
            distance = len(out) - ref
            if distance >= length:
                out += out[ref : ref + length]
            else:  # overlapping copy repeats the last `distance` bytes
                pattern = out[ref:]
                out += (pattern * (length // distance + 1))[:length]
        if len(out) > expected_size:
            raise InputError(f"LZF data decodes to more than the declared {expected_size} bytes")
    if len(out) != expected_size:
        raise InputError(f"LZF data decodes to {len(out)} bytes, the header declares {expected_size}")
    return bytes(out)
