"""Render: Mitsuba 3 traces the project's own camera rays; layers go to and from OpenEXR.

``use_variant()`` picks ``cuda_ad_mono`` where a GPU works and ``llvm_ad_mono`` otherwise,
after ``avgsim.llvm.require_llvm()`` has pointed Dr.Jit at a usable LLVM. Rays come from
``avgsim.optics.camera.CameraModel`` (pupil sampling, lens distortion, integer pixel centres);
Mitsuba's integrator only traces them (docs/render.md).
"""

from avgsim._lazy import lazy_exports

# imported on first use (avgsim._lazy): the package's import costs nothing
__getattr__, __dir__, __all__ = lazy_exports(
    __name__,
    {
        "exr": (
            "LayerFileError",
            "read_layers",
            "render_metadata",
            "write_layers",
        ),
        "layers": ("render_layers",),
        "retrolobe": ("aim_lobes",),
        "trace": (
            "render_image",
            "render_pixels",
            "trace_rays",
            "use_variant",
        ),
    },
)
