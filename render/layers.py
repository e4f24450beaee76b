"""Linear radiance layers: one render per (source, band), composed later by the imager.

Radiance is linear in each source, so the laser is rendered at 1 W alone and the sun alone,
at each band; ``ImagerModel.frame_pair`` then composes any laser power and exposure without
rendering again (docs/render.md).
"""

import numpy as np

from avgsim.render.adaptive import render_spots
from avgsim.render.build import scene_from_specs
from avgsim.render.trace import render_image
from avgsim.scenes.cornercube import (
    LASER_DIVERGENCE_RAD,
    LASER_OFFSET_M,
    LASER_RADIUS_M,
    disc_emitter,
    laser_radiance,
)
from avgsim.scenes.spacecraft import sun_emitter

__all__ = ["SPOT_BATCH_SPP", "SPOT_REL_ERROR", "SPP", "render_layers"]

#: Rays per pixel away from the reflector spots.
SPP = 4
#: The relative standard error of each spot's total at which adaptive sampling stops.
SPOT_REL_ERROR = 0.03
#: Rays per pixel in each adaptive batch over a spot.
SPOT_BATCH_SPP = 64


def render_layers(
    geometry,
    camera,
    *,
    R_world_sensor,
    t_world_sensor,
    bands=(850.0, 808.0),
    laser_offset=LASER_OFFSET_M,
    laser_radius=LASER_RADIUS_M,
    laser_divergence=LASER_DIVERGENCE_RAD,
    sun_direction=None,
    sun_bandwidth_nm=10.0,
    spp=SPP,
    seed=0,
    rois=None,
    max_depth=8,
    spots=None,
    spot_rel_error=SPOT_REL_ERROR,
    spot_batch_spp=SPOT_BATCH_SPP,
    spot_noise=None,
):
    """Render the layer set ``{"laser.<band>", "sun.<band>"}`` of a scene.

    Parameters
    ----------
    geometry : callable
        ``geometry(band_nm) -> list of MeshSpec`` (targets and spacecraft at that band).
    camera : CameraModel
    R_world_sensor, t_world_sensor
        The sensor's pose in the world (the world is centred on the target).
    laser_offset : (3,)
        Laser position in the sensor frame, metres (beside the lens); it points along the
        boresight with a half-angle ``laser_divergence`` and radiates 1 W.
        ``laser_offset``, ``laser_radius`` and ``laser_divergence`` may each be a dict
        ``{band: value}``: one laser per band (SensorDescription.laser_settings).
    sun_direction : (3,), optional
        Direction the sunlight travels, world frame; None renders no sun layers.
    sun_bandwidth_nm : float
        The sensor's optical bandwidth per band, which sets how much sunlight it admits.
    spots : list of (x_min, y_min, x_max, y_max), optional
        Pixel boxes around the reflectors' projections. In the laser layers they are
        rendered adaptively (``render_spots``, in shared batches) until each spot total's
        standard error is below ``spot_rel_error``, ``spot_batch_spp`` rays per pixel per
        batch (the bands after the first with the first band's batches and seeds: common
        random numbers); elsewhere ``spp`` rays per pixel are used.
    spot_noise : dict, optional
        Filled with the render noise of the spots: ``{"laser.<band>": [(box,
        (se_x, se_y)), ...]}``, the standard error of each box's centroid in pixels
        (``SpotRender.centroid_se``).

    Returns
    -------
    dict of str -> (height, width) float32 radiance, W m^-2 sr^-1
    """
    R = np.asarray(R_world_sensor, float)
    t = np.asarray(t_world_sensor, float)
    layers = {}

    def laser_at(band):
        # one laser per band (a dict of band -> value), or one for both
        offset, radius, divergence = (
            v[band] if isinstance(v, dict) else v
            for v in (laser_offset, laser_radius, laser_divergence)
        )
        return disc_emitter(
            "laser",
            t + R @ np.asarray(offset, float),
            R @ [1.0, 0.0, 0.0],
            radius,
            laser_radiance(1.0, radius, divergence),
        )

    integrator = {"type": "path", "max_depth": int(max_depth)}
    kw = dict(R_world_sensor=R, t_world_sensor=t, spp=spp, rois=rois)
    first_batches = None
    for band in bands:
        specs = list(geometry(band))
        tag = f"{band:g}"
        # scene_from_specs aims the reflector windows' lobes at the laser, the scene's one
        # emitting mesh (near field: docs/render.md)
        scene = scene_from_specs(specs + [laser_at(band)], integrator=integrator)
        image = render_image(scene, camera, seed=seed, **kw)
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
        if sun_direction is not None:
            sun = {"sun": sun_emitter(sun_direction, band, sun_bandwidth_nm)}
            scene = scene_from_specs(specs, emitters=sun, integrator=integrator)
            layers[f"sun.{tag}"] = render_image(scene, camera, seed=seed + 1, **kw)
    return layers
