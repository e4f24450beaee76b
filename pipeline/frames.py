"""Recorded frame pairs: read and replay 8-bit frames (PNG or raw) into the flight sensor.

The flight pipeline must run on recorded frames with nothing but numpy installed, so the
PNG codec here is the project's own (zlib and a compiled row un-filter): 8-bit greyscale,
non-interlaced, every PNG filter type. Rendered radiance layers (OpenEXR) are composed into
frames by the optics subpackage instead.
"""

import io
import os
import struct
import zlib
from pathlib import Path

import numba
import numpy as np

from avgsim.validation import check_frame

__all__ = ["FrameError", "RecordedFrames", "read_frame", "write_png"]

_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


class FrameError(ValueError):
    """A frame file that cannot be read as an 8-bit frame."""


@numba.njit(cache=True, nogil=True)
def _unfilter(raw, rows, cols):
    """Undo PNG's per-row filters (1 byte per pixel)."""
    out = np.zeros((rows, cols), np.uint8)
    stride = cols + 1
    for y in range(rows):
        ftype = raw[y * stride]
        line = raw[y * stride + 1 : (y + 1) * stride]
        for x in range(cols):
            a = np.int32(out[y, x - 1]) if x > 0 else 0
            b = np.int32(out[y - 1, x]) if y > 0 else 0
            c = np.int32(out[y - 1, x - 1]) if (x > 0 and y > 0) else 0
            v = np.int32(line[x])
            if ftype == 1:
                v += a
            elif ftype == 2:
                v += b
            elif ftype == 3:
                v += (a + b) // 2
            elif ftype == 4:
                p = a + b - c
                pa, pb, pc = abs(p - a), abs(p - b), abs(p - c)
                v += a if (pa <= pb and pa <= pc) else (b if pb <= pc else c)
            elif ftype != 0:
                return out, y + 1  # error marker: row with an unknown filter
            out[y, x] = v & 0xFF
    return out, 0


def _read_png(path, data):
    if not data.startswith(_PNG_SIGNATURE):
        raise FrameError(f"read_frame(): {path} is not a PNG file (bad signature)")
    pos = len(_PNG_SIGNATURE)
    header = None
    idat = bytearray()
    while pos + 8 <= len(data):
        (length,) = struct.unpack(">I", data[pos : pos + 4])
        kind = data[pos + 4 : pos + 8]
        chunk = data[pos + 8 : pos + 8 + length]
        if len(chunk) != length or pos + 12 + length > len(data):
            raise FrameError(f"read_frame(): {path} is truncated inside a {kind!r} chunk")
        (crc,) = struct.unpack(">I", data[pos + 8 + length : pos + 12 + length])
        if zlib.crc32(kind + chunk) & 0xFFFFFFFF != crc:
            raise FrameError(f"read_frame(): {path}: CRC mismatch in a {kind!r} chunk")
        if kind == b"IHDR":
            header = struct.unpack(">IIBBBBB", chunk)
        elif kind == b"IDAT":
            idat += chunk
        elif kind == b"IEND":
            break
        pos += 12 + length
    else:
        raise FrameError(f"read_frame(): {path} is truncated (no IEND chunk)")
    if header is None:
        raise FrameError(f"read_frame(): {path} has no IHDR chunk")
    cols, rows, depth, color, _, _, interlace = header
    if depth != 8 or color != 0 or interlace != 0:
        raise FrameError(
            f"read_frame(): {path} is a PNG of bit depth {depth}, colour type {color}, "
            f"interlace {interlace}; expected an 8-bit greyscale, non-interlaced frame"
        )
    try:
        raw = np.frombuffer(zlib.decompress(bytes(idat)), np.uint8)
    except zlib.error as e:
        raise FrameError(f"read_frame(): {path}: corrupt image data ({e})") from None
    if raw.size != rows * (cols + 1):
        raise FrameError(
            f"read_frame(): {path}: image data has {raw.size} bytes; expected {rows * (cols + 1)}"
        )
    out, bad_row = _unfilter(raw, rows, cols)
    if bad_row:
        raise FrameError(f"read_frame(): {path}: unknown PNG filter on row {bad_row - 1}")
    return out


def read_frame(path, *, shape=None):
    """Read one 8-bit frame: ``.png`` (greyscale), ``.raw`` (needs ``shape``) or ``.npy``.

    Parameters
    ----------
    path : str or Path
    shape : (rows, cols), optional
        Required for ``.raw`` files (bytes row by row, no header).

    Returns
    -------
    frame : (rows, cols) uint8 ndarray
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in (".png", ".raw", ".npy"):
        raise FrameError(f"read_frame(): {path} has suffix {suffix!r}; expected .png, .raw or .npy")
    try:
        data = path.read_bytes()
    except OSError as e:
        raise FrameError(f"read_frame(): cannot read {path}: {e.strerror}") from None
    if suffix == ".png":
        return _read_png(path, data)
    if suffix == ".raw":
        if shape is None:
            raise FrameError(f"read_frame(): {path} is raw; pass shape=(rows, cols)")
        rows, cols = shape
        if len(data) != rows * cols:
            raise FrameError(
                f"read_frame(): {path} has {len(data)} bytes; a {rows}x{cols} "
                f"8-bit frame has {rows * cols}"
            )
        return np.frombuffer(data, np.uint8).reshape(rows, cols).copy()
    if suffix == ".npy":
        try:
            arr = np.load(io.BytesIO(data), allow_pickle=False)
        except ValueError as e:
            raise FrameError(f"read_frame(): {path}: {e}") from None
        try:
            return check_frame("read_frame", str(path), arr)
        except (TypeError, ValueError) as e:
            raise FrameError(str(e)) from None


def write_png(path, frame):
    """Write an 8-bit frame as a greyscale PNG (lossless)."""
    frame = check_frame("write_png", "frame", frame)
    rows, cols = frame.shape
    raw = np.zeros((rows, cols + 1), np.uint8)
    raw[:, 1:] = frame

    def chunk(kind, body):
        return (
            struct.pack(">I", len(body))
            + kind
            + body
            + struct.pack(">I", zlib.crc32(kind + body) & 0xFFFFFFFF)
        )

    png = (
        _PNG_SIGNATURE
        + chunk(b"IHDR", struct.pack(">IIBBBBB", cols, rows, 8, 0, 0, 0, 0))
        + chunk(b"IDAT", zlib.compress(raw.tobytes(), 6))
        + chunk(b"IEND", b"")
    )
    tmp = Path(str(path) + ".part")
    tmp.write_bytes(png)
    os.replace(tmp, path)


class RecordedFrames:
    """A frame source that replays recorded pairs, in order.

    Parameters
    ----------
    pairs : sequence of (fg_path, bg_path), or a folder
        A folder is read as its ``*fg*`` and ``*bg*`` files sorted by name (for example
        ``0001_fg.png``, ``0001_bg.png``).
    shape : (rows, cols), optional
        For raw files.

    Calling the source with the sensor's ImagingRequest returns the next pair (the
    settings were fixed when the frames were recorded); it raises StopIteration at the end.
    """

    def __init__(self, pairs, *, shape=None):
        if isinstance(pairs, str | os.PathLike):
            folder = Path(pairs)
            fgs = sorted(p for p in folder.iterdir() if "fg" in p.stem)
            bgs = sorted(p for p in folder.iterdir() if "bg" in p.stem)
            if len(fgs) != len(bgs) or not fgs:
                raise FrameError(
                    f"RecordedFrames(): {folder} has {len(fgs)} foreground and "
                    f"{len(bgs)} background frames; expected equal, non-zero counts"
                )
            pairs = list(zip(fgs, bgs, strict=True))
        self.pairs = [(Path(f), Path(b)) for f, b in pairs]
        self.shape = shape
        self._next = 0

    def __len__(self):
        return len(self.pairs)

    def __call__(self, request=None):
        if self._next >= len(self.pairs):
            raise StopIteration("RecordedFrames: no more recorded frames")
        f, b = self.pairs[self._next]
        self._next += 1
        return read_frame(f, shape=self.shape), read_frame(b, shape=self.shape)
