"""Radiance layers as multi-layer OpenEXR: one float32 channel per (source, band).

Channels are named ``"<source>.<band>"`` (``laser.850``, ``sun.808``): the band is the
wavelength in nm. Header attributes carry what reproduces the render (pose, camera model,
bands, spp, seed, versions), as strings, numbers or float arrays. ``read_layers`` checks
what it reads: a truncated or foreign file, a missing or oddly named channel, a wrong
pixel type or non-finite values are errors naming the file and the problem.
"""

import json
import os
import re
from pathlib import Path

import numpy as np
import OpenEXR

from avgsim.optics.camera import CameraModel
from avgsim.provenance import version
from avgsim.validation import (
    MAX_DATA_FILE_BYTES,
    check_input_file,
    check_integer,
    read_input_file,
)

__all__ = [
    "MAX_LAYER_SIDE",
    "LayerFileError",
    "camera_from_metadata",
    "read_layer_header",
    "read_layers",
    "render_metadata",
    "write_layers",
]

#: Integer header attributes are 32-bit.
INT32_MAX = 2**31 - 1

_NAME = re.compile(r"^[a-z][a-z0-9_]*\.[0-9]+(\.[0-9]+)?$")
_RESERVED = {
    "channels",
    "compression",
    "dataWindow",
    "displayWindow",
    "lineOrder",
    "pixelAspectRatio",
    "screenWindowCenter",
    "screenWindowWidth",
    "type",
}


_ARRAY = "array:"  # prefix of array-valued metadata stored as JSON text


class LayerFileError(ValueError):
    """A layer file that cannot be used as avgsim radiance layers."""


def _check_layers(func, layers):
    if not isinstance(layers, dict) or not layers:
        raise LayerFileError(f"{func}(): layers must be a non-empty dict of name -> 2-D array")
    shape = None
    out = {}
    for name, arr in layers.items():
        if not isinstance(name, str) or not _NAME.match(name):
            raise LayerFileError(
                f"{func}(): layer name {name!r} is not '<source>.<band nm>' (e.g. 'laser.850')"
            )
        a = np.asarray(arr)
        if a.ndim != 2:
            raise LayerFileError(f"{func}(): layer {name} has shape {a.shape}; expected 2-D")
        if shape is not None and a.shape != shape:
            raise LayerFileError(
                f"{func}(): layer {name} has shape {a.shape} but others have {shape}"
            )
        shape = a.shape
        a = a.astype(np.float32)
        if not np.isfinite(a).all():
            raise LayerFileError(f"{func}(): layer {name} contains NaN or infinite radiance")
        if (a < 0).any():
            raise LayerFileError(f"{func}(): layer {name} contains negative radiance")
        out[name] = a
    return out


def write_layers(path, layers, *, metadata=None):
    """Write radiance layers (W m^-2 sr^-1, float32) and metadata to an OpenEXR file.

    The file is written next to its destination and renamed into place, so an interrupted
    write never leaves a truncated file under the final name.

    Parameters
    ----------
    path : str or path-like
        The file to write.
    layers : dict of str -> (height, width) array_like
        Radiance per layer, W m^-2 sr^-1 (finite, >= 0, all of one shape), named
        ``"<source>.<band nm>"`` (``"laser.850"``); stored as float32 channels.
    metadata : dict, optional
        Header attributes (``render_metadata``): strings, numbers (integers within 32
        bits) or arrays (stored as JSON text, read back as float64 arrays); not the keys
        OpenEXR reserves.

    Raises
    ------
    LayerFileError
        For layers or metadata that cannot be written as described.
    """
    layers = _check_layers("write_layers", layers)
    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    for key, value in (metadata or {}).items():
        if key in _RESERVED:
            raise LayerFileError(f"write_layers(): metadata key {key!r} is reserved by OpenEXR")
        if isinstance(value, int) and not isinstance(value, bool) and abs(value) > INT32_MAX:
            raise LayerFileError(
                f"write_layers(): metadata {key} = {value} does not fit the header's 32-bit "
                f"integers; expected |{key}| <= {INT32_MAX} (or pass it as a string)"
            )
        if isinstance(value, str | int | float):
            header[key] = value
        else:  # arrays as JSON text: OpenEXR has attribute types for few vector shapes
            header[key] = _ARRAY + json.dumps(np.asarray(value, np.float64).tolist())
    path = Path(path)
    tmp = path.with_name(path.name + ".part")
    with OpenEXR.File(header, layers) as f:
        f.write(str(tmp))
    os.replace(tmp, path)


def read_layers(path):
    """Read layers written by :func:`write_layers`; returns (layers, metadata).

    Parameters
    ----------
    path : str or path-like
        An OpenEXR file of radiance layers.

    Returns
    -------
    layers : dict of str -> (height, width) float32 ndarray
        Radiance per layer, W m^-2 sr^-1, indexed ``[y, x]``.
    metadata : dict
        The header attributes other than OpenEXR's own; arrays as float64 ndarrays.

    Raises
    ------
    LayerFileError
        For a missing, foreign, damaged or truncated file, or channels that are not
        radiance layers (the module docstring).
    """
    path = _checked(path)
    header = _header(path)
    # the pixels' size from the header, before the file is opened to decode them
    _check_decoded_size(path, header, len(header.get("channels", [])))
    try:
        with OpenEXR.File(str(path)) as f:
            channels = {name: np.array(ch.pixels) for name, ch in f.channels().items()}
    except Exception as e:  # OpenEXR raises plain exceptions for damaged files
        raise LayerFileError(f"read_layers(): {path} is damaged or truncated: {e}") from None
    for name, arr in channels.items():
        if arr.dtype != np.float32:
            raise LayerFileError(
                f"read_layers(): {path} channel {name} holds {arr.dtype}; expected float32"
            )
    layers = _check_layers(f"read_layers({str(path)!r})", channels)
    return layers, _metadata(header, path)


#: The largest layer a file may hold, pixels a side (as a frame: ``frames.MAX_SIDE``).
MAX_LAYER_SIDE = 8192


def _check_decoded_size(path, header, n_layers):
    """Refuse a file whose pixels would decode past ``MAX_DATA_FILE_BYTES`` (a compressed
    file can be a thousand times smaller than its pixels) or a side past MAX_LAYER_SIDE."""
    try:
        (x0, y0), (x1, y1) = (np.asarray(v, np.int64) for v in header["dataWindow"])
        w, h = int(x1 - x0 + 1), int(y1 - y0 + 1)
    except (KeyError, TypeError, ValueError):
        raise LayerFileError(f"read_layers(): {path} has no valid data window") from None
    if not (1 <= w <= MAX_LAYER_SIDE and 1 <= h <= MAX_LAYER_SIDE):
        raise LayerFileError(
            f"read_layers(): {path} holds {w} x {h} pixel layers; expected at most "
            f"{MAX_LAYER_SIDE} a side"
        )
    decoded = 4 * w * h * max(n_layers, 1)
    if decoded > MAX_DATA_FILE_BYTES:
        raise LayerFileError(
            f"read_layers(): {path} would decode to {decoded} bytes ({n_layers} layers of "
            f"{w} x {h}); expected at most {MAX_DATA_FILE_BYTES}"
        )


def _checked(path):
    """``path`` as a Path once it is a regular file within the bound, of OpenEXR's magic."""
    path = Path(path)
    try:
        check_input_file(path, MAX_DATA_FILE_BYTES)
    except FileNotFoundError:
        raise LayerFileError(f"read_layers(): {path} does not exist") from None
    except (OSError, ValueError) as e:
        reason = getattr(e, "strerror", None) or e
        raise LayerFileError(f"read_layers(): cannot read {path}: {reason}") from None
    try:
        magic = read_input_file(path, MAX_DATA_FILE_BYTES, head=4)
    except (OSError, ValueError) as e:
        reason = getattr(e, "strerror", None) or e
        raise LayerFileError(f"read_layers(): cannot read {path}: {reason}") from None
    if magic != b"\x76\x2f\x31\x01":
        raise LayerFileError(f"read_layers(): {path} is not an OpenEXR file (bad magic number)")
    return path


def _metadata(header, path):
    """The header attributes other than OpenEXR's own; arrays as float64 ndarrays."""
    metadata = {}
    for k, v in header.items():
        if k in _RESERVED:
            continue
        if isinstance(v, str) and v.startswith(_ARRAY):
            try:
                v = np.asarray(json.loads(v[len(_ARRAY) :]), np.float64)
            except (ValueError, TypeError, RecursionError):
                raise LayerFileError(
                    f"read_layers(): {path} header attribute {k} is not an array of numbers"
                ) from None
        metadata[k] = v
    return metadata


def read_layer_header(path):
    """The layer names and header of a layer file, without its pixels.

    Parameters
    ----------
    path : str or path-like
        An OpenEXR file of radiance layers (``write_layers``).

    Returns
    -------
    names : list of str
        Its layers' names.
    metadata : dict
        The header attributes, as ``read_layers`` returns them.

    Raises
    ------
    LayerFileError
        As ``read_layers`` for the file and its header.
    """
    path = _checked(path)
    header = _header(path)
    names = [c.name for c in header.get("channels", [])]
    return names, _metadata(header, path)


def _header(path):
    """A checked layer file's header, its pixels left undecoded."""
    try:
        with OpenEXR.File(str(path), header_only=True) as f:
            return dict(f.header())
    except Exception as e:  # OpenEXR raises plain exceptions for damaged files
        raise LayerFileError(f"read_layers(): {path} is damaged or truncated: {e}") from None


def camera_from_metadata(metadata, where="camera_from_metadata()"):
    """The CameraModel a layer file was rendered with, from its header (``render_metadata``).

    Parameters
    ----------
    metadata : dict
        The header, as ``read_layers`` returns it.
    where : str
        What the error messages name as the caller.

    Returns
    -------
    CameraModel
        Pixel pitch, focus distance and transmittance default to the class's where an
        older header lacks them.

    Raises
    ------
    LayerFileError
        For a header without the camera's attributes.
    """

    need = ("lensmodel", "intrinsics", "imagersize", "R_camera_sensor", "f_number")
    missing = [k for k in need if k not in metadata]
    if missing:
        raise LayerFileError(
            f"{where}: the layer file's header lacks {', '.join(missing)}; expected the "
            "attributes render_metadata() writes"
        )
    m = metadata
    try:
        tau = None  # files written before the header carried it: the camera's default
        if "transmittance_bands_nm" in m and "transmittance" in m:
            bands = np.atleast_1d(np.asarray(m["transmittance_bands_nm"], float))
            values = np.atleast_1d(np.asarray(m["transmittance"], float))
            if bands.shape != values.shape:
                raise LayerFileError(
                    f"{where}: the header's transmittance has {values.size} values for "
                    f"{bands.size} bands"
                )
            tau = {float(b): float(v) for b, v in zip(bands, values, strict=True)}
        return CameraModel(
            m["lensmodel"],
            np.asarray(m["intrinsics"], float),
            imagersize=tuple(int(v) for v in np.asarray(m["imagersize"])),
            R_camera_sensor=np.asarray(m["R_camera_sensor"], float).reshape(3, 3),
            pixel_pitch=float(m.get("pixel_pitch", 5.5e-6)),
            f_number=float(m["f_number"]),
            focus_distance=float(m.get("focus_distance", 30.0)),
            **({} if tau is None else {"transmittance": tau}),
        )
    except (ValueError, TypeError, OverflowError) as e:  # a value the camera cannot take
        if isinstance(e, LayerFileError):
            raise
        raise LayerFileError(f"{where}: the header's camera is not one: {e}") from None


def render_metadata(*, camera, R_world_sensor, t_world_sensor, spp, seed, variant=None):
    """The header attributes that make a layer file reproducible.

    The sensor pose, the camera model (lens model, intrinsics, imager size, pupil, focus,
    axes, transmittance per band), the sampling and the software versions.

    Parameters
    ----------
    camera : CameraModel
        The camera the layers were rendered with.
    R_world_sensor, t_world_sensor : (3, 3), (3,) array_like
        The sensor's pose in the scene: p_world = R p_sensor + t (t in metres).
    spp : int
        Rays per pixel, 1 to ``INT32_MAX``.
    seed : int
        Render seed, 0 to ``INT32_MAX`` (the header holds 32-bit integers).
    variant : str or None
        The Mitsuba variant (``use_variant``); None: ``"unknown"``.

    Returns
    -------
    dict
        Attribute name -> string, number or float64 ndarray (matrices flattened row by
        row), for ``write_layers``'s ``metadata``.
    """

    # the header holds 32-bit integers: a larger value would wrap, and the file would name
    # another seed than the one it was rendered with
    spp = check_integer("render_metadata", "spp", spp, low=1, high=INT32_MAX)
    seed = check_integer("render_metadata", "seed", seed, low=0, high=INT32_MAX)
    return {
        "R_world_sensor": np.asarray(R_world_sensor, float).ravel(),
        "t_world_sensor": np.asarray(t_world_sensor, float),
        "lensmodel": camera.lensmodel,
        "intrinsics": np.asarray(camera.intrinsics, float),
        "imagersize": np.asarray(camera.imagersize, float),
        "R_camera_sensor": camera.R_camera_sensor.ravel(),
        "f_number": float(camera.f_number),
        "focus_distance": float(camera.focus_distance),
        "pixel_pitch": float(camera.pixel_pitch),
        "transmittance_bands_nm": np.asarray(sorted(camera.transmittance), float),
        "transmittance": np.asarray(
            [camera.transmittance[b] for b in sorted(camera.transmittance)], float
        ),
        "spp": spp,
        "seed": seed,
        "variant": variant or "unknown",
        "avgsim_version": version("avgsim"),
        "mitsuba_version": version("mitsuba"),
        "drjit_version": version("drjit"),
    }
