"""Render throughput: the project's camera rays + integrator.sample vs Mitsuba's own sensor.

The same scene (a sunlit diffuse plate filling the view), the same resolution (1024x1024)
and samples per pixel; Mitsuba's `perspective` sensor and `mi.render` against `render_image` with a
pinhole CameraModel. Also the cost of rendering four 40x40 ROIs against the full frame.

    .venv/bin/python bench/bench_render.py
"""

import time

import numpy as np

from avgsim.optics.camera import CameraModel
from avgsim.render import render_image, use_variant

R_LOOK_DOWN = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, -1.0], [-1.0, 0.0, 0.0]])


def main(size=1024, spp=4):
    use_variant()
    import mitsuba as mi

    fov = 16.0
    fl = 0.5 * size / np.tan(np.radians(fov / 2))
    plate = {
        "type": "rectangle",
        "to_world": mi.ScalarTransform4f().scale([3.0, 3.0, 1.0]),
        "bsdf": {"type": "diffuse", "reflectance": {"type": "uniform", "value": 0.5}},
    }
    sun = {
        "type": "directional",
        "direction": [0.0, 0.0, -1.0],
        "irradiance": {"type": "uniform", "value": 1.0},
    }
    sensor = {
        "type": "perspective",
        "fov": fov,
        "fov_axis": "x",
        "to_world": mi.ScalarTransform4f().look_at(
            origin=[0, 0, 10], target=[0, 0, 0], up=[0, 1, 0]
        ),
        "film": {"type": "hdrfilm", "width": size, "height": size, "rfilter": {"type": "box"}},
        "sampler": {"type": "independent", "sample_count": spp},
    }
    integrator = {"type": "path", "max_depth": 3}
    scene = mi.load_dict(
        {"type": "scene", "integrator": integrator, "plate": plate, "sun": sun, "sensor": sensor}
    )
    cam = CameraModel.pinhole(
        fl, cx=0.5 * size - 0.5, cy=0.5 * size - 0.5, imagersize=(size, size), f_number=1e6
    )
    kw = dict(R_world_sensor=R_LOOK_DOWN, t_world_sensor=[0.0, 0.0, 10.0], spp=spp)

    def timed(f, repeat=3):
        f()
        best = np.inf
        for _ in range(repeat):
            t0 = time.perf_counter()
            f()
            best = min(best, time.perf_counter() - t0)
        return best

    def mitsuba_render():
        np.asarray(mi.render(scene, spp=spp))

    t_mi = timed(mitsuba_render)
    t_ours = timed(lambda: render_image(scene, cam, seed=1, **kw))
    distorted = CameraModel(
        "LENSMODEL_OPENCV8",
        np.array([fl, fl, 0.5 * size - 0.5, 0.5 * size - 0.5, -0.05, 0, 0, 0, 0, 0, 0, 0]),
        imagersize=(size, size),
        f_number=1e6,
    )
    t_dist = timed(lambda: render_image(scene, distorted, seed=1, **kw))
    rois = [(40 + 100 * k, 60, 79 + 100 * k, 99) for k in range(4)]
    t_roi = timed(lambda: render_image(scene, cam, seed=1, rois=rois, **kw))
    rays = size * size * spp
    print(f"Render throughput, {size}x{size}, {spp} spp, one process")
    print(f"  Mitsuba perspective sensor: {rays / t_mi / 1e6:6.2f} Mrays/s")
    print(
        f"  avgsim camera rays, pinhole: {rays / t_ours / 1e6:6.2f} Mrays/s"
        f"   ({t_mi / t_ours:.2f}x Mitsuba's rate; target >= 0.9x)"
    )
    print(
        f"  avgsim camera rays, OPENCV8: {rays / t_dist / 1e6:6.2f} Mrays/s"
        f"   ({t_mi / t_dist:.2f}x; Mitsuba's sensor has no lens distortion)"
    )
    print(f"  four 40x40 ROIs vs the full frame: {t_roi / t_ours:.3f} of the time (target < 0.1)")

    # A full-frame layer set (laser and sun at both bands) of the OE-like LRT on a panel of
    # MLI behind it, at render_layers' default spp: time and the process's peak memory.
    import resource

    from avgsim.pipeline import matrix_from_euler_pyr
    from avgsim.render import render_layers
    from avgsim.scenes import load_scene

    desc = load_scene(
        'target = "oe_lrt"\n[sun]\ndirection = [0.4, 0.2, 1.0]\n'
        '[[panel]]\nmaterial = "mli"\ncentre_m = [0.4, -0.8, 0.0]\n'
        "normal = [-1.0, 0.0, 0.0]\nsize_m = [3.0, 2.0]\n"
    )
    R_st = matrix_from_euler_pyr(0.05, -0.03, 0.2)
    t_s = np.array([20.0, 0.7, 0.0])
    full = CameraModel.default()
    t0 = time.perf_counter()
    layers = render_layers(
        desc.geometry,
        full,
        R_world_sensor=R_st.T,
        t_world_sensor=-R_st.T @ t_s,
        **desc.render_kwargs(),
    )
    t_set = time.perf_counter() - t0
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024**2  # kB -> GiB
    print(
        f"  full 1024x1024 layer set ({len(layers)} layers, 16 spp, both cores): "
        f"{t_set:.1f} s, process peak memory {peak:.2f} GiB"
    )
    return {
        "mitsuba_s": t_mi,
        "avgsim_s": t_ours,
        "roi_s": t_roi,
        "layer_set_s": t_set,
        "peak_gib": peak,
    }


if __name__ == "__main__":
    main()
