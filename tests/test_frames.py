"""Recorded frames: PNG codec against OpenCV, raw and npy, replay, bad files; hardened
readers: a malformed PNG or npy file gets a FrameError naming what was wrong and what is
expected, its header checked before anything is allocated or inflated."""

import struct
import tracemalloc
import zlib

import cv2
import numpy as np
import pytest

from avgsim.pipeline.frames import MAX_SIDE, FrameError, RecordedFrames, read_frame, write_png
from helpers import assert_refused


@pytest.mark.parametrize("compression", [0, 3, 9])
def test_png_reader_matches_opencv(tmp_path, rng, compression):
    # OpenCV's encoder picks every PNG row filter (None, Sub, Up, Average, Paeth) on a mix
    # of noise, ramps and flat regions; cv2.imread is the oracle.
    frame = rng.integers(0, 256, (61, 83)).astype(np.uint8)
    frame[10:30, :] = np.arange(83, dtype=np.uint8)
    frame[40:50, 20:60] = 17
    path = tmp_path / "f.png"
    cv2.imwrite(str(path), frame, [cv2.IMWRITE_PNG_COMPRESSION, compression])
    np.testing.assert_array_equal(read_frame(path), cv2.imread(str(path), cv2.IMREAD_UNCHANGED))


def test_png_writer_is_read_by_opencv(tmp_path, rng):
    frame = rng.integers(0, 256, (40, 50)).astype(np.uint8)
    write_png(tmp_path / "w.png", frame)
    np.testing.assert_array_equal(cv2.imread(str(tmp_path / "w.png"), cv2.IMREAD_UNCHANGED), frame)
    assert not (tmp_path / "w.png.part").exists()


def test_raw_and_npy(tmp_path, rng):
    frame = rng.integers(0, 256, (12, 9)).astype(np.uint8)
    (tmp_path / "f.raw").write_bytes(frame.tobytes())
    np.testing.assert_array_equal(read_frame(tmp_path / "f.raw", shape=(12, 9)), frame)
    np.save(tmp_path / "f.npy", frame)
    np.testing.assert_array_equal(read_frame(tmp_path / "f.npy"), frame)
    with pytest.raises(FrameError, match="has 108 bytes; a 10x10 8-bit frame has 100"):
        read_frame(tmp_path / "f.raw", shape=(10, 10))
    with pytest.raises(FrameError, match="pass shape"):
        read_frame(tmp_path / "f.raw")


def test_bad_files_are_named(tmp_path, rng):
    cv2.imwrite(str(tmp_path / "c.png"), rng.integers(0, 256, (8, 8, 3)).astype(np.uint8))
    cv2.imwrite(str(tmp_path / "d.png"), rng.integers(0, 65535, (8, 8)).astype(np.uint16))
    good = tmp_path / "g.png"
    write_png(good, np.zeros((8, 8), np.uint8))
    np.save(tmp_path / "f.npy", np.zeros((4, 4)))
    assert_refused(
        read_frame,
        FrameError,
        [
            (tmp_path / "c.png", None, "colour type 2"),
            (tmp_path / "d.png", None, "bit depth 16"),
            (tmp_path / "t.png", good.read_bytes()[:-20], "truncated"),
            (tmp_path / "n.png", b"not a png at all", "bad signature"),
            (tmp_path / "missing.png", None, "cannot read"),
            (good.with_suffix(".jpg"), None, r"expected \.png, \.raw or \.npy"),
            (tmp_path / "f.npy", None, "dtype float64"),
        ],
    )


def test_recorded_frames_replay_in_order(tmp_path, rng):
    frames = [rng.integers(0, 256, (6, 7)).astype(np.uint8) for _ in range(6)]
    for k in range(3):
        write_png(tmp_path / f"{k:04d}_fg.png", frames[2 * k])
        write_png(tmp_path / f"{k:04d}_bg.png", frames[2 * k + 1])
    src = RecordedFrames(tmp_path)
    assert len(src) == 3
    for k in range(3):
        fg, bg = src(None)
        np.testing.assert_array_equal(fg, frames[2 * k])
        np.testing.assert_array_equal(bg, frames[2 * k + 1])
    with pytest.raises(StopIteration):
        src(None)
    (tmp_path / "0003_fg.png").write_bytes((tmp_path / "0000_fg.png").read_bytes())
    with pytest.raises(
        FrameError, match=r"0003_fg.png has no background partner \(expected 0003_bg.png\)"
    ):
        RecordedFrames(tmp_path)


@pytest.mark.parametrize(
    "names, error",
    [
        (["0001_fg.png", "0002_bg.png"], "0001_fg.png has no background partner"),
        (["0001_fg.png", "0002_bg.png"], "0002_bg.png has no foreground partner"),
        (["cycle00010_bg.npy", "cycle00010_fg.png"], "cycle00010_fg.png has no background"),
        (["a_fg.png", "a_bg.png", "a_fg.npy", "a_bg.npy", "b_fg.png"], "b_fg.png has no"),
        (["notes_fg.txt", "x.png"], "holds no frame pairs"),
    ],
)
def test_recorded_pairs_must_match_by_name(tmp_path, rng, names, error):
    frame = rng.integers(0, 256, (4, 5)).astype(np.uint8)
    for n in names:
        if n.endswith(".npy"):
            np.save(tmp_path / n, frame)
        else:
            write_png(tmp_path / n, frame) if n.endswith(".png") else (tmp_path / n).write_text("")
    with pytest.raises(FrameError, match=error):
        RecordedFrames(tmp_path)


def test_recorded_pairs_replay_in_cycle_order_not_name_order(tmp_path, rng):
    """cycle9 before cycle10 (a name sort would put cycle10 first); each fg with its bg."""
    cycles = [10, 9, 100, 2]
    for c in cycles:
        write_png(tmp_path / f"cycle{c}_fg.png", np.full((3, 3), c, np.uint8))
        write_png(tmp_path / f"cycle{c}_bg.png", np.full((3, 3), 200 - c, np.uint8))
    src = RecordedFrames(tmp_path)
    seen = [src(None) for _ in cycles]
    assert [int(fg[0, 0]) for fg, _ in seen] == sorted(cycles)
    assert all(int(bg[0, 0]) == 200 - int(fg[0, 0]) for fg, bg in seen)


# -- defect 4: PNG headers and inflation bounded --------------------------------------------------


def _chunk(kind, body):
    return struct.pack(">I", len(body)) + kind + body + struct.pack(">I", zlib.crc32(kind + body))


FRAME = (np.arange(20, dtype=np.uint8) * 13).reshape(4, 5)
_RAW = np.column_stack([np.zeros(4, np.uint8), FRAME]).tobytes()  # filter type 0 on each row
_SIG = b"\x89PNG\r\n\x1a\n"


def _png(*, header=(5, 4, 8, 0, 0, 0, 0), idat=None, chunks=None, tail=b""):
    ihdr = _chunk(b"IHDR", struct.pack(">IIBBBBB", *header))
    idat = _chunk(b"IDAT", zlib.compress(_RAW) if idat is None else idat)
    if chunks is None:
        chunks = [ihdr, idat]
    return _SIG + b"".join(chunks) + _chunk(b"IEND", b"") + tail


def _bad_crc(chunk):
    return chunk[:-4] + bytes(b ^ 0xFF for b in chunk[-4:])


IHDR = _chunk(b"IHDR", struct.pack(">IIBBBBB", 5, 4, 8, 0, 0, 0, 0))
IDAT = _chunk(b"IDAT", zlib.compress(_RAW))
BAD_PNGS = {
    "signature": (b"\x89PNG\r\n\x1a\x0b" + _png()[8:], r"is not a PNG file \(bad signature\)"),
    "short IHDR": (_png(chunks=[_chunk(b"IHDR", bytes(12)), IDAT]), "IHDR chunk has 12 bytes; ex"),
    "long IHDR": (_png(chunks=[_chunk(b"IHDR", bytes(14)), IDAT]), "IHDR chunk has 14 bytes; ex"),
    "IHDR CRC": (_png(chunks=[_bad_crc(IHDR), IDAT]), r"CRC mismatch in a b'IHDR' chunk"),
    "no IHDR": (_SIG + _chunk(b"IEND", b""), "has no IHDR chunk"),
    "IDAT first": (_png(chunks=[IDAT, IHDR]), r"b'IDAT' chunk before IHDR; expected IHDR first"),
    "two IHDR": (_png(chunks=[IHDR, IHDR, IDAT]), "more than one IHDR chunk"),
    "depth 16": (_png(header=(5, 4, 16, 0, 0, 0, 0)), "bit depth 16, colour type 0, interlace 0;"),
    "palette": (_png(header=(5, 4, 8, 3, 0, 0, 0)), "bit depth 8, colour type 3, interlace 0; ex"),
    "interlaced": (_png(header=(5, 4, 8, 0, 0, 0, 1)), "colour type 0, interlace 1; expected an 8"),
    "compression": (_png(header=(5, 4, 8, 0, 1, 0, 0)), "declares compression method 1 and filter"),
    "filter method": (_png(header=(5, 4, 8, 0, 0, 1, 0)), "method 1; PNG defines only 0 for both"),
    "no width": (_png(header=(0, 4, 8, 0, 0, 0, 0)), "declares a 0 x 4 frame; expected 1 to 8192"),
    "huge": (_png(header=(100_000, 100_000, 8, 0, 0, 0, 0)), "declares a 100000 x 100000 frame"),
    "critical chunk": (_png(chunks=[IHDR, _chunk(b"PLTE", bytes(3)), IDAT]), r"critical chunk b'P"),
    "after IEND": (_png(tail=b"\x00"), "has 1 bytes after its IEND chunk"),
    "truncated": (_png()[:-2], r"truncated inside a b'IEND' chunk"),
    "extra data": (_png(idat=zlib.compress(_RAW) + b"junk"), "4 bytes after the end of the zlib s"),
    "short stream": (_png(idat=zlib.compress(_RAW)[:-6]), "image data ends before its zlib stream"),
    "too much": (_png(idat=zlib.compress(_RAW + bytes(6))), "inflates to more than the 24 bytes"),
    "too little": (_png(idat=zlib.compress(_RAW[:-6])), "image data has 18 bytes; expected 24"),
    "corrupt": (_png(idat=b"\x78\x9c" + bytes(range(40))), "corrupt image data"),
}  # fmt: skip


@pytest.mark.parametrize("case", sorted(BAD_PNGS))
def test_malformed_png_is_named(tmp_path, case):
    data, match = BAD_PNGS[case]
    path = tmp_path / "f.png"
    path.write_bytes(data)
    with pytest.raises(FrameError, match=match) as info:
        read_frame(path)
    assert str(info.value).startswith(f"read_frame(): {path}")


def test_png_reference_frame_and_ancillary_chunks_are_read(tmp_path):
    # the builder's own frame, and one with a tEXt chunk (ancillary: skipped)
    path = tmp_path / "f.png"
    for data in (_png(), _png(chunks=[IHDR, _chunk(b"tEXt", b"k\0v"), IDAT])):
        path.write_bytes(data)
        np.testing.assert_array_equal(read_frame(path), FRAME)


def _zeros_stream(mib):
    """A valid zlib stream of ``mib`` MiB of zeros, about 1 kB per MiB (deflate's best
    ratio is ~1032:1). After a full flush the compressor starts afresh, so every 1 MiB block
    compresses to the same bytes: the stream is built from two compressed blocks."""
    c = zlib.compressobj(9)
    block = bytes(2**20)
    first = c.compress(block) + c.flush(zlib.Z_FULL_FLUSH)
    middle = c.compress(block) + c.flush(zlib.Z_FULL_FLUSH)
    end = c.flush()[:-4]  # the final block, without the Adler-32 of two blocks
    n = mib * 2**20
    adler = ((n % 65521) << 16) | 1  # Adler-32 of n zeros: A stays 1, B adds 1 per byte
    return first + middle * (mib - 1) + end + struct.pack(">I", adler)


def test_zeros_stream_is_what_it_claims():
    assert zlib.decompress(_zeros_stream(3)) == bytes(3 * 2**20)


def test_decompression_bomb_is_refused_in_bounded_memory(tmp_path):
    # under 1 MB that inflates to 0.94 GiB, behind the header of a 64 x 64 frame
    data = _png(header=(64, 64, 8, 0, 0, 0, 0), idat=_zeros_stream(960))
    assert len(data) < 1_000_000
    path = tmp_path / "bomb.png"
    path.write_bytes(data)
    tracemalloc.start()
    try:
        with pytest.raises(FrameError) as info:
            read_frame(path)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 8 * 2**20  # the file and a copy of its IDAT, not the gigabyte
    assert "image data inflates to more than the 4160 bytes its IHDR declares" in str(info.value)


def test_largest_frame_is_read_and_one_more_pixel_refused(tmp_path):
    raw = bytes(MAX_SIDE + 1)  # one row of MAX_SIDE pixels after its filter byte
    path = tmp_path / "wide.png"
    path.write_bytes(_png(header=(MAX_SIDE, 1, 8, 0, 0, 0, 0), idat=zlib.compress(raw)))
    assert read_frame(path).shape == (1, MAX_SIDE)
    path.write_bytes(_png(header=(MAX_SIDE + 1, 1, 8, 0, 0, 0, 0), idat=zlib.compress(raw + b"0")))
    with pytest.raises(FrameError, match=f"declares a {MAX_SIDE + 1} x 1 frame"):
        read_frame(path)


def _npy(header, body):
    import io

    stream = io.BytesIO()
    np.lib.format.write_array_header_1_0(stream, header)
    return stream.getvalue() + body


@pytest.mark.parametrize(
    ("header", "body", "match"),
    [
        ({"descr": "|u1", "fortran_order": False, "shape": (100_000, 100_000)}, bytes(10),
         r"has shape \(100000, 100000\); expected a 2-D frame of 1 to 8192"),
        ({"descr": "|u1", "fortran_order": False, "shape": (4, 5)}, bytes(10),
         r"has 10 bytes of data; its header's \(4, 5\) frame has 20"),
        ({"descr": "|u1", "fortran_order": False, "shape": (20,)}, bytes(20),
         r"has shape \(20,\); expected a 2-D frame"),
        ({"descr": "|O", "fortran_order": False, "shape": (2, 2)}, bytes(40), "dtype object"),
    ],
    ids=["huge", "short", "1-D", "object"],
)  # fmt: skip
def test_npy_header_is_checked_before_allocating(tmp_path, header, body, match):
    path = tmp_path / "f.npy"
    path.write_bytes(_npy(header, body))
    with pytest.raises(FrameError, match=match):
        read_frame(path)


def test_npy_fortran_order_and_garbage(tmp_path):
    path = tmp_path / "f.npy"
    np.save(path, np.asfortranarray(FRAME))
    np.testing.assert_array_equal(read_frame(path), FRAME)
    path.write_bytes(b"\x93NUMPY\x01\x00garbage")
    with pytest.raises(FrameError, match=r"is not a readable \.npy file"):
        read_frame(path)
