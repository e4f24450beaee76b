"""Optics: spectral data at the laser bands, the camera model (mrcal) and the imager.

Depends on numpy, scipy, mrcal and colour-science; never imports Mitsuba.
"""

from avgsim._lazy import lazy_exports

# imported on first use (avgsim._lazy): the package's import costs nothing
__getattr__, __dir__, __all__ = lazy_exports(
    __name__,
    {
        "diffraction": (
            "airy_pattern",
            "circle_pupil",
            "cross_section",
            "cube_pupil",
            "far_field",
        ),
        "spectra": (
            "GLASSES",
            "LaserLine",
            "band_value",
            "filter_transmittance",
            "fresnel_normal_reflectance",
            "glass_index",
            "metal_ior",
            "photon_energy",
            "qe",
            "solar_irradiance",
        ),
    },
)
