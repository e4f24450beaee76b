"""Rays per reflector spot to reach 1% render noise: the lens's return lobe against a rough
front face (docs/render.md, "Sampling the return").

One 2 cm metal-backed cube at 100 m and one at 300 m (15 deg of tilt, a 1 W laser 3 cm
beside an f/2.8 lens focused at 30 m), sampled adaptively until the spot total's standard
error is 1%:

- "rough face": the return spread by a Beckmann alpha 0.06 front face (the model before
  the lens), independent pupil samples;
- "lens lobe": a 30 mrad negative lens sampled by the window's lobe toward the laser,
  camera rays stratified in the pixel with antithetic pupil points shared by the box.

Printed: rays per pixel spent, rays per spot (pixels x rays per pixel), the measured
standard error, the rays per pixel that give exactly 1% (spent x (SE / 1%)^2: the adaptive
loop stops at whole batches, at least four of them) and the ratio of those. Each case
repeats over seeds; the median is reported.
"""

import time

import numpy as np

from avgsim.optics.camera import CameraModel
from avgsim.render import aim_lobes
from avgsim.render.adaptive import render_spot
from avgsim.render.build import scene_from_specs
from avgsim.scenes import CornerCube, cube_to_world, disc_emitter, laser_radiance

R_LOOK_DOWN = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, -1.0], [-1.0, 0.0, 0.0]])
CAM = CameraModel.pinhole(3643.0, f_number=2.8)


def spot_problem(cube, range_m, tilt_deg=15.0, offset=0.03):
    t_ws = np.array([0.0, 0.0, range_m])
    laser_centre = t_ws + R_LOOK_DOWN @ [0.0, offset, 0.0]
    laser = disc_emitter(
        "laser", laser_centre, R_LOOK_DOWN @ [1.0, 0.0, 0.0], 0.005, laser_radiance(1, 0.005, 0.14)
    )
    tilt = np.radians(tilt_deg)
    R_cube = cube_to_world([np.sin(tilt), 0.0, np.cos(tilt)])
    specs = aim_lobes(cube.meshes(R_cube), laser_centre) + [laser]
    scene = scene_from_specs(specs, integrator={"type": "path", "max_depth": 8})
    centre = R_cube @ (np.ones(3) / np.sqrt(3) * cube.depth)
    x0, y0 = (round(float(c)) for c in CAM.project(R_LOOK_DOWN.T @ (centre - t_ws)))
    h = 3 + int(np.ceil(cube.radius / range_m * CAM.fl))
    return scene, t_ws, (x0 - h, y0 - h, x0 + h, y0 + h)


def measure(cube, range_m, *, pupil_groups, batch_spp, seeds=3):
    scene, t_ws, box = spot_problem(cube, range_m)
    pixels = (box[2] - box[0] + 1) * (box[3] - box[1] + 1)
    spp, se, secs = [], [], []
    for seed in range(seeds):
        t0 = time.perf_counter()
        _, _, rel, n, _ = render_spot(
            scene,
            CAM,
            box,
            R_world_sensor=R_LOOK_DOWN,
            t_world_sensor=t_ws,
            rel_error=0.01,
            batch_spp=batch_spp,
            max_batches=1024,
            seed=seed,
            pupil_groups=pupil_groups,
        )
        secs.append(time.perf_counter() - t0)
        spp.append(n)
        se.append(rel)
    return float(np.median(spp)), pixels, float(np.median(se)), float(np.median(secs))


def main():
    rough = CornerCube(0.01, kind="solid_metal", metal=None, spread_alpha=0.06)
    lens = CornerCube(0.01, kind="solid_metal", metal=None).with_divergence(0.03)
    print("| range | model | rays/pixel | rays/spot | rel. SE | rays/pixel at 1% | s | ratio |")
    print("|---|---|---|---|---|---|---|---|")
    for range_m in (100.0, 300.0):
        before = measure(rough, range_m, pupil_groups=None, batch_spp=256)
        after = measure(lens, range_m, pupil_groups=2, batch_spp=1024)
        at_1 = [m[0] * (m[2] / 0.01) ** 2 for m in (before, after)]
        for name, (spp, pixels, se, secs), n1 in (
            ("rough face", before, at_1[0]),
            ("lens lobe", after, at_1[1]),
        ):
            print(
                f"| {range_m:g} m | {name} | {spp:.0f} | {spp * pixels:.3g} | {se:.4f} | "
                f"{n1:.0f} | {secs:.2f} | {at_1[0] / n1:.1f}x |"
            )


if __name__ == "__main__":
    main()
