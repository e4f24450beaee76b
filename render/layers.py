"""Linear radiance layers: one render per (source, band), composed later by the imager.

Radiance is linear in each source, so the laser is rendered at 1 W alone and the sun alone,
at each band; ``ImagerModel.frame_pair`` then composes any laser power and exposure without
rendering again (docs/render.md).
"""

import numpy as np

from avgsim.optics.camera import FILTER_BANDWIDTH_NM
from avgsim.render.adaptive import render_spots
from avgsim.render.build import scene_from_specs
from avgsim.render.quality import SPOT_BATCH_SPP, SPOT_REL_ERROR, SPP
from avgsim.render.retrolobe import aim_scene
from avgsim.render.trace import _mi, render_image
from avgsim.scenes.cornercube import Laser, disc_emitter, laser_radiance
from avgsim.scenes.spacecraft import sun_emitter

__all__ = ["SPOT_BATCH_SPP", "SPOT_REL_ERROR", "SPP", "LayerScenes", "render_layers"]


def render_layers(
    geometry,
    camera,
    *,
    R_world_sensor,
    t_world_sensor,
    bands=(850.0, 808.0),
    lasers=None,
    sun_direction=None,
    sun_bandwidth_nm=FILTER_BANDWIDTH_NM,
    spp=SPP,
    seed=0,
    rois=None,
    max_depth=8,
    spots=None,
    spot_rel_error=SPOT_REL_ERROR,
    spot_batch_spp=SPOT_BATCH_SPP,
    spot_noise=None,
    scenes=None,
):
    """Render the layer set ``{"laser.<band>", "sun.<band>"}`` of a scene.

    Parameters
    ----------
    geometry : callable
        ``geometry(band_nm) -> list of MeshSpec`` (targets and spacecraft at that band).
    camera : CameraModel
        The camera the rays are made with (imager size, lens model, pupil, focus, and its
        diffraction at each band: ``CameraModel.blur_sigma_px``).
    R_world_sensor, t_world_sensor : (3, 3), (3,) array_like
        The sensor's pose in the world (the world is centred on the target):
        p_world = R p_sensor + t, t in metres.
    bands : sequence of float
        Band wavelengths, nanometres; the layer names carry them as ``f"{band:g}"``.
    lasers : Laser or dict of float -> Laser, optional
        The illuminator (``scenes.Laser``: its disc beside the lens, its divergence), one
        for every band or one per band (``{band: Laser}``, as ``SensorDescription.lasers``);
        each is drawn at 1 W. Default ``Laser()``.
    sun_direction : (3,) array_like, optional
        Direction the sunlight travels, world frame; None renders no sun layers.
    sun_bandwidth_nm : float
        The sensor's optical bandwidth per band, which sets how much sunlight it admits.
    spp : int
        Rays per pixel away from the spots.
    seed : int
        Render seed; the same seed gives the same layers.
    rois : sequence of (x_min, y_min, x_max, y_max), optional
        Only the pixels of these rectangles (inclusive) are traced (``render_image``); the
        others are 0. None: every pixel.
    max_depth : int
        Longest path of the path tracer, in interactions.
    spots : list of (x_min, y_min, x_max, y_max), optional
        Pixel boxes around the reflectors' projections. In the laser layers they are
        rendered adaptively (``render_spots``, in shared batches) until each spot total's
        standard error is below ``spot_rel_error``, ``spot_batch_spp`` rays per pixel per
        batch (the bands after the first with the first band's batches and seeds: common
        random numbers); elsewhere ``spp`` rays per pixel are used.
    spot_rel_error : float
        Relative standard error of each spot total at which its adaptive sampling stops.
    spot_batch_spp : int
        Rays per pixel in each adaptive batch over a spot.
    spot_noise : dict, optional
        Filled with the render noise of the spots: ``{"laser.<band>": [(box, rows),
        ...]}``, per box its spots' centroids and their standard errors, ``(k, 4)`` rows of
        x, y, se_x, se_y in pixels (``SpotRender.centroid_se``).
    scenes : LayerScenes, optional
        Scenes built by an earlier call, to reuse at this pose: they then give the geometry,
        the lasers, the sun and ``max_depth``, and those arguments are not used. None
        builds them for this call.

    Returns
    -------
    layers : dict of str -> (height, width) float32 ndarray
        Radiance, W m^-2 sr^-1, indexed ``[y, x]``: ``"laser.<band>"`` at 1 W of laser
        power and, with a sun, ``"sun.<band>"``.
    """
    R = np.asarray(R_world_sensor, float)
    t = np.asarray(t_world_sensor, float)
    layers = {}
    if scenes is None:
        scenes = LayerScenes(
            geometry,
            lasers=lasers,
            sun_direction=sun_direction,
            sun_bandwidth_nm=sun_bandwidth_nm,
            max_depth=max_depth,
        )
    kw = dict(R_world_sensor=R, t_world_sensor=t, spp=spp, rois=rois)
    first_batches = None
    # the lens's diffraction, if modelled: the first band's for every band, so that the
    # bands share their camera rays exactly (below); the bands' own differ by their
    # wavelengths' ratio, 5% of 0.18 px for 808 and 850 nm
    blur = camera.blur_sigma_px(bands[0])
    for band in bands:
        tag = f"{band:g}"
        scene = scenes.laser(band, R, t)
        image = render_image(scene, camera, seed=seed, blur_px=blur, **kw)
        if spots:
            # The bands after the first are rendered with the first band's batches and
            # seeds: the same camera rays and choices, so that what both bands see alike
            # (a window's own glint of the laser, unfiltered) cancels in the difference
            # rather than leaving render noise there.
            results = render_spots(
                scene,
                camera,
                spots,
                R_world_sensor=R,
                t_world_sensor=t,
                rel_error=spot_rel_error,
                batch_spp=spot_batch_spp,
                seed=seed * 1009 + 1,
                batches=first_batches,
                blur_px=blur,
            )
            for (x0, y0, x1, y1), r in zip(spots, results, strict=True):
                image[y0 : y1 + 1, x0 : x1 + 1] = r.image
            if spot_noise is not None:
                spot_noise[f"laser.{tag}"] = [
                    (box, r.centroid_se) for box, r in zip(spots, results, strict=True)
                ]
            if first_batches is None:
                first_batches = [r[3] // int(spot_batch_spp) for r in results]
        layers[f"laser.{tag}"] = image
        if scenes.sun_direction is not None:
            layers[f"sun.{tag}"] = render_image(
                scenes.sun(band), camera, seed=seed + 1, blur_px=blur, **kw
            )
    return layers


class LayerScenes:
    """The Mitsuba scenes of ``render_layers``, built once and reused across poses.

    Per band, one scene lit by the laser (the geometry and the laser's disc) and one lit by
    the sun. Building a scene costs ~25 ms and hundreds of small kernel launches; moving
    the laser does not need a new one: ``laser(band, R, t)`` moves the disc's vertices
    (``mi.traverse``, which rebuilds the acceleration structure) and aims the reflector
    windows' near-field lobes at its new centre (``render.retrolobe.aim_scene``). The
    path tracer's kernels are the same for every pose (their pose-dependent inputs are
    opaque), so a new pose neither builds nor compiles anything (docs/render.md).

    ``geometry`` must not change while the scenes are in use (a new geometry, a new
    LayerScenes).

    Parameters
    ----------
    geometry : callable
        ``geometry(band_nm) -> list of MeshSpec`` (targets and spacecraft at that band).
    lasers : Laser or dict of float -> Laser, optional
        As for ``render_layers``.
    sun_direction : (3,) array_like, optional
        Direction the sunlight travels, world frame; None: no sun scenes.
    sun_bandwidth_nm : float
        The sensor's optical bandwidth per band, nanometres.
    max_depth : int
        Longest path of the path tracer, in interactions.
    """

    def __init__(
        self,
        geometry,
        *,
        lasers=None,
        sun_direction=None,
        sun_bandwidth_nm=FILTER_BANDWIDTH_NM,
        max_depth=8,
    ):
        self.geometry = geometry
        self.lasers = Laser() if lasers is None else lasers
        self.sun_direction = None if sun_direction is None else np.asarray(sun_direction, float)
        self.sun_bandwidth_nm = float(sun_bandwidth_nm)
        self.integrator = {"type": "path", "max_depth": int(max_depth)}
        self._specs, self._laser, self._sun = {}, {}, {}

    def _laser_spec(self, band, R, t):
        # one laser per band (a dict of band -> Laser), or one for both
        laser = self.lasers[band] if isinstance(self.lasers, dict) else self.lasers
        return disc_emitter(
            "laser",
            t + R @ np.asarray(laser.offset_m, float),
            R @ [1.0, 0.0, 0.0],
            laser.radius_m,
            laser_radiance(1.0, laser.radius_m, laser.divergence_rad),
        )

    def specs(self, band):
        """The geometry's mesh specifications at ``band`` (computed once).

        Parameters
        ----------
        band : float
            Nanometres.

        Returns
        -------
        list of MeshSpec or dict
            What ``geometry(band)`` gives, world frame.
        """
        if band not in self._specs:
            self._specs[band] = list(self.geometry(band))
        return self._specs[band]

    def laser(self, band, R_world_sensor, t_world_sensor):
        """The scene of ``band`` lit by the laser of a sensor at this pose (world frame).

        Built on the first call for a band; later calls move its laser disc and re-aim its
        reflector windows, and return the same scene object.

        Parameters
        ----------
        band : float
            Band wavelength, nanometres.
        R_world_sensor, t_world_sensor : (3, 3), (3,) array_like
            The sensor's pose in the world: p_world = R p_sensor + t (t in metres).

        Returns
        -------
        mitsuba.Scene
            The geometry and the laser's disc, radiating 1 W.
        """
        import drjit as dr

        R = np.asarray(R_world_sensor, float)
        t = np.asarray(t_world_sensor, float)
        laser = self._laser_spec(band, R, t)
        entry = self._laser.get(band)
        if entry is None:
            # scene_from_specs aims the reflector windows' lobes at the laser, the scene's
            # one emitting mesh (near field: docs/render.md)
            scene = scene_from_specs(self.specs(band) + [laser], integrator=self.integrator)
            (shape,) = (s for s in scene.shapes() if s.is_emitter())  # the laser's disc
            self._laser[band] = (scene, _mi().traverse(scene), f"{shape.id()}.vertex_positions")
            return scene
        scene, params, key = entry
        mi = _mi()
        v = np.asarray(laser.vertices, np.float32)
        params[key] = dr.ravel(mi.Point3f(v[:, 0], v[:, 1], v[:, 2]))
        params.update()
        aim_scene(scene, np.asarray(laser.vertices, float).mean(axis=0))
        return scene

    def sun(self, band):
        """The scene of ``band`` lit by the sun (None without a sun direction).

        Parameters
        ----------
        band : float
            The band the sunlight is admitted in, nm.

        Returns
        -------
        mitsuba.Scene or None
            The geometry and the sun's directional emitter, built once per band.
        """
        if self.sun_direction is None:
            return None
        if band not in self._sun:
            sun = {"sun": sun_emitter(self.sun_direction, band, self.sun_bandwidth_nm)}
            self._sun[band] = scene_from_specs(
                self.specs(band), emitters=sun, integrator=self.integrator
            )
        return self._sun[band]
