"""Optics: spectral data at the laser bands, the camera model (mrcal) and the imager.

Depends on numpy, scipy, mrcal and colour-science; never imports Mitsuba.
"""

from avgsim.optics.diffraction import (
    airy_pattern,
    circle_pupil,
    cross_section,
    cube_pupil,
    far_field,
)
from avgsim.optics.spectra import (
    GLASSES,
    LaserLine,
    band_value,
    filter_transmittance,
    fresnel_normal_reflectance,
    glass_index,
    metal_ior,
    photon_energy,
    qe,
    solar_irradiance,
)

__all__ = [
    "GLASSES",
    "LaserLine",
    "airy_pattern",
    "band_value",
    "circle_pupil",
    "cross_section",
    "cube_pupil",
    "far_field",
    "filter_transmittance",
    "fresnel_normal_reflectance",
    "glass_index",
    "metal_ior",
    "photon_energy",
    "qe",
    "solar_irradiance",
]
