"""Frame sources: what the flight sensor sees, made for each of its requests.

A frame source is called as ``source(request, pose)`` with the sensor's ``ImagingRequest``
and the truth of that exposure, ``pose = (R_sensor_target, t_sensor)``, and returns the
8-bit foreground/background pair; the caller (``sim.host.fly``, the service) owns the
truth. ``RenderedFrameSource`` renders the linear layers (laser and sun at both bands) for
the request's ROIs only in Track and for the full frame otherwise, samples the reflector
spots adaptively, and composes them with the commanded laser powers and exposure
(``ImagerModel``; docs/approach.md). ``RecordedLayers`` replays layer files (the pose is
theirs, not the caller's). ``pipeline.synthetic.SpotFrameSource`` draws spots instead.
"""

import time
from pathlib import Path

import numpy as np

from avgsim.optics.camera import FILTER_BANDWIDTH_NM
from avgsim.optics.imager import ImagerModel, layer_set_problems
from avgsim.pipeline.attitude import invert_pose
from avgsim.render.exr import (
    LayerFileError,
    camera_from_metadata,
    read_layer_header,
    read_layers,
    render_metadata,
    write_layers,
)
from avgsim.render.layers import SPOT_BATCH_SPP, SPOT_REL_ERROR, SPP, LayerScenes, render_layers
from avgsim.sim.description import iload_camera
from avgsim.sim.truth import spot_boxes

__all__ = ["RecordedLayers", "RenderedFrameSource"]


class _Composed:
    """What a source that composes layers into pairs keeps of its last pair (its imager,
    camera and mean electrons), so that windows of it can be read out again."""

    _pair = None  # (imager, camera, (e_fg, e_bg, exposure_s, seed)) of the last pair

    def noise_draws(self, box, draws):
        """More read-outs of a window of the last pair, with independent frame noise.

        The same mean electrons as the last pair, read out again
        (``ImagerModel.read_out_window``); seeded by the request and the window.

        Parameters
        ----------
        box : (x0, y0, x1, y1) int
            The window, inclusive pixel indices, imager frame.
        draws : int
            Read-outs to make.

        Returns
        -------
        fg, bg : (draws, h, w) uint8 ndarray
            The foreground and background read-outs of the window, DN, each indexed
            ``[y - y0, x - x0]``.

        Raises
        ------
        RuntimeError
            Before the source has made a pair.
        """
        if self._pair is None:
            raise RuntimeError("noise_draws(): the source has not made a pair yet")
        imager, camera, (e_fg, e_bg, exposure, seed) = self._pair
        x0, y0, x1, y1 = (int(v) for v in box)
        win = (slice(y0, y1 + 1), slice(x0, x1 + 1))
        out = []
        for k, (e, band) in enumerate(((e_fg, 850.0), (e_bg, 808.0))):
            seeds = [[seed, 2 + k, x0, y0, j] for j in range(int(draws))]
            out.append(
                imager.read_out_window(
                    e[win],
                    exposure,
                    seeds,
                    box,
                    wavelength_nm=band,
                    f_number=camera.f_number,
                    pixel_pitch=camera.pixel_pitch,
                )
            )
        return out[0], out[1]


class RenderedFrameSource(_Composed):
    """Frame pairs rendered for the flight sensor's requests.

    Parameters
    ----------
    geometry : callable
        ``geometry(band_nm) -> list of MeshSpec`` in the target frame (``iload_geometry``).
    iload : avgsim.pipeline.Iload
        Its Target Matrices place the reflector spots; its size is the frame's.
    camera : avgsim.optics.camera.CameraModel, optional
        Default: the pinhole of the ILOAD's imager (focal length and centre).
    imager : avgsim.optics.imager.ImagerModel, optional
        Default: one of the ILOAD's frame size.
    sun_direction : (3,) array_like, optional
        Where sunlight travels, target frame; None: no sun.
    lasers : Laser or dict of float -> Laser, optional
        The illuminators (``render_layers``): one for both bands or one per band, as
        ``SensorDescription.lasers``; default ``scenes.Laser()``.
    sun_bandwidth_nm : float
        The camera's band-pass per band, nm (how much sunlight it admits).
    spp : int
        Rays per pixel away from the reflector spots.
    spot_rel_error : float
        Render noise of each spot total (relative standard error) the adaptive sampling stops at.
    spot_batch_spp : int
        Rays per pixel per adaptive batch (at least four batches are rendered).
    seed : int
        Render and frame-noise seed; each request's time picks its own streams, so a rerun
        gives the same frames.
    keep_layers : bool
        Keep the last request's layers in ``self.layers`` (for EXR output).
    truth : SensorDescription, optional
        Where the reflectors really are (``reflector_images``), for the adaptive sampling's
        boxes; default: where the ILOAD believes they are.
    roi_noise_only : bool
        When the request has ROIs (Track), compose and read out the frames inside them
        only (``ImagerModel.read_pair_windows``: the same statistics, the frame elsewhere
        at the dark level): the flight sensor reads nothing else there, and the full
        frames' composition is ~30 ms of a request (``avgsim serve``).
    """

    def __init__(
        self,
        geometry,
        iload,
        *,
        camera=None,
        imager=None,
        sun_direction=None,
        lasers=None,
        sun_bandwidth_nm=FILTER_BANDWIDTH_NM,
        spp=SPP,
        spot_rel_error=SPOT_REL_ERROR,
        spot_batch_spp=SPOT_BATCH_SPP,
        seed=0,
        keep_layers=False,
        truth=None,
        roi_noise_only=False,
    ):

        self.geometry, self.iload = geometry, iload
        self.camera = iload_camera(iload) if camera is None else camera
        self.imager = imager or ImagerModel(rows=iload.rows, cols=iload.cols)
        self.sun_direction = sun_direction
        self.lasers = lasers
        self.sun_bandwidth_nm = float(sun_bandwidth_nm)
        self.spp, self.spot_rel_error, self.seed = int(spp), float(spot_rel_error), int(seed)
        self.spot_batch_spp = int(spot_batch_spp)
        self.keep_layers = keep_layers
        self.roi_noise_only = bool(roi_noise_only)
        self.truth = iload if truth is None else truth
        self.layers = None
        self.spot_noise = {}  # the last request's render noise of the spots (render_layers)
        self.timing = {"render_s": 0.0, "compose_s": 0.0}
        self._scenes = None  # render.layers.LayerScenes, built on the first request

    def centroid_render_sigma(self, x, y, band=850.0):
        """The render noise of the spot centroids at image points in the last request.

        Read from the box of ``render_layers``'s adaptive sampling holding each point (the
        one centred nearest, if several) in the ``band`` laser layer: the noise of the
        spot in it nearest the point (``SpotRender.centroid_se``).

        Parameters
        ----------
        x, y : float or (m,) float array_like
            The image points, pixels, imager frame.
        band : float
            The laser layer's wavelength, nm (default the foreground's).

        Returns
        -------
        (m,) float ndarray
            The centroid's render noise, pixels per axis (RMS of x and y); 0 where no
            adaptive box holds the point.
        """
        x, y = np.atleast_1d(np.asarray(x, float)), np.atleast_1d(np.asarray(y, float))
        out = np.zeros(x.shape)
        entries = self.spot_noise.get(f"laser.{band:g}", [])
        for k, (xi, yi) in enumerate(zip(x, y, strict=True)):
            best = None
            for (x0, y0, x1, y1), rows in entries:
                if x0 <= xi <= x1 and y0 <= yi <= y1 and len(rows):
                    d = np.hypot(0.5 * (x0 + x1) - xi, 0.5 * (y0 + y1) - yi)
                    if best is None or d < best[0]:
                        best = (d, rows)
            if best is not None:
                rows = best[1]
                se = rows[np.argmin(np.hypot(rows[:, 0] - xi, rows[:, 1] - yi)), 2:]
                if np.all(np.isfinite(se)):
                    out[k] = float(np.sqrt(0.5 * (se[0] ** 2 + se[1] ** 2)))
        return out

    def write_layers(self, path, pose, *, variant=None):
        """Write the last request's layers (``keep_layers``) to an EXR file.

        Parameters
        ----------
        path : path-like
        pose : tuple of ndarray
            ``(R_sensor_target, t_sensor)`` the layers were rendered at; the header
            carries it as the sensor's pose in the target-centred world, with the camera,
            the sampling and the seed (``render.exr.render_metadata``).
        variant : str, optional
            The Mitsuba variant, for the header.
        """
        R_world_sensor, t_world_sensor = invert_pose(*pose)  # the target at the world origin
        meta = render_metadata(
            camera=self.camera,
            R_world_sensor=R_world_sensor,
            t_world_sensor=t_world_sensor,
            spp=self.spp,
            seed=self.seed,
            variant=variant,
        )
        write_layers(path, self.layers, metadata=meta)

    def __call__(self, request, pose):
        """The commanded frame pair of ``request`` rendered at ``pose``.

        Parameters
        ----------
        request : ImagingRequest
            Laser powers (W), exposure (s), threshold (DN), ROIs and the exposure's time
            (s), which picks the request's render and noise streams.
        pose : tuple of ndarray
            ``(R_sensor_target (3, 3), t_sensor (3,) m)`` at the exposure.

        Returns
        -------
        fg, bg : (rows, cols) uint8 ndarray
        """

        R_sensor_target, t_sensor = pose
        R_world_sensor, t_world_sensor = invert_pose(
            R_sensor_target, t_sensor
        )  # the target at the world origin
        # one stream per request: the simulated time in microseconds, mixed with the seed
        stream = self.seed * 1_000_003 + round(request.time * 1e6)
        t0 = time.perf_counter()
        noise = {}
        if self._scenes is None:  # one scene per band and source, moved with the sensor
            self._scenes = LayerScenes(
                self.geometry,
                lasers=self.lasers,
                sun_direction=self.sun_direction,
                sun_bandwidth_nm=self.sun_bandwidth_nm,
            )
        layers = render_layers(
            self.geometry,
            self.camera,
            R_world_sensor=R_world_sensor,
            t_world_sensor=t_world_sensor,
            lasers=self.lasers,
            sun_direction=self.sun_direction,
            sun_bandwidth_nm=self.sun_bandwidth_nm,
            spp=self.spp,
            seed=stream % (2**31),
            rois=request.rois,
            spots=spot_boxes(self.truth, R_sensor_target, t_sensor, request.rois),
            spot_rel_error=self.spot_rel_error,
            spot_batch_spp=self.spot_batch_spp,
            spot_noise=noise,
            scenes=self._scenes,
        )
        self.spot_noise = noise
        t1 = time.perf_counter()
        windows = request.rois if self.roi_noise_only else None
        fg, bg, means = _compose(
            self.imager, layers, self.camera, request, stream % (2**31), windows
        )
        self._pair = (self.imager, self.camera, means)
        self.timing["render_s"] += t1 - t0
        self.timing["compose_s"] += time.perf_counter() - t1
        self.layers = layers if self.keep_layers else None
        return fg, bg


class RecordedLayers(_Composed):
    """A frame source that replays recorded layer files (EXR, ``render.exr.write_layers``)
    in order, composing each with the settings the sensor commands for that cycle.

    Each file's header gives the camera it was rendered with (``camera_from_metadata``).
    Calling it after the last file raises StopIteration.

    Parameters
    ----------
    paths : sequence of str or Path, or a folder
        The layer files, or a folder (its ``*.exr`` files sorted by name).
    imager : avgsim.optics.imager.ImagerModel, optional
        Default: one of each file's camera's size.
    seed : int
        Frame noise seed; cycle k draws its own stream.

    Raises
    ------
    LayerFileError
        For a folder that holds no ``.exr`` file.
    """

    def __init__(self, paths, *, imager=None, seed=0):

        if isinstance(paths, str | Path):
            folder = Path(paths)
            paths = sorted(folder.glob("*.exr"))
            if not paths:
                raise LayerFileError(f"RecordedLayers(): {folder} holds no .exr files")
        self.paths = [Path(p) for p in paths]
        self.imager, self.seed = imager, int(seed)
        self._next = 0

    def __len__(self):
        return len(self.paths)

    def check(self):
        """Check every file before any is composed, from its header alone: a layer file
        that is not one, a camera it does not record, or layers that do not compose into
        a pair (``layer_set_problems``: both lasers' layers, each band one the camera
        transmits).

        Raises
        ------
        LayerFileError
            Naming the first file with a problem and every problem of it.
        """
        for path in self.paths:
            names, meta = read_layer_header(path)
            self._check_set(path, names, meta)

    def _check_set(self, path, names, meta):
        camera = camera_from_metadata(meta, where=f"RecordedLayers(): {path}")
        problems = layer_set_problems(names, camera)
        if problems:
            raise LayerFileError(
                f"RecordedLayers(): {path} cannot be composed into a frame pair: "
                + "; ".join(problems)
            )
        return camera

    def __call__(self, request, pose=None):
        """The next recorded file's layers composed at ``request``'s settings.

        Parameters
        ----------
        request : ImagingRequest
        pose : optional
            Ignored: the file's layers were rendered at its own pose.

        Returns
        -------
        fg, bg : (rows, cols) uint8 ndarray
        """

        if self._next >= len(self.paths):
            raise StopIteration("RecordedLayers: no more recorded layer files")
        path = self.paths[self._next]
        layers, meta = read_layers(path)
        camera = self._check_set(path, layers, meta)
        w, h = camera.imagersize
        imager = self.imager or ImagerModel(rows=h, cols=w)
        if (imager.cols, imager.rows) != (w, h):
            raise LayerFileError(
                f"RecordedLayers(): {path} was rendered at {w}x{h}; the imager is "
                f"{imager.cols}x{imager.rows} (the sensor description's camera)"
            )
        seed = (self.seed * 1_000_003 + self._next) % (2**31)
        fg, bg, means = _compose(imager, layers, camera, request, seed)
        self._pair = (imager, camera, means)
        self._next += 1
        return fg, bg


def _compose(imager, layers, camera, request, seed, windows=None):
    """The commanded pair of a request from its layers: ``(fg, bg, means)``, ``means`` what
    ``noise_draws`` needs to read its windows out again; read out inside ``windows`` only
    if given (``ImagerModel.read_pair_windows``)."""
    kw = dict(fg_power_w=request.fg_power_w, bg_power_w=request.bg_power_w)
    if windows is not None:
        fg, bg, means = imager.read_pair_windows(
            layers, camera, windows, exposure_s=request.exposure_s, seed=seed, **kw
        )
        return fg, bg, (*means, float(request.exposure_s), int(seed))
    means = imager.pair_electrons(layers, camera, exposure_s=request.exposure_s, **kw)
    fg, bg = imager.read_pair(means, camera, exposure_s=request.exposure_s, seed=seed)
    return fg, bg, (*means, float(request.exposure_s), int(seed))
