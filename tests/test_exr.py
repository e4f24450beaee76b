"""Radiance layers in OpenEXR: round trip, metadata, and clear refusals."""

import numpy as np
import pytest

from avgsim.render import LayerFileError, read_layers, write_layers
from helpers import assert_refused


def layers(rng):
    return {
        "laser.850": rng.random((6, 9)).astype(np.float32),
        "laser.808": rng.random((6, 9)).astype(np.float32) * 0.01,
        "sun.850": rng.random((6, 9)).astype(np.float32),
    }


def test_round_trip_with_metadata(tmp_path, rng):
    lay = layers(rng)
    meta = {"spp": 64, "seed": 7, "variant": "llvm_ad_mono", "t_sensor": [1.0, 2.0, 30.0]}
    write_layers(tmp_path / "a.exr", lay, metadata=meta)
    back, m = read_layers(tmp_path / "a.exr")
    assert back.keys() == lay.keys()
    for k in lay:
        np.testing.assert_array_equal(back[k], lay[k])
    assert m["spp"] == 64 and m["variant"] == "llvm_ad_mono"
    np.testing.assert_array_equal(m["t_sensor"], [1.0, 2.0, 30.0])
    assert not (tmp_path / "a.exr.part").exists()


def test_truncated_and_foreign_files_are_refused(tmp_path, rng):
    write_layers(tmp_path / "a.exr", layers(rng))
    data = (tmp_path / "a.exr").read_bytes()
    assert_refused(
        read_layers,
        LayerFileError,
        [
            (tmp_path / "t.exr", data[: len(data) // 2], "damaged or truncated"),
            (tmp_path / "f.exr", b"P5\n2 2\n255\n\x00\x01\x02\x03", "not an OpenEXR file"),
            (tmp_path / "missing.exr", None, "does not exist"),
        ],
    )


@pytest.mark.parametrize(
    ("bad", "match"),
    [
        ({"laser": np.zeros((2, 2))}, "is not '<source>.<band nm>'"),
        ({"laser.850": np.zeros(4)}, "expected 2-D"),
        ({"laser.850": np.zeros((2, 2)), "sun.850": np.zeros((3, 2))}, "but others have"),
        ({"laser.850": np.full((2, 2), np.nan)}, "NaN or infinite"),
        ({"laser.850": -np.ones((2, 2))}, "negative radiance"),
        ({}, "non-empty dict"),
    ],
)
def test_bad_layers_are_refused_and_nothing_is_written(tmp_path, bad, match):
    with pytest.raises(LayerFileError, match=match):
        write_layers(tmp_path / "x.exr", bad)
    assert not list(tmp_path.iterdir())


@pytest.mark.parametrize("seed", [2**31, 2**40, -(2**31) - 1])
def test_integers_beyond_the_header_int32_are_refused_not_wrapped(tmp_path, rng, seed):
    from avgsim.render.exr import INT32_MAX

    assert abs(seed) > INT32_MAX
    with pytest.raises(LayerFileError, match="32-bit"):
        write_layers(tmp_path / "a.exr", layers(rng), metadata={"seed": seed})
    assert not list(tmp_path.iterdir())
    write_layers(tmp_path / "a.exr", layers(rng), metadata={"seed": INT32_MAX})
    assert read_layers(tmp_path / "a.exr")[1]["seed"] == INT32_MAX


@pytest.mark.parametrize("field, value", [("seed", 2**31), ("seed", -1), ("spp", 0), ("seed", 1.5)])
def test_render_metadata_refuses_what_the_header_cannot_hold(field, value):
    from avgsim.optics.camera import CameraModel
    from avgsim.render.exr import render_metadata

    kwargs = {"spp": 4, "seed": 1, field: value}
    with pytest.raises((ValueError, TypeError), match=f"render_metadata\\(\\): {field}"):
        render_metadata(
            camera=CameraModel.pinhole(2000.0, cx=511.5, cy=511.5, imagersize=(1024, 1024)),
            R_world_sensor=np.eye(3),
            t_world_sensor=np.zeros(3),
            **kwargs,
        )
