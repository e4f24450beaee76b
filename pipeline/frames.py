"""Recorded frame pairs: read and replay 8-bit frames (PNG or raw) into the flight sensor.

The flight pipeline must run on recorded frames with nothing but its own dependencies installed
(numpy, scipy and numba; no image library, no renderer), so the PNG codec here is the
project's own (zlib and a numba-compiled row un-filter): 8-bit greyscale, non-interlaced,
every PNG filter type. Rendered radiance layers (OpenEXR) are composed into frames by the
optics subpackage instead.

A file that is not such a frame raises :class:`FrameError` naming the file and what is wrong:
a bad signature, a chunk that is truncated or fails its CRC, a missing, repeated or malformed
IHDR, a header other than 8-bit greyscale (colour type 0, compression and filter method 0,
no interlace), an unknown critical chunk, bytes after IEND, a frame larger than
``MAX_SIDE`` pixels on a side, image data that inflates to more or less than the header
declares, or bytes after the compressed stream. Inflation is bounded by the declared size,
so a small file that would inflate to gigabytes costs no more memory than a legal frame.
``.npy`` files are checked the same way from their header (dtype uint8, two dimensions, at
most ``MAX_SIDE`` on a side) before any array is allocated.
"""

import io
import os
import re
import struct
import zlib
from pathlib import Path

import numpy as np

from avgsim.validation import (
    MAX_DATA_FILE_BYTES,
    check_frame,
    check_integer,
    read_input_file,
)

__all__ = ["MAX_SIDE", "FrameError", "RecordedFrames", "read_frame", "write_png"]

_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
#: Largest frame side read_frame accepts, pixels: an 8192 x 8192 8-bit frame is 64 MiB, eight
#: times the side of the 1024 x 1024 imager; anything larger is not a frame of this sensor.
MAX_SIDE = 8192
_IHDR = struct.Struct(">IIBBBBB")  # width, height, bit depth, colour type, compression,
# filter method, interlace


class FrameError(ValueError):
    """A frame file that cannot be read as an 8-bit frame."""


def _png_chunks(path, data):
    """The (type, body) chunks of a PNG file up to IEND, every CRC checked."""
    if not data.startswith(_PNG_SIGNATURE):
        raise FrameError(f"read_frame(): {path} is not a PNG file (bad signature)")
    pos = len(_PNG_SIGNATURE)
    while True:
        if pos + 8 > len(data):
            raise FrameError(f"read_frame(): {path} is truncated (no IEND chunk)")
        (length,) = struct.unpack(">I", data[pos : pos + 4])
        kind = data[pos + 4 : pos + 8]
        if pos + 12 + length > len(data):
            raise FrameError(f"read_frame(): {path} is truncated inside a {kind!r} chunk")
        body = data[pos + 8 : pos + 8 + length]
        (crc,) = struct.unpack(">I", data[pos + 8 + length : pos + 12 + length])
        if zlib.crc32(kind + body) & 0xFFFFFFFF != crc:
            raise FrameError(f"read_frame(): {path}: CRC mismatch in a {kind!r} chunk")
        pos += 12 + length
        yield kind, body
        if kind == b"IEND":
            if pos != len(data):
                raise FrameError(
                    f"read_frame(): {path} has {len(data) - pos} bytes after its IEND chunk; "
                    f"expected the file to end there"
                )
            return


def _png_header(path, body):
    """(rows, cols) of an IHDR chunk's body, refused unless an 8-bit greyscale frame."""
    if len(body) != _IHDR.size:
        raise FrameError(
            f"read_frame(): {path}: IHDR chunk has {len(body)} bytes; expected {_IHDR.size}"
        )
    cols, rows, depth, color, compression, filtering, interlace = _IHDR.unpack(body)
    if depth != 8 or color != 0 or interlace != 0:
        raise FrameError(
            f"read_frame(): {path} is a PNG of bit depth {depth}, colour type {color}, "
            f"interlace {interlace}; expected an 8-bit greyscale, non-interlaced frame"
        )
    if compression != 0 or filtering != 0:
        raise FrameError(
            f"read_frame(): {path}: IHDR declares compression method {compression} and filter "
            f"method {filtering}; PNG defines only 0 for both"
        )
    if not (1 <= rows <= MAX_SIDE and 1 <= cols <= MAX_SIDE):
        raise FrameError(
            f"read_frame(): {path} declares a {cols} x {rows} frame; expected 1 to {MAX_SIDE} "
            f"pixels on each side (frames.MAX_SIDE)"
        )
    return rows, cols


def _inflate(path, compressed, size):
    """The zlib stream ``compressed`` inflated to exactly ``size`` bytes, or FrameError;
    never more than ``size`` bytes are produced."""
    inflater = zlib.decompressobj()
    try:
        raw = inflater.decompress(compressed, size)
        if len(raw) == size and not inflater.eof:
            # the output is full: any more is too much (an empty block or the checksum may
            # still follow, and ends the stream)
            if inflater.decompress(inflater.unconsumed_tail, 1):
                raise FrameError(
                    f"read_frame(): {path}: image data inflates to more than the {size} bytes "
                    f"its IHDR declares"
                )
    except zlib.error as e:
        raise FrameError(f"read_frame(): {path}: corrupt image data ({e})") from None
    if not inflater.eof:
        raise FrameError(
            f"read_frame(): {path}: image data ends before its zlib stream does ({len(raw)} of "
            f"{size} bytes inflated); the file is truncated or corrupt"
        )
    if inflater.unused_data:
        raise FrameError(
            f"read_frame(): {path}: {len(inflater.unused_data)} bytes after the end of the "
            f"zlib stream; expected the image data to end with it"
        )
    if len(raw) != size:
        raise FrameError(f"read_frame(): {path}: image data has {len(raw)} bytes; expected {size}")
    return raw


def _read_png(path, data):
    header = None
    idat = bytearray()
    for kind, body in _png_chunks(path, data):
        if kind == b"IHDR":
            if header is not None:
                raise FrameError(f"read_frame(): {path} has more than one IHDR chunk")
            header = _png_header(path, body)
        elif kind == b"IEND":
            pass  # the last chunk: _png_chunks stops there
        elif header is None:
            raise FrameError(
                f"read_frame(): {path}: {kind!r} chunk before IHDR; expected IHDR first"
            )
        elif kind == b"IDAT":
            idat += body
        elif not (kind.isalpha() and kind[:1].islower()):
            # ancillary chunks (first letter lower case) may be skipped; critical ones not
            raise FrameError(
                f"read_frame(): {path}: unknown critical chunk {kind!r}; an 8-bit greyscale "
                f"frame has only IHDR, IDAT and IEND (and ancillary chunks)"
            )
    if header is None:
        raise FrameError(f"read_frame(): {path} has no IHDR chunk")
    rows, cols = header
    raw = np.frombuffer(_inflate(path, bytes(idat), rows * (cols + 1)), np.uint8)
    from avgsim.pipeline._kernels import png_unfilter  # numba, on first use

    out, bad_row = png_unfilter(raw, rows, cols)
    if bad_row:
        raise FrameError(f"read_frame(): {path}: unknown PNG filter on row {bad_row - 1}")
    return out


def _read_npy(path, data):
    """An 8-bit frame from .npy bytes, its header checked before anything is allocated."""
    stream = io.BytesIO(data)
    try:
        version = np.lib.format.read_magic(stream)
        read_header = {
            (1, 0): np.lib.format.read_array_header_1_0,
            (2, 0): np.lib.format.read_array_header_2_0,
        }.get(version)
        if read_header is None:
            raise FrameError(f"read_frame(): {path}: .npy format version {version} is not read")
        shape, fortran, dtype = read_header(stream)
    except ValueError as e:
        raise FrameError(f"read_frame(): {path} is not a readable .npy file: {e}") from None
    if dtype != np.uint8:
        raise FrameError(
            f"read_frame(): {path} has dtype {dtype}; expected uint8 (an 8-bit frame as the "
            f"imager reads it out)"
        )
    if len(shape) != 2 or not all(1 <= n <= MAX_SIDE for n in shape):
        raise FrameError(
            f"read_frame(): {path} has shape {shape}; expected a 2-D frame of 1 to {MAX_SIDE} "
            f"pixels on each side (frames.MAX_SIDE)"
        )
    body = data[stream.tell() :]
    if len(body) != shape[0] * shape[1]:
        raise FrameError(
            f"read_frame(): {path} has {len(body)} bytes of data; its header's {shape} frame "
            f"has {shape[0] * shape[1]}"
        )
    frame = np.frombuffer(body, np.uint8).reshape(shape, order="F" if fortran else "C")
    return np.ascontiguousarray(frame)


def read_frame(path, *, shape=None):
    """Read one 8-bit frame: ``.png`` (greyscale), ``.raw`` (needs ``shape``) or ``.npy``.

    Parameters
    ----------
    path : str or Path
        The frame file.
    shape : (rows, cols) int, optional
        Frame size in pixels; required for ``.raw`` files (bytes row by row, no header).

    Returns
    -------
    frame : (rows, cols) uint8 ndarray
        Intensities, DN, indexed ``frame[y, x]``; at most ``MAX_SIDE`` pixels on each side.

    Raises
    ------
    FrameError
        For a file that cannot be read or is not such a frame (the module docstring lists
        the checks), naming the file and what is wrong.
    TypeError, ValueError
        For a ``shape`` that is not two integers in [1, MAX_SIDE].
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in (".png", ".raw", ".npy"):
        raise FrameError(f"read_frame(): {path} has suffix {suffix!r}; expected .png, .raw or .npy")
    try:
        data = read_input_file(path, MAX_DATA_FILE_BYTES)
    except OSError as e:
        raise FrameError(f"read_frame(): cannot read {path}: {e.strerror}") from None
    except ValueError as e:  # a NUL in the path
        raise FrameError(f"read_frame(): cannot read {path}: {e}") from None
    if suffix == ".png":
        return _read_png(path, data)
    if suffix == ".raw":
        if shape is None:
            raise FrameError(f"read_frame(): {path} is raw; pass shape=(rows, cols)")
        rows, cols = shape
        rows = check_integer("read_frame", "shape[0]", rows, low=1, high=MAX_SIDE)
        cols = check_integer("read_frame", "shape[1]", cols, low=1, high=MAX_SIDE)
        if len(data) != rows * cols:
            raise FrameError(
                f"read_frame(): {path} has {len(data)} bytes; a {rows}x{cols} "
                f"8-bit frame has {rows * cols}"
            )
        return np.frombuffer(data, np.uint8).reshape(rows, cols).copy()
    return _read_npy(path, data)


def write_png(path, frame):
    """Write an 8-bit frame as a greyscale PNG (lossless).

    The file is written to ``path + ".part"`` first and then renamed over ``path``.

    Parameters
    ----------
    path : str or Path
        Destination file.
    frame : (rows, cols) uint8 ndarray
        Intensities, DN, indexed ``frame[y, x]`` (docs/conventions.md).

    Raises
    ------
    TypeError, ValueError
        For a ``frame`` that is not a non-empty 2-D uint8 array.
    """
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

    Calling the source with the sensor's ImagingRequest returns the next pair (the
    settings were fixed when the frames were recorded): ``(fg, bg)``, two
    ``(rows, cols)`` uint8 frames in DN; it raises StopIteration at the end.

    Parameters
    ----------
    pairs : sequence of (fg_path, bg_path), or a folder
        A folder is read as its ``.png``, ``.raw`` and ``.npy`` files named with ``fg`` or
        ``bg``, paired by the rest of the name (``0001_fg.png`` with ``0001_bg.png``,
        ``cycle00012_fg.png`` with ``cycle00012_bg.png``) and replayed in the order of the
        cycle numbers in those names. A frame without its partner, or two frames for one
        place, is a FrameError naming the files.
    shape : (rows, cols) int, optional
        Frame size in pixels; required for raw files.
    """

    def __init__(self, pairs, *, shape=None):
        if isinstance(pairs, str | os.PathLike):
            pairs = _pairs_in(Path(pairs))
        self.pairs = [(Path(f), Path(b)) for f, b in pairs]
        self.shape = shape
        self._next = 0

    def __len__(self):
        return len(self.pairs)

    def __call__(self, request=None, pose=None):
        """The next recorded pair.

        Parameters
        ----------
        request, pose : optional
            Ignored (a frame source's arguments): the recording fixed both.

        Returns
        -------
        fg, bg : (rows, cols) uint8 ndarray
        """
        if self._next >= len(self.pairs):
            raise StopIteration("RecordedFrames: no more recorded frames")
        f, b = self.pairs[self._next]
        self._next += 1
        return read_frame(f, shape=self.shape), read_frame(b, shape=self.shape)


_RECORDED = (".png", ".raw", ".npy")


def _pair_key(path, exposure):
    """The name of ``path`` with its exposure tag (``fg`` or ``bg``) taken out: what the two
    frames of a pair share."""
    return path.stem.replace(exposure, "\0", 1) + path.suffix.lower()


def _cycle_order(key):
    """Sort key of a pair: the numbers in its name as numbers (cycle9 before cycle10)."""
    return tuple(int(n) for n in re.findall(r"[0-9]+", key)), key


def _pairs_in(folder):
    """The (fg, bg) pairs of a folder of recorded frames, matched by name, in cycle order."""
    where = f"RecordedFrames(): {folder}"
    if not folder.is_dir():
        raise FrameError(f"{where} is not a folder")
    found = {"fg": {}, "bg": {}}
    for p in sorted(folder.iterdir()):
        if p.suffix.lower() not in _RECORDED:
            continue
        tags = [t for t in ("fg", "bg") if t in p.stem]
        if len(tags) != 1:
            continue  # a name with neither tag is not a frame of a pair; with both, ambiguous
        key = _pair_key(p, tags[0])
        if key in found[tags[0]]:
            raise FrameError(f"{where}: {found[tags[0]][key].name} and {p.name} are the same frame")
        found[tags[0]][key] = p
    fg, bg = found["fg"], found["bg"]
    lonely = [
        f"{p.name} has no {name} partner (expected {p.name.replace(tag, other, 1)})"
        for tag, other, name in (("fg", "bg", "background"), ("bg", "fg", "foreground"))
        for key, p in found[tag].items()
        if key not in found[other]
    ]
    if lonely:
        raise FrameError(
            f"{where}: " + "; ".join(lonely[:10]) + ("; ..." if len(lonely) > 10 else "")
        )
    if not fg:
        raise FrameError(
            f"{where} holds no frame pairs; expected files such as 0001_fg.png and 0001_bg.png"
        )
    return [(fg[k], bg[k]) for k in sorted(fg, key=_cycle_order)]
