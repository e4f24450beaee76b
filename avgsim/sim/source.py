"""The rendered frame source: what the flight sensor sees, rendered for each request.

``RenderedFrameSource(geometry, iload, pose)`` is called with the sensor's
``ImagingRequest`` and returns the 8-bit foreground/background pair for the pose at the
request's time: the linear layers (laser and sun at both bands) are rendered for the
request's ROIs only in Track and for the full frame otherwise, the reflector spots are
sampled adaptively, and ``ImagerModel.frame_pair`` composes them with the commanded
laser powers and exposure (docs/approach.md).
"""

import time
from pathlib import Path

import numpy as np

from avgsim.optics.imager import ImagerModel
from avgsim.pipeline.attitude import invert_pose
from avgsim.render.exr import LayerFileError, camera_from_metadata, read_layers
from avgsim.render.layers import SPOT_BATCH_SPP, SPOT_REL_ERROR, SPP, LayerScenes, render_layers
from avgsim.scenes.cornercube import LASER_DIVERGENCE_RAD, LASER_OFFSET_M, LASER_RADIUS_M
from avgsim.sim.description import iload_camera
from avgsim.sim.truth import spot_boxes

__all__ = ["RecordedLayers", "RenderedFrameSource"]


class RenderedFrameSource:
    """Frame pairs rendered for the flight sensor's requests.

    Parameters
    ----------
    geometry : callable
        ``geometry(band_nm) -> list of MeshSpec`` in the target frame (``iload_geometry``).
    iload : avgsim.pipeline.Iload
        Its Target Matrices place the reflector spots; its size is the frame's.
    pose : callable
        ``pose(time) -> (R_sensor_target, t_sensor)`` (an ``avgsim.calibration.Trajectory``).
    camera : avgsim.optics.camera.CameraModel, optional
        Default: the pinhole of the ILOAD's imager (focal length and centre).
    imager : avgsim.optics.imager.ImagerModel, optional
    sun_direction : (3,), optional
        Where sunlight travels, target frame; None: no sun.
    laser_offset, laser_radius, laser_divergence
        The lasers (``render_layers``; per band as ``SensorDescription.laser_settings``).
    sun_bandwidth_nm : float
        The camera's band-pass per band (how much sunlight it admits).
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
        pose,
        *,
        camera=None,
        imager=None,
        sun_direction=None,
        laser_offset=LASER_OFFSET_M,
        laser_radius=LASER_RADIUS_M,
        laser_divergence=LASER_DIVERGENCE_RAD,
        sun_bandwidth_nm=10.0,
        spp=SPP,
        spot_rel_error=SPOT_REL_ERROR,
        spot_batch_spp=SPOT_BATCH_SPP,
        seed=0,
        keep_layers=False,
        truth=None,
        roi_noise_only=False,
    ):

        self.geometry, self.iload, self.pose = geometry, iload, pose
        self.camera = iload_camera(iload) if camera is None else camera
        self.imager = imager or ImagerModel(rows=iload.rows, cols=iload.cols)
        self.sun_direction = sun_direction
        self.lasers = {
            "laser_offset": laser_offset,
            "laser_radius": laser_radius,
            "laser_divergence": laser_divergence,
        }
        self.sun_bandwidth_nm = float(sun_bandwidth_nm)
        self.spp, self.spot_rel_error, self.seed = int(spp), float(spot_rel_error), int(seed)
        self.spot_batch_spp = int(spot_batch_spp)
        self.keep_layers = keep_layers
        self.roi_noise_only = bool(roi_noise_only)
        self.truth = iload if truth is None else truth
        self.layers = None
        self.spot_noise = {}  # the last request's render noise of the spots (render_layers)
        self._means = None  # the last pair's mean electrons, exposures and seed
        self.timing = {"render_s": 0.0, "compose_s": 0.0}
        self._scenes = None  # render.layers.LayerScenes, built on the first request

    def noise_draws(self, box, draws):
        """``draws`` more read-outs of the window ``box`` (x0, y0, x1, y1) of the last pair:
        the same mean electrons, independent frame noise (``ImagerModel.read_out_window``),
        as (fg, bg) stacks; seeded by the request and the window."""
        return _noise_draws(self.imager, self.camera, self._means, box, draws)

    def centroid_render_sigma(self, x, y, band=850.0):
        """The render noise of the spot centroids at image points ``(x, y)`` in the last
        request's ``band`` laser layer (the foreground's), pixels per axis (RMS of x and
        y): the box of ``render_layers``'s adaptive sampling holding the point (the one
        centred nearest, if several); 0 where none does (no adaptive box there)."""
        x, y = np.atleast_1d(np.asarray(x, float)), np.atleast_1d(np.asarray(y, float))
        out = np.zeros(x.shape)
        entries = self.spot_noise.get(f"laser.{band:g}", [])
        for k, (xi, yi) in enumerate(zip(x, y, strict=True)):
            best = None
            for (x0, y0, x1, y1), se in entries:
                if x0 <= xi <= x1 and y0 <= yi <= y1:
                    d = np.hypot(0.5 * (x0 + x1) - xi, 0.5 * (y0 + y1) - yi)
                    if best is None or d < best[0]:
                        best = (d, se)
            if best is not None and np.all(np.isfinite(best[1])):
                out[k] = float(np.sqrt(0.5 * (best[1][0] ** 2 + best[1][1] ** 2)))
        return out

    def spot_boxes(self, R_sensor_target, t_sensor, rois=None, roles=("srt", "lrt")):
        """``spot_boxes`` of this source's truth at the pose."""
        return spot_boxes(self.truth, R_sensor_target, t_sensor, rois, roles)

    def __call__(self, request):

        R_sensor_target, t_sensor = self.pose(request.time)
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
                **self.lasers,
                sun_direction=self.sun_direction,
                sun_bandwidth_nm=self.sun_bandwidth_nm,
            )
        layers = render_layers(
            self.geometry,
            self.camera,
            R_world_sensor=R_world_sensor,
            t_world_sensor=t_world_sensor,
            **self.lasers,
            sun_direction=self.sun_direction,
            sun_bandwidth_nm=self.sun_bandwidth_nm,
            spp=self.spp,
            seed=stream % (2**31),
            rois=request.rois,
            spots=self.spot_boxes(R_sensor_target, t_sensor, request.rois),
            spot_rel_error=self.spot_rel_error,
            spot_batch_spp=self.spot_batch_spp,
            spot_noise=noise,
            scenes=self._scenes,
        )
        self.spot_noise = noise
        t1 = time.perf_counter()
        windows = request.rois if self.roi_noise_only else None
        fg, bg, self._means = _compose(
            self.imager, layers, self.camera, request, stream % (2**31), windows
        )
        self.timing["render_s"] += t1 - t0
        self.timing["compose_s"] += time.perf_counter() - t1
        self.layers = layers if self.keep_layers else None
        return fg, bg


class RecordedLayers:
    """A frame source that replays recorded layer files (EXR, ``render.exr.write_layers``)
    in order, composing each with the settings the sensor commands for that cycle.

    Parameters
    ----------
    paths : sequence of paths, or a folder (its ``*.exr`` files sorted by name)
    imager : avgsim.optics.imager.ImagerModel, optional
    seed : int
        Frame noise seed; cycle k draws its own stream.

    Each file's header gives the camera it was rendered with (``camera_from_metadata``).
    Raises StopIteration after the last file.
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
        self._imager = self._camera = self._means = None

    def __len__(self):
        return len(self.paths)

    def noise_draws(self, box, draws):
        """``draws`` more read-outs of the window ``box`` of the last pair (as
        ``RenderedFrameSource.noise_draws``)."""
        return _noise_draws(self._imager, self._camera, self._means, box, draws)

    def __call__(self, request):

        if self._next >= len(self.paths):
            raise StopIteration("RecordedLayers: no more recorded layer files")
        path = self.paths[self._next]
        layers, meta = read_layers(path)
        camera = camera_from_metadata(meta, where=f"RecordedLayers(): {path}")
        w, h = camera.imagersize
        imager = self.imager or ImagerModel(rows=h, cols=w)
        if (imager.cols, imager.rows) != (w, h):
            raise LayerFileError(
                f"RecordedLayers(): {path} was rendered at {w}x{h}; the imager is "
                f"{imager.cols}x{imager.rows} (the sensor description's camera)"
            )
        seed = (self.seed * 1_000_003 + self._next) % (2**31)
        fg, bg, self._means = _compose(imager, layers, camera, request, seed)
        self._imager, self._camera = imager, camera
        self._next += 1
        return fg, bg


def _compose(imager, layers, camera, request, seed, windows=None):
    """The commanded pair of a request from its layers: ``(fg, bg, means)``, ``means`` what
    ``_noise_draws`` needs to read its windows out again; read out inside ``windows`` only
    if given (``ImagerModel.read_pair_windows``)."""
    kw = dict(fg_power=request.fg_power, bg_power=request.bg_power)
    if windows is not None:
        fg, bg, means = imager.read_pair_windows(
            layers, camera, windows, fg_exposure=request.exposure, seed=seed, **kw
        )
        return fg, bg, (*means, float(request.exposure), int(seed))
    means = imager.pair_electrons(layers, camera, fg_exposure=request.exposure, **kw)
    fg, bg = imager.read_pair(means, camera, fg_exposure=request.exposure, seed=seed)
    return fg, bg, (*means, float(request.exposure), int(seed))


def _noise_draws(imager, camera, means, box, draws):
    if means is None:
        raise RuntimeError("noise_draws(): the source has not made a pair yet")
    e_fg, e_bg, exposure, seed = means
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
