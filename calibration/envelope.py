"""The sensor's envelope as a trade study: analytic, in seconds (``avgsim envelope``,
docs/envelope.md).

For a sensor description, per range and per target ("srt", "lrt"), at full laser power
and at the longest exposure the sunlit scene allows (the largest signal the sensor can
get), at the worst tilt (toward the laser's side):

1. the dimmest reflector's spot total (``link_budget.LinkBudget.electrons``) and its
   brightest pixel at the worst pixel phase (the spot centred on a pixel corner) and the
   best (on a pixel centre): the spot's image is the reflector's lit active area (an
   equal-area disc) blurred by the lens's defocus disc, integrated over a square pixel
   (``pixel_fraction``);
2. the sun on the brightest pixel a spot can fall on, both filter bands: the target's
   black mounting plate (``plate_sun_e_per_s``) and, where the plate is narrower than the
   spots' reach (``face_fraction``), the spacecraft face behind it (``face_sun_e_per_s``;
   a sunlit MLI face near the mirror direction is ~100x the 3% plate);
3. the exposure cap, ``min(lasers' max_gate_s, oct_table.exposure_cap_s(sun))``, per
   range, as the OCT's;
4. the SNR of the peak pixel in the difference image;
5. the Pixel Intensity Threshold (``oct_table.difference_threshold_dn``), the peak's
   margin over it, and the LRT's companion margin (its SRT spot over 3x the threshold);
6. where each target is acquired and tracked.

``envelope(sensor, vary=(key, values))`` computes the whole envelope for each value of one
key (``VARY_KEYS``); the Dataset then has a ``value`` dimension. ``check_envelope``
renders a few points with Mitsuba and compares.

Units: SI (metres, seconds, watts, radians) inside, angles of the study settings in
degrees (``tilt_deg``), pixels and DN as named (docs/conventions.md).
"""

import dataclasses
import json
import math
import time
from pathlib import Path

import numpy as np

from avgsim.calibration.link_budget import LinkBudget
from avgsim.calibration.oct_table import OctCriteria, difference_threshold_dn, exposure_cap_s
from avgsim.files import save_figure, write_text
from avgsim.optics.spectra import photon_energy
from avgsim.pipeline.sensor import PERIOD, Mode
from avgsim.scenes import MATERIALS, CornerCube, designed_cubes, effective_area_fraction
from avgsim.scenes.cornercube import MOUNT_RADIUS
from avgsim.scenes.spacecraft import material_bsdf, sun_emitter
from avgsim.scenes.target import plate_extent
from avgsim.sim.description import BANDS_NM, MAX_REFLECTOR_DIAMETER_M

__all__ = [
    "DEFAULT_RANGES_M",
    "ENVELOPE_FILES",
    "FULL_WELL_FRACTION",
    "ROLES",
    "TABLE_RANGES_M",
    "VARY_KEYS",
    "blur_radius_px",
    "check_envelope",
    "check_table",
    "check_worst",
    "envelope",
    "envelope_limits",
    "envelope_table",
    "face_fraction",
    "face_sun_e_per_s",
    "material_brdf",
    "parse_ranges",
    "parse_vary",
    "pattern_peak",
    "peak_pixel_fraction",
    "pixel_fraction",
    "plate_edge_m",
    "plate_sun_e_per_s",
    "plot_envelope",
    "render_point",
    "spot_blur_px",
    "spot_radius_px",
    "spot_sigma_px",
    "target_cubes",
    "vary_sensor",
    "write_envelope",
]

#: The default range grid, metres: 200 ranges geometrically spaced from 1 to 1000 m.
DEFAULT_RANGES_M = tuple(float(r) for r in np.geomspace(1.0, 1000.0, 200))
#: The ranges of the Markdown table (the grid's nearest), metres.
TABLE_RANGES_M = (1.0, 3.0, 10.0, 30.0, 100.0, 200.0, 300.0, 500.0, 1000.0)
ROLES = ("srt", "lrt")
#: The sunlit plate's pixel is kept below this fraction of the full well (exposure_cap_s).
FULL_WELL_FRACTION = 0.8
#: What ``write_envelope`` writes into its folder (the command's ``--overwrite`` removes them).
ENVELOPE_FILES = ("envelope.nc", "envelope.md", "envelope.png", "sensor.toml")

#: Track's imaging period, s: a pair every 0.1 s, each gate at most half of it.
TRACK_PERIOD_S = PERIOD[Mode.TRACK]
#: The keys ``--vary`` takes: key -> (what it changes, unit, low, high, low open, high open).
VARY_KEYS = {
    "laser.power_w": ("both lasers' max_power_w (peak power)", "W", 0.0, 1e3, True, False),
    "laser.gate_s": ("both lasers' max_gate_s (longest exposure lit; the duty follows)", "s",
                     0.0, 0.5 * TRACK_PERIOD_S, True, False),
    "filter.bandwidth_nm": ("the band-pass per band (sunlight admitted)", "nm", 0.0, 200.0,
                            True, False),
    "plate.reflectance": ("the mounting plates' diffuse reflectance, both bands", "", 0.0, 1.0,
                          True, False),
    "plate.margin_m": ("both plates' margin beyond the cubes (the face beyond it)", "m", 0.0,
                       2.0, False, False),
    "srt.aperture_m": ("the SRT cubes' clear aperture diameter", "m", 0.0,
                       MAX_REFLECTOR_DIAMETER_M, True, False),
    "lrt.aperture_m": ("the LRT cubes' clear aperture diameter", "m", 0.0,
                       MAX_REFLECTOR_DIAMETER_M, True, False),
    "srt.divergence_rad": ("the SRT lenses' return half-angle", "rad", 1e-5, 0.3, False, True),
    "lrt.divergence_rad": ("the LRT lenses' return half-angle", "rad", 1e-5, 0.3, False, True),
    "camera.focal_length_mm": ("the focal length at the same f-number (the pupil grows)", "mm",
                               0.0, 1e4, True, False),
}  # fmt: skip

_BAND_FG = 850.0  # the foreground band: the reflectors' signal
_CRITERIA = ("threshold_k", "min_threshold_dn", "companion_factor")  # what OctCriteria gives
# Gauss-Legendre nodes in r^2 and uniform angles over the smaller of the two discs
# (pixel_fraction): at most 1.2e-4 (absolute, of the spot) from a 100 x 200 rule over
# radii 0-3 px, for either phase.
_QUAD_R, _QUAD_T = 16, 32


# -- the spot on the pixels ---------------------------------------------------------------


def _disc_nodes(n_r=_QUAD_R, n_t=_QUAD_T):
    t, w = np.polynomial.legendre.leggauss(n_r)
    r = np.sqrt(0.5 * (t + 1.0))  # r^2 uniform: the area measure
    theta = (np.arange(n_t) + 0.5) * (2.0 * np.pi / n_t)
    x = (r[:, None] * np.cos(theta)).ravel()
    y = (r[:, None] * np.sin(theta)).ravel()
    weights = np.repeat(0.5 * w / n_t, n_t)
    return x, y, weights


_NODES = _disc_nodes()
_NODES_COARSE = _disc_nodes(6, 12)  # pattern_peak's many pixels: ~1e-3 of a spot
# Gauss-Hermite nodes of a unit normal per axis (the diffraction's Gaussian, a product rule)
_GH_T, _GH_W = np.polynomial.hermite_e.hermegauss(3)
_GH_W = _GH_W / _GH_W.sum()


# with the diffraction's Gaussian on top, the smaller disc's rule of each: 6 x 12 for the
# fine one, 3 x 6 for the coarse (the Gauss-Hermite rule's own error, 1.3e-2 of the spot at
# worst, is far above either's)
_NODES_BLURRED = _disc_nodes(6, 12)
_NODES_COARSE_BLURRED = _disc_nodes(3, 6)


def _with_gaussian(nodes, sigma_px):
    """The smaller disc's nodes ``(x, y, w)`` combined with a normal draw of ``sigma_px`` per
    axis (3 x 3 Gauss-Hermite): ``(x, y, w, gx, gy)``, the Gaussian's offsets in pixels."""
    x, y, w = nodes
    gx = np.repeat(_GH_T, 3) * sigma_px
    gy = np.tile(_GH_T, 3) * sigma_px
    gw = np.repeat(_GH_W, 3) * np.tile(_GH_W, 3)
    return (
        np.repeat(x, 9),
        np.repeat(y, 9),
        np.repeat(w, 9) * np.tile(gw, x.size),
        np.tile(gx, x.size),
        np.tile(gy, x.size),
    )


def pixel_fraction(
    radius_px, blur_radius_px, offset_px=(0.0, 0.0), /, *, sigma_px=0.0, _nodes=_NODES
):
    """Fraction of a spot that falls in one square pixel.

    The spot is a uniform disc of radius ``radius_px`` (the reflector's lit area imaged)
    convolved with a uniform disc of radius ``blur_radius_px`` (the lens's defocus) and a
    Gaussian of ``sigma_px`` (its diffraction, ``CameraModel.blur_sigma_px``), its centre
    ``offset_px`` from the pixel's centre; the pixel is 1 x 1 pixel. The larger disc is
    integrated over the pixel exactly (the area of a disc inside a rectangle), the smaller
    one by a 512-point quadrature (at most 1.2e-4 of the spot off), the Gaussian by a 3 x 3
    Gauss-Hermite rule on top of a 72-point one (2e-3 of the spot from a Monte Carlo of the
    three for the shipped sensors' spots to 300 m, 1.3e-2 at worst, a 0.1 px spot on a
    pixel's centre at 500 m: the rule meets the pixel's edges; tests/test_envelope.py).
    The sums are compiled (``_spot_kernels``).

    Parameters
    ----------
    radius_px, blur_radius_px : (...) array_like
        The two discs' radii, pixels (>= 0).
    offset_px : (..., 2) array_like
        The spot's centre minus the pixel's centre, ``(x, y)``, pixels
        (docs/conventions.md: pixel ``i`` covers ``[i - 0.5, i + 0.5]``).
    sigma_px : float
        The Gaussian's sigma per axis, pixels (>= 0; 0: none).

    Returns
    -------
    (...) ndarray
        The fraction of the spot's electrons in the pixel, 0-1; the arguments broadcast
        together.

    Examples
    --------
    >>> round(float(pixel_fraction(0.0, 0.0)), 9)  # a point on the pixel's centre
    1.0
    >>> round(float(pixel_fraction(0.0, 0.0, (0.5, 0.5))), 9)  # on its corner
    0.25
    """
    a = np.asarray(radius_px, float)
    b = np.asarray(blur_radius_px, float)
    q = np.asarray(offset_px, float)
    if np.any(~np.isfinite(a) | (a < 0)) or np.any(~np.isfinite(b) | (b < 0)):
        raise ValueError(
            "pixel_fraction(): radius_px and blur_radius_px must be finite and >= 0 (pixels)"
        )
    if q.shape[-1:] != (2,) or not np.isfinite(q).all():
        raise ValueError(
            f"pixel_fraction(): offset_px has shape {q.shape}; expected finite (..., 2) pixels"
        )
    sigma = float(sigma_px)
    if not (np.isfinite(sigma) and sigma >= 0):
        raise ValueError(f"pixel_fraction(): sigma_px is {sigma_px!r}; expected >= 0 pixels")
    a, b, dx, dy = np.broadcast_arrays(a, b, q[..., 0], q[..., 1])
    big = np.maximum(np.maximum(a, b), 1e-12)  # integrated exactly
    small = np.minimum(a, b)  # by quadrature
    if sigma > 0:  # the Gaussian smooths the smaller disc: a quarter of its nodes suffice
        coarse = _nodes is _NODES_COARSE
        x, y, w, gx, gy = _with_gaussian(_NODES_COARSE_BLURRED if coarse else _NODES_BLURRED, sigma)
    else:
        (x, y, w), gx, gy = _nodes, 0.0, 0.0
    from avgsim.calibration._spot_kernels import disc_in_pixel  # numba, on first use

    shape = a.shape
    out = np.empty(a.size)
    gx, gy = np.broadcast_to(gx, x.shape), np.broadcast_to(gy, x.shape)
    disc_in_pixel(
        *(np.ascontiguousarray(v, np.float64).ravel() for v in (dx, dy, big, small)),
        *(np.ascontiguousarray(v, np.float64) for v in (x, y, w, gx, gy)),
        out,
    )
    return out.reshape(shape)


def peak_pixel_fraction(radius_px, blur_radius_px, /, *, sigma_px=0.0):
    """The brightest pixel's share of a spot, at the best and the worst pixel phase.

    Best: the spot centred on a pixel's centre; worst: on a pixel's corner (four pixels
    share it). The spot is ``pixel_fraction``'s: both discs are uniform and the spot
    radially non-increasing, so no phase gives more than the centre nor, to its brightest
    pixel, less than the corner.

    Parameters
    ----------
    radius_px, blur_radius_px : (...) array_like
        The lit area's image radius and the defocus radius, pixels (>= 0).
    sigma_px : float
        The diffraction's Gaussian, pixels (``pixel_fraction``).

    Returns
    -------
    best, worst : (...) ndarray
        Fractions of the spot's electrons, 0-1 (1 and 1/4 for a point).

    Examples
    --------
    >>> best, worst = peak_pixel_fraction([0.0, 0.3], 0.2)
    >>> best.round(3).tolist(), worst.round(3).tolist()  # within the pixel: all of it
    ([1.0, 1.0], [0.25, 0.25])
    """
    best = pixel_fraction(radius_px, blur_radius_px, (0.0, 0.0), sigma_px=sigma_px)
    worst = pixel_fraction(radius_px, blur_radius_px, (0.5, 0.5), sigma_px=sigma_px)
    return best, worst


def blur_radius_px(camera, range_m):
    """Radius of the lens's defocus disc on the imager for a point at a range, pixels.

    The renderer's thin lens (``CameraModel.camera_rays``): rays from the entrance pupil
    (diameter ``pupil_diameter``) through the focus plane at ``focus_distance``; a point
    at range D images as a disc of radius ``fl * (pupil_diameter / 2) |1/D - 1/focus|``.

    Parameters
    ----------
    camera : CameraModel
        ``fl`` (pixels), ``pupil_diameter`` and ``focus_distance`` (metres).
    range_m : (...) array_like
        Ranges along the boresight, metres (> 0).

    Returns
    -------
    (...) ndarray
        Pixels.

    Examples
    --------
    >>> from avgsim.optics.camera import CameraModel
    >>> cam = CameraModel.pinhole(3643.0)  # f/2.8, 5.5 um pixels, focused at 30 m
    >>> round(float(blur_radius_px(cam, 30.0)), 12)
    0.0
    """
    r = np.asarray(range_m, float)
    if np.any(~np.isfinite(r) | (r <= 0)):
        raise ValueError(f"blur_radius_px(): range_m is {range_m!r}; expected ranges > 0 m")
    return 0.5 * camera.fl * camera.pupil_diameter * np.abs(1.0 / r - 1.0 / camera.focus_distance)


def spot_blur_px(camera, range_m, band_nm=_BAND_FG):
    """Radius of the uniform disc that stands for the lens's blur of a point, pixels.

    The defocus disc (``blur_radius_px``) and, where the camera models it, its diffraction
    (``CameraModel.blur_sigma_px``, a Gaussian of sigma s): one disc of the same second
    moment, radius ``sqrt(b^2 + 4 s^2)`` (a uniform disc of radius b has the variance
    ``b^2 / 4`` per axis). It is the blur's extent (how far the face's light reaches into a
    spot's pixels, a merged pattern's size), not its shape: a spot's pixel shares take the
    Gaussian itself (``pixel_fraction(..., sigma_px=)``), since one disc's brightest pixel is
    5% off the exact convolution's for a 0.1 px spot at 500 m.

    Parameters
    ----------
    camera : CameraModel
        The lens (its pupil, focus and ``diffraction``).
    range_m : (...) array_like
        Ranges along the boresight, metres (> 0).
    band_nm : float
        The band, nanometres (the diffraction's).

    Returns
    -------
    (...) ndarray
        Pixels.
    """
    b = blur_radius_px(camera, range_m)
    s = camera.blur_sigma_px(band_nm)
    return np.sqrt(b * b + 4.0 * s * s)


def spot_sigma_px(camera, target, range_m, band_nm=_BAND_FG, *, cube=None, tilt_rad=0.0):
    """The Gaussian width of a reflector's spot, pixels (sigma per axis).

    The second moment of the aperture's image (a uniform disc of radius
    ``target.image_radius_px``; with a ``cube``, of its active area at ``tilt_rad``,
    ``spot_radius_px``), the defocus disc (``blur_radius_px``) and the diffraction's
    Gaussian (``CameraModel.blur_sigma_px``) added: ``sqrt(a^2/4 + b^2/4 + s^2)``. A
    pixel-integrated Gaussian of this width centres the rendered 300 m LRT spots to 0.02 px
    RMS, 10% narrower or wider to 0.03 px (docs/distortion.md); the centroid study
    calibrates the width about it (``centroid_bias.FIT_WIDTH_SCALES``).

    Parameters
    ----------
    camera : CameraModel
        The lens (its focal length, pupil, focus and ``diffraction``).
    target : Target
        The reflectors' aperture (``reflector_diameter``).
    range_m : (...) array_like
        Ranges, metres (> 0).
    band_nm : float
        The band, nanometres (the diffraction's).
    cube : CornerCube, optional
        The reflector as built; without it the aperture is seen face-on.
    tilt_rad : float
        The cube axis's angle from the line of sight (with ``cube``), radians.

    Returns
    -------
    (...) ndarray
        Pixels.

    Examples
    --------
    >>> from avgsim.optics.camera import CameraModel
    >>> from avgsim.pipeline import load_target
    >>> cam = CameraModel.pinhole(3643.0)  # focused at 30 m: no defocus there
    >>> a = load_target("oe_lrt").image_radius_px(cam.fl, 30.0)
    >>> bool(np.isclose(spot_sigma_px(cam, load_target("oe_lrt"), 30.0), a / 2))
    True
    """
    r = np.asarray(range_m, float)
    if cube is None:
        a = target.image_radius_px(camera.fl, r)
    else:
        a = spot_radius_px(target, cube, camera.fl, r, tilt_rad)
    b = blur_radius_px(camera, range_m)
    s = camera.blur_sigma_px(band_nm)
    return np.sqrt(a * a / 4.0 + b * b / 4.0 + s * s)


def spot_radius_px(target, cube, fl_px, range_m, tilt_rad):
    """Radius of the disc of the area a reflector's spot is lit over, imaged, pixels.

    The camera sees the cube lit over its active area (the aperture's overlap with its
    point-reflected copy, foreshortened: ``scenes.effective_area_fraction``), which the
    renderer's lobe dims uniformly by the lens's gain: the disc of the same area, centred
    on the projected vertex. Face-on it is the aperture's image,
    ``target.image_radius_px(fl_px, range_m)``.

    Parameters
    ----------
    target : Target
        The Target Matrix (its ``reflector_diameter``, m).
    cube : CornerCube
        The reflector as built (its index and depth).
    fl_px : float
        Focal length, pixels.
    range_m : (...) array_like
        Metres.
    tilt_rad : float
        The cube axis's angle from the line of sight, radians.

    Returns
    -------
    (...) ndarray
        Pixels.
    """
    area = effective_area_fraction(tilt_rad, cube.n_glass, cube.depth / cube.radius)
    return target.image_radius_px(fl_px, np.asarray(range_m, float)) * np.sqrt(area)


# -- the sun on the plate --------------------------------------------------------------------


def _check_reflectance(func, rho, bands, *, high=1.0):
    """Refuse a reflectance that is missing at a band, not finite, or out of [0, high]."""
    for band in bands:
        v = rho.get(float(band)) if hasattr(rho, "get") else None
        if v is None or not (math.isfinite(float(v)) and 0.0 <= float(v) <= high):
            raise ValueError(
                f"{func}(): the reflectance at {float(band):g} nm is {v!r}; expected 0 to "
                f"{high:g} at each of the bands {[float(b) for b in bands]} nm"
            )


def plate_sun_e_per_s(sensor, *, incidence_deg=0.0, reflectance=None, bands=BANDS_NM):
    """Sunlight electrons per second in a pixel that sees a target's mounting plate.

    The plate is Lambertian: radiance ``L = rho E_sun cos(i) / pi``, ``E_sun`` the sun's
    band irradiance as ``scenes.sun_emitter`` makes it (``solar_irradiance(band) *
    filter_bandwidth_nm``); the on-axis pixel (solid angle ``(pixel_pitch / f)^2 =
    1 / fl^2``) collects ``L tau A_pupil / fl^2`` watts, ``QE / photon_energy`` electrons per
    joule: ``ImagerModel.signal_electrons``'s formula. Each exposure sees the sun through
    both of the filter's bands (``ImagerModel.frame_pair``): the bands are summed.

    Parameters
    ----------
    sensor : SensorDescription
        Its camera (transmittance, pupil, focal length), imager (QE) and
        ``filter_bandwidth_nm``.
    incidence_deg : float
        The sun's angle from the plate's normal, degrees (0: the worst; 90: no sun).
    reflectance : dict of float to float, optional
        The plate's reflectance per band (nm: 0-1); default the black plate's
        (``scenes.MATERIALS["black"]``, 3%).
    bands : sequence of float
        The bands summed, nm.

    Returns
    -------
    float
        Electrons per second of exposure.

    Examples
    --------
    >>> from avgsim.sim.description import shipped_sensor
    >>> oe = shipped_sensor("oe")
    >>> round(float(1e3 * oe.imager.full_well / plate_sun_e_per_s(oe)), 1)  # ms to full, 4 nm
    49.4
    """
    i = math.radians(float(incidence_deg))
    if not (math.isfinite(i) and 0.0 <= incidence_deg <= 90.0):
        raise ValueError(
            f"plate_sun_e_per_s(): incidence_deg is {incidence_deg!r}; expected 0 to 90 deg "
            "(the sun's angle from the plate's normal)"
        )
    cam, im = sensor.camera, sensor.imager
    rho = MATERIALS["black"] if reflectance is None else reflectance
    _check_reflectance("plate_sun_e_per_s", rho, bands, high=math.inf)
    cos_i = max(math.cos(i), 0.0) if incidence_deg < 90.0 else 0.0
    omega = (cam.pixel_pitch / cam.focal_length) ** 2  # sr, the on-axis pixel
    total = 0.0
    for band in bands:
        e_sun = sun_emitter((1.0, 0.0, 0.0), band, sensor.filter_bandwidth_nm)["irradiance"]
        radiance = float(rho[float(band)]) * e_sun * cos_i / math.pi
        watts = radiance * cam.transmittance[float(band)] * cam.pupil_area * omega
        total += watts * im.quantum_efficiency(band) / photon_energy(band)
    return total


def _fresnel_conductor(cos_i, eta):
    """Unpolarised Fresnel reflectance of a conductor of complex index ``eta``."""
    sin2 = 1.0 - cos_i * cos_i
    root = np.sqrt(eta * eta - sin2 + 0j)
    rs = (cos_i - root) / (cos_i + root)
    rp = (eta * eta * cos_i - root) / (eta * eta * cos_i + root)
    return 0.5 * (abs(rs) ** 2 + abs(rp) ** 2)


def _beckmann_g1(cos_t, alpha):
    """Smith's shadowing of a Beckmann surface, Walter et al.'s rational fit (Mitsuba's)."""
    tan_t = math.sqrt(max(1.0 - cos_t * cos_t, 0.0)) / cos_t
    if tan_t == 0.0:
        return 1.0
    a = 1.0 / (alpha * tan_t)
    return 1.0 if a >= 1.6 else (3.535 * a + 2.181 * a * a) / (1.0 + 2.276 * a + 2.577 * a * a)


def material_brdf(name, band_nm, incidence_deg, view_deg):
    """A spacecraft material's BRDF, sr^-1, with the sun and the view in one plane on
    opposite sides of the normal (the mirror side: the worst for a glossy surface).

    ``scenes.MATERIALS``: a diffuse material's ``rho / pi``; MLI's rough aluminium, the
    Beckmann microfacet model Mitsuba's ``roughconductor`` evaluates,
    ``F(i.h) D(h) G1(i) G1(o) / (4 cos i cos o)``, the metal's complex index at the band.

    Parameters
    ----------
    name : str
        A key of ``scenes.MATERIALS``.
    band_nm : float
        The band, nm.
    incidence_deg, view_deg : float
        The sun's and the view's angles from the surface normal, degrees (below 90).

    Returns
    -------
    float
        The BRDF, sr^-1.

    Examples
    --------
    >>> round(material_brdf("black", 850.0, 0.0, 15.0) * math.pi, 3)
    0.03
    """
    for what, v in (("incidence_deg", incidence_deg), ("view_deg", view_deg)):
        if not (math.isfinite(float(v)) and 0.0 <= float(v) < 90.0):
            raise ValueError(f"material_brdf(): {what} is {v!r}; expected 0 to 90 deg")
    try:
        bsdf = material_bsdf(name, band_nm)  # the scenes' own: what the renderer is given
    except ValueError as e:
        raise ValueError(str(e).replace("material_bsdf()", "material_brdf()")) from None
    if bsdf["type"] == "diffuse":
        return float(bsdf["reflectance"]) / math.pi
    i, o = math.radians(float(incidence_deg)), math.radians(float(view_deg))
    cos_h = math.cos(0.5 * (o - i) if o >= i else 0.5 * (i - o))  # the half vector, mirror side
    cos_d = math.cos(0.5 * (i + o))  # the sun's angle from it
    alpha = float(bsdf["alpha"])
    tan2 = (1.0 - cos_h * cos_h) / (cos_h * cos_h)
    d = math.exp(-tan2 / alpha**2) / (math.pi * alpha**2 * cos_h**4)
    g = _beckmann_g1(math.cos(i), alpha) * _beckmann_g1(math.cos(o), alpha)
    f = _fresnel_conductor(cos_d, complex(bsdf["eta"], bsdf["k"]))
    return float(f * d * g / (4.0 * math.cos(i) * math.cos(o)))


def face_sun_e_per_s(sensor, face, *, incidence_deg=0.0, view_deg=0.0, bands=BANDS_NM):
    """Sunlight electrons per second in a pixel that sees the spacecraft face.

    ``plate_sun_e_per_s``'s radiometry with the face's BRDF (``material_brdf``) for the
    plate's ``rho / pi``: the sun ``incidence_deg`` from the face's normal, the camera
    ``view_deg`` from it, on the mirror side.

    Parameters
    ----------
    sensor : SensorDescription
        As in ``plate_sun_e_per_s``.
    face : str
        A key of ``scenes.MATERIALS``, or "none" (0).
    incidence_deg, view_deg : float
        Degrees from the face's normal.
    bands : sequence of float
        The bands summed, nm.

    Returns
    -------
    float
        Electrons per second of exposure.
    """
    if face == "none" or incidence_deg >= 90.0:
        return 0.0
    total = 0.0
    for band in bands:
        rho = {float(band): math.pi * material_brdf(face, band, incidence_deg, view_deg)}
        total += plate_sun_e_per_s(sensor, incidence_deg=incidence_deg, reflectance=rho,
                                   bands=(band,))  # fmt: skip
    return total


def plate_edge_m(optics, R_sensor_target, range_m):
    """How near a reflector's image comes to the edge of its plate at a pose, metres at the
    target's range (the worst reflector; never below its window's mount, which hides what
    lies behind it even where the image falls beyond the plate).

    The plate (``scenes.target_meshes``) covers the reflectors' extent across the
    target's boresight plus a cube diameter and ``plate_margin_m`` beyond (``plate_extent``: one
    value, or per side), behind the
    deepest cube's vertex; a reflector standing in front of it (the Target Matrix's depth,
    plus its cube's) images off its place on the plate when the target is tilted, or off
    the boresight: a pole in front of the plate comes nearer one edge. The reflectors'
    front faces and the plate's corners at the pose (the target's origin on the boresight
    at ``range_m``), projected through a pinhole, and the signed distance of each image to
    the plate's image, a quadrilateral; no nearer than the edge of the reflector's own
    absorbing mount (``scenes.cornercube.MOUNT_RADIUS`` aperture radii, foreshortened),
    which hides whatever lies behind it. The shadows the plate and the cubes cast on the
    face are left out: the face counts as sunlit wherever it shows (a worst case).

    Parameters
    ----------
    optics : TargetOptics
        The target as built.
    R_sensor_target : (3, 3) array_like
        The attitude (docs/conventions.md; the sensor looks along +X).
    range_m : (n,) array_like
        The target origin's range, metres.

    Returns
    -------
    (n,) ndarray
        Metres at the range (image-plane distance times range over focal length).

    Examples
    --------
    >>> from avgsim.sim.description import shipped_sensor
    >>> lrt = shipped_sensor("oe").targets["lrt"]  # 38.1 mm cubes, 15 cm margins
    >>> plate_edge_m(lrt, np.eye(3), [1e6]).round(4).tolist()  # far: the margin and a cube
    [0.1881]
    """
    target = optics.target
    p = np.asarray(target.p_target, float)
    R = np.asarray(R_sensor_target, float)
    r = np.atleast_1d(np.asarray(range_m, float))
    (ylo, zlo), (yhi, zhi) = plate_extent(target, optics.plate_margin_m)
    x_plate = p[:, 0].max() + CornerCube(0.5 * target.reflector_diameter, kind="solid_metal").depth
    corners = np.array([[x_plate, ylo, zlo], [x_plate, yhi, zlo], [x_plate, yhi, zhi],
                        [x_plate, ylo, zhi]]) @ R.T  # fmt: skip

    def image(points):  # (k, 3) about the origin -> (n, k, 2), metres at the range
        x = r[:, None] + points[None, :, 0]
        return points[None, :, 1:] * (r[:, None] / x)[..., None]

    c, q = image(corners), image(p @ R.T)
    edges = np.roll(c, -1, axis=1) - c
    normal = np.stack([-edges[..., 1], edges[..., 0]], -1)
    normal /= np.linalg.norm(normal, axis=-1, keepdims=True)
    inward = np.sign(np.sum(normal * (c.mean(axis=1, keepdims=True) - c), axis=-1))
    normal = normal * inward[..., None]
    signed = np.einsum("nej,nkej->nke", normal, q[:, :, None, :] - c[:, None, :, :]).min(-1)
    # each window's absorbing mount (MOUNT_RADIUS aperture radii, in the front plane) hides
    # what lies behind it: the face shows no nearer a reflector than the mount's edge
    tilt = math.acos(float(np.clip(R[0, 0], -1.0, 1.0)))
    mount = MOUNT_RADIUS * 0.5 * target.reflector_diameter * math.cos(tilt)
    return np.maximum(signed, mount).min(axis=1)


#: Chebyshev nodes of the second kind and weights for the x-marginal of a uniform disc
#: (density ``2 sqrt(1 - s^2) / pi`` on [-1, 1]); the weights sum to 1.
_DISC_N = 48
_DISC_S = np.cos(np.arange(1, _DISC_N + 1) * np.pi / (_DISC_N + 1))
_DISC_W = 2.0 / (_DISC_N + 1) * np.sin(np.arange(1, _DISC_N + 1) * np.pi / (_DISC_N + 1)) ** 2


def face_fraction(edge_m, reach_px, blur_px, fl_px, range_m):
    """The share of the brightest pixel a spot can fall on that sees the face beyond the
    plate, 0 to 1, at the worst pixel phase (``calibration.tasks.spot_neighbourhood``'s
    reach).

    The plate reaches ``edge_m`` (a cube diameter plus its margin, ``scenes.target_meshes``)
    beyond the outermost reflector centres, ``g = edge - reach`` pixels beyond the farthest
    pixel centre a spot can fall on (the worst phase puts one there, on the line to the
    edge). That pixel sees the face through its square footprint blurred by the lens's
    defocus disc: the share is ``P(U + B > g)``, ``U`` uniform over the pixel's width and
    ``B`` the disc's x-marginal (radius ``blur_px``), integrated in closed form over ``U``
    and by quadrature over ``B``.

    Parameters
    ----------
    edge_m : float or (n,) array_like
        The plate's reach beyond the outermost reflector centres (``plate_edge_m``), metres.
    reach_px, blur_px : (n,) array_like
        Per range, pixels.
    fl_px : float
        Focal length, pixels.
    range_m : (n,) array_like
        Metres.

    Returns
    -------
    (n,) ndarray

    Examples
    --------
    >>> face_fraction(0.1, [2.0], [0.0], 1000.0, [50.0]).tolist()  # the edge on its centre
    [0.5]
    """
    edge_px = np.asarray(edge_m, float) * float(fl_px) / np.asarray(range_m, float)
    g = edge_px - np.asarray(reach_px, float)
    b = np.asarray(blur_px, float) * np.ones_like(g)
    u = g[..., None] - b[..., None] * _DISC_S  # where U must exceed, per blur node
    return np.clip(0.5 - u, 0.0, 1.0) @ _DISC_W


# -- the sensor varied ------------------------------------------------------------------------


def _key_problem(key):
    return f"vary: unknown key {key!r}; the keys are {', '.join(VARY_KEYS)} (docs/envelope.md)"


def _check_value(key, value):
    what, unit, low, high, low_open, high_open = VARY_KEYS[key]
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"vary: {key} = {value!r} is not a number") from None
    below = v <= low if low_open else v < low
    above = v >= high if high_open else v > high
    if not math.isfinite(v) or below or above:
        lo, hi = ("(" if low_open else "["), (")" if high_open else "]")
        unit = f" {unit}" if unit else ""
        raise ValueError(
            f"vary: {key} = {value!r}; expected {lo}{low:g}, {high:g}{hi}{unit} ({what})"
        )
    return v


def vary_sensor(sensor, key, value, *, plate_reflectance=None):
    """The sensor (and plate) with one key of ``VARY_KEYS`` set to a value.

    Parameters
    ----------
    sensor : SensorDescription
        The description changed (it is not modified).
    key : str
        A key of ``VARY_KEYS``: ``laser.power_w`` (both lasers' ``max_power_w``, W),
        ``laser.gate_s`` (both ``max_gate_s``, s), ``filter.bandwidth_nm`` (nm),
        ``plate.reflectance`` (both bands), ``srt.aperture_m`` / ``lrt.aperture_m`` (the
        Target Matrix's ``reflector_diameter``: the cubes are rebuilt at it with their
        design's lens), ``srt.divergence_rad`` / ``lrt.divergence_rad`` (the lens's design
        return half-angle, ``CornerCube.with_divergence``) or ``camera.focal_length_mm``
        (the focal length scaled at the same f-number: the pupil grows with it).
    value : float
        Its value, in the key's unit.
    plate_reflectance : dict of float to float, optional
        The plate's reflectance per band (nm: 0-1); default the black plate's.

    Returns
    -------
    sensor : SensorDescription
        The changed description.
    plate_reflectance : dict of float to float
        The plate's reflectance per band.

    Raises
    ------
    ValueError
        For an unknown key (listing the keys) or a value out of the key's bounds.
    """
    if key not in VARY_KEYS:
        raise ValueError(_key_problem(key))
    v = _check_value(key, value)
    plate = dict(MATERIALS["black"] if plate_reflectance is None else plate_reflectance)
    plate = {float(b): float(plate[float(b)]) for b in BANDS_NM}
    group, name = key.split(".")
    if group == "laser":
        if name == "power_w":
            lasers = {
                b: dataclasses.replace(las, max_power_w=v) for b, las in sensor.lasers.items()
            }
        else:  # a longer gate lights a larger share of the period: the duty follows it
            lasers = {
                b: dataclasses.replace(
                    las, max_gate_s=v, max_duty=max(float(las.max_duty), v / TRACK_PERIOD_S)
                )
                for b, las in sensor.lasers.items()
            }
        return sensor.replace(lasers=lasers), plate
    if key == "filter.bandwidth_nm":
        return sensor.replace(filter_bandwidth_nm=v), plate
    if key == "plate.reflectance":
        return sensor, dict.fromkeys(plate, v)
    if key == "plate.margin_m":
        targets = {
            role: dataclasses.replace(optics, plate_margin_m=v)
            for role, optics in sensor.targets.items()
        }
        return sensor.replace(targets=targets), plate
    if key == "camera.focal_length_mm":
        cam = sensor.camera
        scale = v / (1e3 * cam.focal_length)
        intrinsics = np.array(cam.intrinsics, float)
        intrinsics[:2] *= scale  # fx, fy; the principal point stays
        return sensor.replace(camera=dataclasses.replace(cam, intrinsics=intrinsics)), plate
    optics = sensor.targets[group]
    if name == "aperture_m":
        optics = dataclasses.replace(
            optics, target=dataclasses.replace(optics.target, reflector_diameter=v)
        )
    else:
        optics = dataclasses.replace(optics, design={"divergence_rad": v})
    return sensor.replace(targets={**sensor.targets, group: optics}), plate


def _reflector_cubes(optics, band_nm=_BAND_FG):
    """Every reflector's cube of a target, in its order (``target_cubes``)."""
    template = CornerCube(
        0.01,
        kind="solid_metal",
        metal="Al",
        band_nm=float(band_nm),
        window_transmittance=optics.window_transmittance(band_nm),
    )
    return designed_cubes(optics.target, template, optics.design)


def target_cubes(optics, band_nm=_BAND_FG):
    """A target's reflectors as the renderer builds them (``targets_geometry``).

    Aluminium-backed fused-silica cubes (``CornerCube(kind="solid_metal", metal="Al")``) at
    the Target Matrix's clear aperture, behind the target's window filter at the band, with
    its design's lens (``scenes.designed_cubes``).

    Parameters
    ----------
    optics : TargetOptics
        The target as built (``sensor.targets[role]``).
    band_nm : float
        The band, nm.

    Returns
    -------
    list of CornerCube
        The distinct cubes, in the target's order (reflectors of one design share one).
    """
    out = []
    for cube in _reflector_cubes(optics, band_nm):
        if cube not in out:
            out.append(cube)
    return out


# -- the envelope ---------------------------------------------------------------------------


def _laser_offset_m(laser):
    """The laser's distance from the lens axis, m, and its direction in the sensor's Y-Z
    plane, radians from +Y."""
    _, y, z = (float(c) for c in laser.offset_m)
    return math.hypot(y, z), math.atan2(z, y)


def _R_sensor_target(tilt_rad, toward_rad):
    """The target tilted by ``tilt_rad`` toward the sensor-frame Y-Z direction
    ``toward_rad`` (from +Y): ``calibration.tasks.tilted_pose`` with its axis at
    ``toward - 90 deg``."""
    from scipy.spatial.transform import Rotation

    phi = toward_rad - 0.5 * math.pi
    axis = np.array([0.0, math.cos(phi), math.sin(phi)])
    return Rotation.from_rotvec(tilt_rad * axis).as_matrix()


def _images_px(target, fl_px, ranges, R):
    """Each reflector's image about the boresight, pixels: (n_ranges, n, 2) (pinhole)."""
    p = np.asarray(target.p_target, float) @ R.T  # (n, 3), sensor frame, about the origin
    x = ranges[:, None] + p[None, :, 0]
    return fl_px * np.stack([p[None, :, 1] / x, p[None, :, 2] / x], -1)


def _separation_px(target, fl_px, ranges, R):
    """The smallest distance between two reflectors' images, pixels, per range (pinhole)."""
    q = _images_px(target, fl_px, ranges, R)
    i, j = np.triu_indices(q.shape[1], 1)
    return np.linalg.norm(q[:, i] - q[:, j], axis=-1).min(-1)


#: Sub-pixel phases of a pattern sampled by ``pattern_peak``: the midpoints of a 4 x 4 grid
#: over a pixel (equal areas: their mean is the phase's mean).
_PHASES = np.stack(np.meshgrid((np.arange(4) + 0.5) / 4.0, (np.arange(4) + 0.5) / 4.0), -1)
_PHASES = _PHASES.reshape(-1, 2)
#: The phase search of ``pattern_peak``: a 4 x 4 grid over a pixel (its centre and corner
#: among them), then three refinements of the least on a 3 x 3 stencil of half the step.
_SEARCH_N = 4
_SEARCH = np.stack(np.meshgrid(np.arange(_SEARCH_N) / _SEARCH_N,
                               np.arange(_SEARCH_N) / _SEARCH_N), -1).reshape(-1, 2)  # fmt: skip
_LOCAL = np.stack(np.meshgrid([-1.0, 0.0, 1.0], [-1.0, 0.0, 1.0]), -1).reshape(-1, 2)
#: The four pixels about a compact pattern's centroid (at a phase in [0, 1) from the first).
_NEAR = np.stack(np.meshgrid(np.arange(2), np.arange(2)), -1).reshape(-1, 2)


def mean_peak_fraction(radius_px, blur_radius_px, /, *, sigma_px=0.0):
    """The brightest pixel's share of a spot, averaged over its sub-pixel phase (a spot at a
    random place on the pixels: what a random attitude gives).

    The brightest pixel of a round spot is the one its centre falls in; by the pixel's
    symmetry the phase need only run over a quarter of it, 0 to 1/2 of a pixel per axis:
    the midpoint rule on 6 x 6 phases.

    Parameters
    ----------
    radius_px, blur_radius_px : array_like
        As in ``pixel_fraction``; broadcast together.
    sigma_px : float
        The diffraction's Gaussian, pixels (``pixel_fraction``).

    Returns
    -------
    ndarray
        Between ``peak_pixel_fraction``'s worst (corner) and best (centre).

    Examples
    --------
    >>> round(float(mean_peak_fraction(0.0, 1e-9)), 3)  # a point: always in one pixel
    1.0
    """
    a, b = np.broadcast_arrays(np.asarray(radius_px, float), np.asarray(blur_radius_px, float))
    pairs = np.stack([a.ravel(), b.ravel()], -1)
    uniq, inverse = np.unique(pairs, axis=0, return_inverse=True)
    u = (np.arange(6) + 0.5) / 12.0
    phase = np.stack(np.meshgrid(u, u, indexing="ij"), -1).reshape(-1, 2)
    frac = pixel_fraction(
        uniq[:, :1], uniq[:, 1:], phase[None, :, :], sigma_px=sigma_px, _nodes=_NODES_COARSE
    )
    return frac.mean(axis=1)[inverse.ravel()].reshape(a.shape)


def pattern_peak(electrons, radius_px, blur_px, images_px, *, compact_px=3.0, sigma_px=0.0):
    """The brightest pixel of a target's whole pattern, electrons, at the worst and the
    best sub-pixel phase and averaged over it: where its reflectors' images fall within
    ``compact_px`` of one another, their spots add in the pixels they share (a merged SRT is
    one bright spot); elsewhere the brightest reflector's own peak (``peak_pixel_fraction``,
    ``mean_peak_fraction``).

    Parameters
    ----------
    electrons : (n_ranges, n) array_like
        Each reflector's spot total.
    radius_px : (n_ranges, n) array_like
        Each spot's lit disc, pixels (``spot_radius_px``).
    blur_px : (n_ranges,) array_like
        The defocus disc's radius, pixels.
    images_px : (n_ranges, n, 2) array_like
        The reflectors' image centres, pixels.
    compact_px : float
        The pattern's largest extent below which the spots are summed.
    sigma_px : float
        The diffraction's Gaussian, pixels (``pixel_fraction``).

    Returns
    -------
    worst, best, mean : (n_ranges,) ndarray
        Electrons in the brightest pixel: its least over the phase (searched: a 4 x 4 grid
        refined three times about its least, to 1/32 of a pixel; a local search, which can
        stay above the true least by a few percent), its most over the grids, and its mean
        (the midpoints of a 4 x 4 grid).
    """
    n_e = np.asarray(electrons, float)
    a = np.asarray(radius_px, float)
    b = np.asarray(blur_px, float)
    q = np.asarray(images_px, float)
    bb = np.broadcast_to(b[:, None], a.shape)
    frac_b, frac_w = _unique_fractions(a, bb, sigma_px)
    worst = (n_e * frac_w).max(axis=1)  # the brightest reflector on a pixel corner
    best = (n_e * frac_b).max(axis=1)
    mean = (n_e * mean_peak_fraction(a, bb, sigma_px=sigma_px)).max(axis=1)
    extent = np.linalg.norm(q[:, :, None, :] - q[:, None, :, :], axis=-1).max(axis=(1, 2))
    close = np.flatnonzero(extent < compact_px)
    if close.size == 0:
        return worst, best, mean
    qc = q[close] - q[close].mean(axis=1, keepdims=True)  # about the pattern's centroid
    ac, bc, nc = a[close], b[close], n_e[close]

    def brightest(phase):  # (ranges, P, 2) phases -> (ranges, P) the brightest pixel's e-
        offset = qc[:, None, None, :, :] + phase[:, :, None, None, :] - _NEAR[None, None, :, None]
        frac = pixel_fraction(
            ac[:, None, None, :],
            bc[:, None, None, None],
            offset,
            sigma_px=sigma_px,
            _nodes=_NODES_COARSE,
        )
        return np.einsum("rpcn,rn->rpc", frac, nc).max(axis=2)

    grid = np.broadcast_to(_SEARCH, (close.size, *_SEARCH.shape))
    coarse = brightest(grid)
    at = grid[np.arange(close.size), coarse.argmin(axis=1)]
    low = coarse.min(axis=1)
    step = 1.0 / _SEARCH_N
    for _ in range(3):  # the least: refined about the grid's least
        step *= 0.5
        trial = at[:, None, :] + step * _LOCAL[None]
        value = brightest(trial)
        at = trial[np.arange(close.size), value.argmin(axis=1)]
        low = np.minimum(low, value.min(axis=1))
    mid = brightest(np.broadcast_to(_PHASES, (close.size, *_PHASES.shape)))
    worst[close] = np.maximum(worst[close], low)
    best[close] = np.maximum(best[close], np.maximum(coarse.max(axis=1), mid.max(axis=1)))
    mean[close] = np.maximum(mean[close], mid.mean(axis=1))
    return worst, best, mean


def _unique_fractions(a, b, sigma_px=0.0):
    """``peak_pixel_fraction`` over the distinct (a, b) pairs only."""
    pairs = np.stack(np.broadcast_arrays(a, b), -1)
    flat = pairs.reshape(-1, 2)
    uniq, inverse = np.unique(flat, axis=0, return_inverse=True)
    best, worst = peak_pixel_fraction(uniq[:, 0], uniq[:, 1], sigma_px=sigma_px)
    shape = pairs.shape[:-1]
    return best[inverse.ravel()].reshape(shape), worst[inverse.ravel()].reshape(shape)


def envelope_limits(condition, ranges_m):
    """The range interval over which a condition holds, from its near edge outward.

    Parameters
    ----------
    condition : (..., n) array_like of bool
        Per range of the grid (the last axis).
    ranges_m : (n,) array_like
        The grid, increasing, metres.

    Returns
    -------
    near, far : (...) ndarray
        The first range where the condition holds, and the last range of the run of
        ranges from there on where it holds everywhere (the largest range below which,
        beyond the near edge, it never fails), metres; NaN where it never holds.

    Examples
    --------
    >>> near, far = envelope_limits([False, True, True, False, True], [1, 2, 3, 4, 5])
    >>> float(near), float(far)
    (2.0, 3.0)
    """
    ok = np.asarray(condition, bool)
    r = np.asarray(ranges_m, float)
    if ok.shape[-1:] != r.shape or r.ndim != 1:
        raise ValueError(
            f"envelope_limits(): condition has shape {ok.shape} and ranges_m {r.shape}; "
            "expected the ranges along the condition's last axis"
        )
    n = r.size
    first = np.argmax(ok, axis=-1)
    any_ok = ok.any(axis=-1)
    idx = np.arange(n)
    fails_after = ~ok & (idx >= first[..., None])
    stop = np.where(fails_after.any(-1), np.argmax(fails_after, axis=-1), n)  # first failure
    near = np.where(any_ok, r[first], np.nan)
    far = np.where(any_ok, r[np.maximum(stop - 1, 0)], np.nan)
    return near, far


def _check_ranges(ranges_m):
    r = np.asarray(ranges_m, float)
    if r.ndim != 1 or r.size < 1 or not np.isfinite(r).all() or np.any(r <= 0):
        raise ValueError(
            f"envelope(): ranges_m has {r.size} values, shape {r.shape}; expected a 1-D grid "
            "of finite ranges > 0 m"
        )
    if r.size > 1 and np.any(np.diff(r) <= 0):
        raise ValueError("envelope(): ranges_m must increase strictly (metres)")
    return r


def _sun_where_spots_fall(sensor, plate, face, r, blur, *, tilt, R, incidence_deg, phase):
    """Per range: the face's share of the brightest pixel a spot can fall on (the worse
    target's), and that pixel's sun, e-/s (the plate's, and the face's where it shows).
    At the worst phase a pixel centre lies at the spots' reach toward the edge; on the
    mean, half a pixel inside it. The reach is the OCT's (``tasks.spot_neighbourhood``:
    the aperture's image, the defocus disc and the pixel of phase); the face's light
    reaches that pixel through the whole blur, the diffraction's too (``blur``)."""
    cam = sensor.camera
    plate_rate = plate_sun_e_per_s(sensor, incidence_deg=incidence_deg, reflectance=plate)
    view = min(math.degrees(tilt), 89.0)
    face_rate = face_sun_e_per_s(sensor, face, incidence_deg=min(incidence_deg, 90.0),
                                 view_deg=view)  # fmt: skip
    share = np.zeros_like(r)
    for role in ROLES:
        optics = sensor.targets[role]
        target = optics.target
        defocus = blur_radius_px(cam, r)
        reach = target.image_radius_px(cam.fl, r) + defocus + (1.0 if phase == "worst" else 0.5)
        edge = plate_edge_m(optics, R, r)
        share = np.maximum(share, face_fraction(edge, reach, blur, cam.fl, r))
    return share, plate_rate + share * max(face_rate - plate_rate, 0.0), plate_rate, face_rate


def _one(
    sensor,
    plate,
    face,
    r,
    *,
    tilt,
    tilt_azimuth,
    incidence_deg,
    criteria,
    full_well_fraction,
    phase="worst",
):
    """The envelope's arrays for one sensor: dict name -> (dims, array) (no value dim)."""
    cam, im = sensor.camera, sensor.imager
    laser = sensor.lasers[_BAND_FG]
    power = float(laser.max_power_w)
    gate = min(float(las.max_gate_s) for las in sensor.lasers.values())
    blur = spot_blur_px(cam, r)  # the extent of the lens's blur (the face's spill, sizes)
    defocus, sigma = blur_radius_px(cam, r), cam.blur_sigma_px(_BAND_FG)  # its shape
    offset, toward = _laser_offset_m(laser)
    R = _R_sensor_target(tilt, toward + tilt_azimuth)
    share, sun_rate, plate_rate, face_rate = _sun_where_spots_fall(
        sensor, plate, face, r, blur, tilt=tilt, R=R, incidence_deg=incidence_deg, phase=phase
    )
    cap = np.minimum(gate, exposure_cap_s(im, sun_rate, fraction=full_well_fraction))
    sun_e = sun_rate * cap
    threshold = np.asarray(
        difference_threshold_dn(
            im,
            np.stack([sun_e, sun_e], -1),
            cap,
            k=criteria.threshold_k,
            min_dn=criteria.min_threshold_dn,
        ),
        float,
    ).reshape(r.shape)
    out = {
        "power_w": ((), power),
        "plate_sun_e_per_s": ((), plate_rate),
        "face_sun_e_per_s": ((), face_rate),
        "face_share": (("range_m",), share),
        "exposure_cap_s": (("range_m",), cap),
        "sun_e_per_s": (("range_m",), sun_rate),
        "sun_e": (("range_m",), sun_e),
        "threshold_dn": (("range_m",), threshold),
        "blur_radius_px": (("range_m",), blur),
    }
    spot, radius, brightest, per_reflector = [], [], [], {}
    for role in ROLES:
        optics = sensor.targets[role]
        cubes = _reflector_cubes(optics)
        distinct = [c for k, c in enumerate(cubes) if c not in cubes[:k]]
        e = {
            k: LinkBudget(
                cube,
                cam,
                im,
                laser_divergence=float(laser.divergence_rad),
                laser_offset=offset,
            ).electrons(r, tilt, tilt_azimuth, power=power, exposure=1.0, band_nm=_BAND_FG)
            * cap
            for k, cube in enumerate(distinct)
        }
        index = [distinct.index(c) for c in cubes]
        radii = {
            k: spot_radius_px(optics.target, c, cam.fl, r, tilt) for k, c in enumerate(distinct)
        }
        per_reflector[role] = (
            np.stack([e[k] for k in index], -1),
            np.stack([radii[k] for k in index], -1),
        )
        e_all = np.stack([e[k] for k in range(len(distinct))], -1)  # (range, design)
        r_all = np.stack([radii[k] for k in range(len(distinct))], -1)
        dim = np.argmin(e_all, axis=1)  # the dimmest reflector, range by range
        rows = np.arange(r.size)
        spot.append(e_all[rows, dim])
        radius.append(r_all[rows, dim])
        frac_best, _ = _unique_fractions(
            r_all, np.broadcast_to(defocus[:, None], r_all.shape), sigma
        )
        brightest.append((e_all * frac_best).max(axis=1))  # for saturation: the brightest
    spot = np.stack(spot, -1)  # (range, role)
    radius = np.stack(radius, -1)
    brightest = np.stack(brightest, -1)
    best, worst = _unique_fractions(radius, defocus[:, None], sigma)
    mean = mean_peak_fraction(radius, defocus[:, None], sigma_px=sigma)
    peak_w, peak_b, peak_m = spot * worst, spot * best, spot * mean
    peak = peak_w if phase == "worst" else peak_m  # what the margins are made of
    gain = im.gain
    noise_var = (
        2 * im.read_noise**2
        + 2 * im.dark_current * cap[:, None]
        + 2 * np.minimum(sun_e, im.full_well)[:, None]
        + peak
        + 2.0 / 12.0 / gain**2
    )
    margin = peak * gain / threshold[:, None]
    # the LRT's companion: the SRT's brightest pixel (a merged SRT is one bright spot)
    srt_e, srt_a = per_reflector["srt"]
    srt_images = _images_px(sensor.targets["srt"].target, cam.fl, r, R)
    srt_peak, srt_peak_best, srt_peak_mean = pattern_peak(
        srt_e, srt_a, defocus, srt_images, sigma_px=sigma
    )
    srt_used = srt_peak if phase == "worst" else srt_peak_mean
    companion = srt_used * gain / (criteria.companion_factor * threshold)
    acquired = np.stack([margin[:, 0] >= 1.0, (margin[:, 1] >= 1.0) & (companion >= 1.0)], -1)
    tracked = margin >= 1.0
    searched = np.array([[role in sensor.iload.targets_to_search(float(x)) for role in ROLES]
                         for x in r])  # fmt: skip
    srt = sensor.targets["srt"]
    sep = _separation_px(srt.target, cam.fl, r, R)
    diameter = 2.0 * (radius[:, 0] + blur)
    rr = ("range_m", "role")
    out |= {
        "spot_e": (rr, spot),
        "peak_e_worst": (rr, peak_w),
        "peak_e_best": (rr, peak_b),
        "peak_e_mean": (rr, peak_m),
        "peak_fraction_worst": (rr, worst),
        "peak_fraction_best": (rr, best),
        "spot_radius_px": (rr, radius),
        "snr": (rr, peak / np.sqrt(noise_var)),
        "margin": (rr, margin),
        "companion_margin": (("range_m",), companion),
        "srt_pattern_peak_e_worst": (("range_m",), srt_peak),
        "srt_pattern_peak_e_best": (("range_m",), srt_peak_best),
        "srt_pattern_peak_e_mean": (("range_m",), srt_peak_mean),
        "saturated": (rr, brightest + sun_e[:, None] > im.full_well),
        "acquired": (rr, acquired),
        "tracked": (rr, tracked),
        "searched": (rr, searched),
        "srt_separation_px": (("range_m",), sep),
        "srt_spot_diameter_px": (("range_m",), diameter),
        "srt_merged": (("range_m",), sep - diameter < 1.0),
    }
    for what, cond in (("acquired", acquired), ("tracked", tracked)):
        near, far = envelope_limits(cond.T, r)
        out[f"min_{what}_range_m"] = (("role",), near)
        out[f"max_{what}_range_m"] = (("role",), far)
    return out


_ATTRS = {
    "power_w": ("the foreground laser's peak power", "W"),
    "plate_sun_e_per_s": ("sunlight on a plate pixel, both bands", "e-/s"),
    "face_sun_e_per_s": ("sunlight on a face pixel, both bands (mirror side)", "e-/s"),
    "face_share": ("the face's share of the brightest pixel a spot can fall on", "1"),
    "exposure_cap_s": ("the longest exposure: min(lasers' gate, the sun's cap)", "s"),
    "sun_e_per_s": ("sunlight on the brightest pixel a spot can fall on, both bands", "e-/s"),
    "sun_e": ("that pixel's sunlight at the cap, each exposure", "e-"),
    "threshold_dn": ("the Pixel Intensity Threshold over that pixel's noise", "DN"),
    "blur_radius_px": ("the lens's blur: the defocus disc and the diffraction as one disc", "px"),
    "spot_e": ("the dimmest reflector's spot total at full power and the cap", "e-"),
    "peak_e_worst": ("its brightest pixel, the spot on a pixel corner", "e-"),
    "peak_e_best": ("its brightest pixel, the spot on a pixel centre", "e-"),
    "peak_e_mean": ("its brightest pixel, averaged over the spot's pixel phase", "e-"),
    "peak_fraction_worst": ("the brightest pixel's share, corner phase", "1"),
    "peak_fraction_best": ("the brightest pixel's share, centre phase", "1"),
    "spot_radius_px": ("the lit area's equal-area disc, imaged", "px"),
    "snr": ("the peak's SNR in the difference image (the phase of attrs['phase'])", "1"),
    "margin": ("the peak over the threshold (the phase of attrs['phase'])", "1"),
    "companion_margin": (
        "the SRT pattern's brightest pixel over companion_factor x threshold (attrs['phase'])",
        "1",
    ),
    "srt_pattern_peak_e_worst": ("the SRT pattern's brightest pixel, worst phase", "e-"),
    "srt_pattern_peak_e_best": ("the SRT pattern's brightest pixel, best phase", "e-"),
    "srt_pattern_peak_e_mean": ("the SRT pattern's brightest pixel, mean over the phase", "e-"),
    "saturated": (
        "the brightest reflector's best-phase peak and the sun exceed the full well",
        "bool",
    ),
    "acquired": ("margin >= 1 (the LRT: and companion_margin >= 1)", "bool"),
    "tracked": ("margin >= 1", "bool"),
    "searched": ("the flight software searches the target there (targets_to_search)", "bool"),
    "srt_separation_px": ("the closest two SRT reflectors' images, apart", "px"),
    "srt_spot_diameter_px": ("2 (spot radius + blur radius) of the SRT", "px"),
    "srt_merged": ("SRT spots within a pixel of each other", "bool"),
    "min_acquired_range_m": ("the near edge of the acquired ranges", "m"),
    "max_acquired_range_m": ("the far edge of the acquired ranges from the near edge", "m"),
    "min_tracked_range_m": ("the near edge of the tracked ranges", "m"),
    "max_tracked_range_m": ("the far edge of the tracked ranges from the near edge", "m"),
}


def envelope(
    sensor,
    *,
    ranges_m=DEFAULT_RANGES_M,
    tilt_deg=15.0,
    tilt_azimuth_deg=0.0,
    sun_incidence_deg=0.0,
    vary=None,
    criteria=None,
    plate_reflectance=None,
    face="mli",
    full_well_fraction=FULL_WELL_FRACTION,
    phase="worst",
):
    """The sensor's envelope per range and target, analytic (module docstring).

    Per range: the dimmest reflector's spot electrons at full laser power and at the
    exposure cap, at ``tilt_deg`` (``tilt_azimuth_deg`` 0: toward the laser's side, the
    worst); its peak pixel at the worst and best pixel phase; the SNR of the worst
    phase's peak in the difference image,
    ``N / sqrt(2 read^2 + 2 dark t + 2 sun_e + N + 2 / (12 gain^2))``; its margin
    ``N gain / threshold``; the companion margin ``N_srt gain / (companion_factor
    threshold)``; acquired (SRT: margin >= 1; LRT: its margin and the companion margin >= 1)
    and tracked (margin >= 1); and the interval of each from its near edge.

    Parameters
    ----------
    sensor : SensorDescription
        The sensor (``avgsim.sim.description``: ``shipped_sensor``, ``load_sensor``).
    ranges_m : (n,) array_like
        The range grid, increasing, metres (default ``DEFAULT_RANGES_M``).
    tilt_deg : float
        The targets' tilt from the line of sight, degrees (0 to 60).
    tilt_azimuth_deg : float
        Its direction from the laser's side, about the line of sight, degrees.
    sun_incidence_deg : float
        The sun's angle from the plates' normal, degrees (0: the worst; 90: no sun).
    vary : (str, sequence of float), optional
        ``(key, values)``: the envelope for each value of a key of ``VARY_KEYS``.
    criteria : OctCriteria, optional
        ``threshold_k``, ``min_threshold_dn`` and ``companion_factor`` (the OCT's).
    plate_reflectance : dict of float to float, optional
        The plates' reflectance per band (nm: 0-1); default the black plate's.
    face : str
        The spacecraft face behind the plates (``scenes.MATERIALS``, the OCT's default
        scene's "mli"), or "none": where a target's plate is narrower than the reach of its
        spots (``face_fraction``), the face's sunlight (``face_sun_e_per_s``) enters the
        cap and the threshold.
    full_well_fraction : float
        The exposure cap keeps the brightest pixel a spot can fall on below this fraction
        of the full well.
    phase : {"worst", "mean"}
        The spots' sub-pixel phase the margins, the SNR and the limits are made at: the
        worst (a corner: what every attitude is sure of) or the mean over the phase (a
        random attitude's typical case; ``mean_peak_fraction``, ``pattern_peak``).

    Returns
    -------
    xarray.Dataset
        Dimensions ``value`` (with ``vary``), ``range_m`` and ``role`` ("srt", "lrt");
        each variable's ``long_name`` and ``units`` say what it is (docs/envelope.md).

    Raises
    ------
    ValueError
        For an unknown key (listing the keys), a value out of its bounds, or a bad grid.

    Examples
    --------
    >>> from avgsim.sim.description import shipped_sensor
    >>> ds = envelope(shipped_sensor("oe"), ranges_m=[10.0, 100.0])
    >>> ds["margin"].dims, bool(ds["acquired"].sel(range_m=10.0, role="srt"))
    (('range_m', 'role'), True)
    """
    import xarray as xr

    r = _check_ranges(ranges_m)
    criteria = OctCriteria() if criteria is None else criteria
    for name, v, lo, hi in (
        ("tilt_deg", tilt_deg, 0.0, 60.0),
        ("tilt_azimuth_deg", tilt_azimuth_deg, -360.0, 360.0),
        ("sun_incidence_deg", sun_incidence_deg, 0.0, 90.0),
        ("full_well_fraction", full_well_fraction, 1e-6, 1.0),
    ):
        try:
            ok = math.isfinite(float(v)) and lo <= float(v) <= hi
        except (TypeError, ValueError):
            ok = False
        if not ok:
            raise ValueError(f"envelope(): {name} is {v!r}; expected {lo:g} to {hi:g}")
    if phase not in ("worst", "mean"):
        raise ValueError(f"envelope(): phase is {phase!r}; expected 'worst' or 'mean'")
    if plate_reflectance is not None:
        _check_reflectance("envelope", plate_reflectance, BANDS_NM)
    if face != "none" and face not in MATERIALS:
        raise ValueError(
            f"envelope(): face is {face!r}; expected 'none' or one of {sorted(MATERIALS)}"
        )
    if vary is None:
        cases = [(sensor, plate_reflectance)]
        key, values = None, None
    else:
        key, values = _checked_vary(vary)
        cases = [vary_sensor(sensor, key, v, plate_reflectance=plate_reflectance) for v in values]
    kw = dict(
        tilt=math.radians(tilt_deg),
        tilt_azimuth=math.radians(tilt_azimuth_deg),
        incidence_deg=float(sun_incidence_deg),
        criteria=criteria,
        full_well_fraction=float(full_well_fraction),
        phase=phase,
    )
    parts = [_one(s, p, face, r, **kw) for s, p in cases]
    data = {}
    for name, (dims, _) in parts[0].items():
        stacked = np.stack([np.asarray(part[name][1]) for part in parts])
        dims = ("value", *dims)
        if key is None:
            stacked, dims = stacked[0], dims[1:]
        long_name, units = _ATTRS[name]
        data[name] = (dims, stacked, {"long_name": long_name, "units": units})
    coords = {"range_m": ("range_m", r, {"units": "m"}), "role": ("role", list(ROLES))}
    if key is not None:
        what, unit = VARY_KEYS[key][:2]
        coords["value"] = ("value", np.asarray(values, float), {"long_name": f"{key}: {what}",
                                                                "units": unit})  # fmt: skip
    attrs = {
        "sensor": sensor.provenance(),
        "vary_key": key or "",
        "tilt_deg": float(tilt_deg),
        "tilt_azimuth_deg": float(tilt_azimuth_deg),
        "sun_incidence_deg": float(sun_incidence_deg),
        "face": face,
        "phase": phase,
        "full_well_fraction": float(full_well_fraction),
        "criteria": json.dumps({k: getattr(criteria, k) for k in _CRITERIA}),
        "model": "docs/envelope.md: link budget x peak-pixel fraction; diffraction off",
    }
    return xr.Dataset(data, coords=coords, attrs=attrs)


def _checked_vary(vary):
    try:
        key, values = vary
    except (TypeError, ValueError):
        raise ValueError(
            f"envelope(): vary is {vary!r}; expected (key, values), e.g. "
            "('laser.power_w', [1.0, 2.0])"
        ) from None
    if key not in VARY_KEYS:
        raise ValueError(_key_problem(key))
    values = [_check_value(key, v) for v in np.atleast_1d(np.asarray(values, dtype=object))]
    if not values:
        raise ValueError(f"vary: {key} has no values")
    if len(set(values)) != len(values):
        raise ValueError(f"vary: {key} = {values}: values repeat")
    return key, values


def parse_vary(text):
    """``KEY=V1,V2,...`` (the command's ``--vary``) as ``(key, values)``.

    Parameters
    ----------
    text : str
        A key of ``VARY_KEYS``, ``=``, and comma-separated numbers in its unit.

    Returns
    -------
    key : str
        The key.
    values : tuple of float
        Its values, distinct, each within the key's bounds.

    Raises
    ------
    ValueError
        Naming the key and listing the known ones, or naming the bad value.

    Examples
    --------
    >>> parse_vary("laser.power_w=1,2,4")
    ('laser.power_w', (1.0, 2.0, 4.0))
    """
    key, sep, rest = str(text).partition("=")
    key = key.strip()
    if not sep:
        raise ValueError(
            f"vary: {text!r} is not KEY=V1,V2,...; the keys are {', '.join(VARY_KEYS)}"
        )
    if key not in VARY_KEYS:
        raise ValueError(_key_problem(key))
    items = [v.strip() for v in rest.split(",")]
    if not rest.strip() or any(not v for v in items):
        raise ValueError(f"vary: {key} = {rest!r}; expected numbers separated by commas")
    key, values = _checked_vary((key, items))
    return key, tuple(values)


def parse_ranges(text):
    """``FIRST:LAST:N`` (N ranges geometrically spaced) or comma-separated ranges, metres.

    Parameters
    ----------
    text : str
        The command's ``--ranges``.

    Returns
    -------
    (n,) ndarray
        Increasing ranges, metres.

    Raises
    ------
    ValueError
        For anything else (not numbers, not increasing, not > 0, N below 2 or above 10000).

    Examples
    --------
    >>> parse_ranges("1:100:3").tolist()
    [1.0, 10.0, 100.0]
    """
    text = str(text).strip()
    try:
        if ":" in text:
            first, last, n = text.split(":")
            first, last, n = float(first), float(last), int(n)
            if not (0 < first < last and math.isfinite(last) and 2 <= n <= 10_000):
                raise ValueError
            return np.geomspace(first, last, n)
        values = np.array([float(v) for v in text.split(",")])
    except ValueError:
        raise ValueError(
            f"ranges: {text!r}; expected FIRST:LAST:N (0 < FIRST < LAST, 2 <= N <= 10000, "
            "geometric) or increasing ranges in metres separated by commas"
        ) from None
    return _check_ranges(values)


# -- outputs ----------------------------------------------------------------------------------


def _values(ds):
    """``[(label, dataset of one value)]``: one entry without a ``value`` dimension."""
    if "value" not in ds.dims:
        return [("", ds)]
    return [(f"{float(v):g}", ds.sel(value=v)) for v in ds["value"].values]


def _fmt(x, digits=3):
    x = float(x)
    if not math.isfinite(x):
        return "-"
    return f"{x:.{digits}g}"


def envelope_table(ds):
    """The envelope as Markdown: the limits per value, then the decimated ranges.

    Parameters
    ----------
    ds : xarray.Dataset
        ``envelope``'s result.

    Returns
    -------
    str
        Two tables: per value, the exposure cap, threshold and the acquired and tracked
        intervals; per value and range (the grid's nearest to ``TABLE_RANGES_M`` and the
        far edges of the intervals), the spot, peak pixel (worst phase), margins and SNR.
    """
    key = ds.attrs.get("vary_key", "")
    head = [key] if key else []
    r = ds["range_m"].values
    mean = ds.attrs.get("phase", "worst") == "mean"
    phase_text = "the mean over the pixel phase" if mean else "the worst pixel phase (a corner)"
    lines = [
        f"Envelope: {ds.attrs['sensor']}",
        "",
        f"Tilt {ds.attrs['tilt_deg']:g} deg toward the laser's side, sun at "
        f"{ds.attrs['sun_incidence_deg']:g} deg from the plates' normal (face: "
        f"{ds.attrs.get('face', 'mli')}), full laser power, the exposure at its cap; peaks at "
        + phase_text
        + "; sun e- on the brightest pixel a spot can fall on.",
        "",
        "| " + " | ".join([*head, "SRT acquired (m)", "LRT acquired (m)", "SRT tracked (m)",
                          "LRT tracked (m)"]) + " |",
    ]  # fmt: skip
    lines.append("|" + "---|" * (len(head) + 4))
    for label, d in _values(ds):
        cells = [label] if key else []
        for what in ("acquired", "tracked"):
            for role in ROLES:
                near = d[f"min_{what}_range_m"].sel(role=role)
                far = d[f"max_{what}_range_m"].sel(role=role)
                cells.append(f"{_fmt(near)}-{_fmt(far)}" if np.isfinite(near) else "never")
        # the columns run SRT acquired, LRT acquired, SRT tracked, LRT tracked
        lines.append("| " + " | ".join(cells) + " |")
    lines += [
        "",
        "| " + " | ".join([*head, "range (m)", "searched", "cap (ms)", "sun e-", "face share",
                          "threshold (DN)", "SRT e-", "SRT peak e-", "SRT margin", "LRT e-",
                          "LRT peak e-", "LRT margin", "companion", "SRT SNR", "LRT SNR",
                          "SRT sep / spot (px)"]) + " |",
    ]  # fmt: skip
    lines.append("|" + "---|" * (len(head) + 16))
    log_r = np.log(r)
    for label, d in _values(ds):
        picks = {int(np.argmin(np.abs(log_r - math.log(x)))) for x in TABLE_RANGES_M
                 if r[0] * 0.9 <= x <= r[-1] * 1.1}  # fmt: skip
        for name in ("max_acquired_range_m", "max_tracked_range_m"):
            for far in d[name].values:
                if np.isfinite(far):
                    picks.add(int(np.argmin(np.abs(r - far))))
        for i in sorted(picks):
            x = d.isel(range_m=i)
            searched = "+".join(role.upper() for role in ROLES if x["searched"].sel(role=role))
            cells = [label] if key else []
            cells += [_fmt(r[i]), searched or "-", _fmt(1e3 * x["exposure_cap_s"]),
                      _fmt(x["sun_e"]), f"{float(x['face_share']):.2f}",
                      _fmt(x["threshold_dn"])]  # fmt: skip
            for role in ROLES:
                y = x.sel(role=role)
                peak = y["peak_e_mean"] if mean else y["peak_e_worst"]
                cells += [_fmt(y["spot_e"]), _fmt(peak), _fmt(y["margin"])]
            cells += [_fmt(x["companion_margin"])]
            cells += [_fmt(x["snr"].sel(role=role)) for role in ROLES]
            cells += [f"{_fmt(x['srt_separation_px'])} / {_fmt(x['srt_spot_diameter_px'])}"]
            lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def plot_envelope(ds, path):
    """The envelope's plot (PNG, matplotlib's Agg backend).

    Left: the margin vs range per target, one curve per value (solid SRT, dashed LRT,
    dotted the companion margin), with the threshold (margin 1). Right: the far edge of
    the acquired (and tracked) ranges vs the varied value, or, without a ``value``
    dimension, the worst- and best-phase peak electrons vs range with the threshold.

    Parameters
    ----------
    ds : xarray.Dataset
        ``envelope``'s result.
    path : str or path-like
        The PNG written.

    Returns
    -------
    Path
        ``path``.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    key = ds.attrs.get("vary_key", "")
    r = ds["range_m"].values
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(11, 4.5), layout="constrained")
    values = _values(ds)
    for k, (label, d) in enumerate(values):
        colour = f"C{k % 10}"
        suffix = f" ({key} {label})" if key else ""
        for role, style in (("srt", "-"), ("lrt", "--")):
            m = d["margin"].sel(role=role).values
            a1.plot(r, np.where(m > 0, m, np.nan), style, color=colour,
                    label=f"{role.upper()}{suffix}")  # fmt: skip
        c = d["companion_margin"].values
        a1.plot(r, np.where(c > 0, c, np.nan), ":", color=colour, lw=1,
                label=f"companion{suffix}" if k == 0 or not key else None)  # fmt: skip
    a1.axhline(1.0, color="k", lw=0.8)
    a1.set(xscale="log", yscale="log", xlabel="range (m)", ylabel="peak / threshold",
           title="Margin (worst pixel phase)")  # fmt: skip
    a1.set_ylim(bottom=0.1)
    a1.legend(fontsize=7, ncol=1 + (len(values) > 3))
    if key:
        x = ds["value"].values
        for role, style in (("srt", "o-"), ("lrt", "s--")):
            a2.plot(x, ds["max_acquired_range_m"].sel(role=role), style,
                    label=f"{role.upper()} acquired")  # fmt: skip
            a2.plot(x, ds["max_tracked_range_m"].sel(role=role), style, alpha=0.4,
                    label=f"{role.upper()} tracked")  # fmt: skip
        unit = ds["value"].attrs.get("units", "")
        a2.set(xlabel=f"{key}" + (f" ({unit})" if unit else ""), ylabel="largest range (m)",
               title="Envelope vs " + key)  # fmt: skip
        if x.min() > 0 and x.max() / x.min() > 10:
            a2.set_xscale("log")
        a2.legend(fontsize=8)
    else:
        for role, colour in (("srt", "C0"), ("lrt", "C1")):
            a2.plot(r, ds["peak_e_worst"].sel(role=role), "-", color=colour,
                    label=f"{role.upper()} peak, corner")  # fmt: skip
            a2.plot(r, ds["peak_e_best"].sel(role=role), ":", color=colour,
                    label=f"{role.upper()} peak, centre")  # fmt: skip
        a2.set(xscale="log", yscale="log", xlabel="range (m)", ylabel="electrons",
               title="Peak pixel at full power and the cap")  # fmt: skip
        a2.legend(fontsize=8)
    save_figure(fig, path, dpi=110)
    plt.close(fig)
    return Path(path)


def write_envelope(ds, out, *, sensor=None):
    """Write the envelope into a folder: ``envelope.nc`` (NetCDF, h5netcdf),
    ``envelope.md`` (``envelope_table``), ``envelope.png`` (``plot_envelope``) and, given
    the sensor, ``sensor.toml``.

    Parameters
    ----------
    ds : xarray.Dataset
        ``envelope``'s result.
    out : str or path-like
        The folder (it must exist).
    sensor : SensorDescription, optional
        Written as ``sensor.toml`` (``SensorDescription.write``).

    Returns
    -------
    list of Path
        The files written.
    """
    out = Path(out)
    stamped = ds.assign_attrs(created=time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()))
    nc = out / "envelope.nc"
    tmp = nc.with_name(nc.name + ".part")
    stamped.to_netcdf(tmp, engine="h5netcdf")
    tmp.replace(nc)
    md = out / "envelope.md"
    write_text(md, envelope_table(ds))
    paths = [nc, md, plot_envelope(ds, out / "envelope.png")]
    if sensor is not None:
        sensor.write(out, ["avgsim envelope: the sensor description of this envelope"])
        paths.append(out / "sensor.toml")
    return paths


# -- checked against renders --------------------------------------------------------------


def _lit_centre_sensor(cube, p_face_sensor, v_axis_sensor):
    """Where a cube's lit area is centred, sensor frame, m: its vertex projected onto the
    window plane along the camera's ray refracted into the cube (the active area is
    symmetric about that point)."""
    n = cube.n_glass
    view = p_face_sensor / np.linalg.norm(p_face_sensor)  # camera to cube
    cos_i = -float(view @ v_axis_sensor)  # axis points out of the cube, toward the sensor
    cos_t = math.sqrt(1.0 - (1.0 - cos_i**2) / n**2)
    inside = view / n + (cos_i / n - cos_t) * v_axis_sensor  # refracted, unit
    vertex = p_face_sensor - v_axis_sensor * cube.depth
    s = cube.depth / float(-(inside @ v_axis_sensor))  # window plane from the vertex
    return vertex - inside * s


def _incidence(p_face_sensor, v_axis_sensor, laser_offset_sensor):
    """A cube's incidence seen from the camera (radians from its axis) and the direction of
    its tilt about the line of sight from the laser's side (radians, 0 to pi): the link
    budget's ``tilt`` and ``tilt_azimuth`` for a reflector off the boresight."""
    view = p_face_sensor / np.linalg.norm(p_face_sensor)
    cos_i = float(np.clip(-view @ v_axis_sensor, -1.0, 1.0))
    tilt_dir = v_axis_sensor + cos_i * view  # the axis across the line of sight
    side = laser_offset_sensor - (laser_offset_sensor @ view) * view
    n1, n2 = np.linalg.norm(tilt_dir), np.linalg.norm(side)
    if n1 < 1e-12 or n2 < 1e-12:
        return math.acos(cos_i), 0.0
    return math.acos(cos_i), math.acos(float(np.clip(tilt_dir @ side / (n1 * n2), -1.0, 1.0)))


def render_point(
    sensor,
    range_m,
    *,
    tilt_deg=15.0,
    tilt_azimuth_deg=0.0,
    sun_incidence_deg=0.0,
    spp=2,
    seed=1,
    spot_rel_error=0.02,
):
    """One pose rendered with Mitsuba and measured: each reflector's spot and the plate.

    The two targets on their black plates (no spacecraft face: only the plates are
    sunlit), on the boresight at ``range_m``, tilted by ``tilt_deg`` toward the laser's
    side (``tilt_azimuth_deg`` from it), the sun ``sun_incidence_deg`` from the plates'
    normal; ``render.render_layers`` with adaptive spots, the calls
    ``calibration.tasks.oct_signal`` makes, the layers turned to electrons by
    ``ImagerModel.signal_electrons``. Each spot is measured over the pixels whose centres
    lie within its aperture's image, the defocus and a pixel of its lit area's centre.

    Parameters
    ----------
    sensor : SensorDescription
        The sensor and its targets.
    range_m : float
        Metres.
    tilt_deg, tilt_azimuth_deg, sun_incidence_deg : float
        Degrees, as in ``envelope``.
    spp : int
        Rays per pixel away from the spots.
    seed : int
        Render seed.
    spot_rel_error : float
        The spot totals' relative render noise the adaptive sampling stops at.

    Returns
    -------
    dict
        ``reflectors``: a list of dicts per reflector in the frame (``role``, ``name``,
        ``index``, ``range_m``, ``incidence_rad`` and ``incidence_azimuth_rad`` (its
        tilt from the line of sight to it, and that tilt's direction from the laser's
        side), ``peak_e_per_j`` and ``total_e_per_j`` (electrons per joule of 850 nm laser
        energy), ``centre_px`` (its lit area's centre, ``(x, y)``, pixels), ``reach_px``
        (the radius measured) and ``merged`` (a neighbour's light inside it));
        ``plate_sun_e_per_s`` (the brightest plate pixel outside the spots, both bands,
        electrons per second, the pixel solid angle's fall-off off the boresight taken
        out: the on-axis pixel's).
    """
    from avgsim.calibration.tasks import scene_electrons
    from avgsim.render import use_variant
    from avgsim.sim.config import ApproachConfig
    from avgsim.sim.truth import reflector_images

    use_variant()
    laser = sensor.lasers[_BAND_FG]
    _, toward = _laser_offset_m(laser)
    laser_offset = np.array([0.0, *laser.offset_m[1:]], float)
    R = _R_sensor_target(math.radians(tilt_deg), toward + math.radians(tilt_azimuth_deg))
    t = np.array([float(range_m), 0.0, 0.0])
    cfg = ApproachConfig(
        face="none",
        plate="black",
        sun=True,
        sun_phase_deg=sun_incidence_deg,
        spp=int(spp),
        seed=int(seed),
    )
    camera = sensor.camera
    w, h = camera.imagersize
    boxes = {}  # one per reflector in the frame: its image radius + 3 px, as spot_boxes
    for role in ROLES:
        x, y, r_px = reflector_images(sensor, role, R, t)
        m = int(np.ceil(r_px)) + 3
        boxes[role] = [
            (k, (int(np.floor(xi)) - m, int(np.floor(yi)) - m, int(np.ceil(xi)) + m,
                 int(np.ceil(yi)) + m))
            for k, (xi, yi) in enumerate(zip(x, y, strict=True))
            if m <= xi < w - m and m <= yi < h - m
        ]  # fmt: skip
    spots = [box for role in ROLES for _, box in boxes[role]]
    e = scene_electrons(sensor, cfg, R, t, spots, spot_rel_error=spot_rel_error)
    reflectors = []
    v_axis = R @ np.array([-1.0, 0.0, 0.0])  # the cubes face the sensor
    mask = np.ones(camera.imagersize[::-1], bool)
    for role in ROLES:
        optics = sensor.targets[role]
        cubes = _reflector_cubes(optics)
        for k, (x0, y0, x1, y1) in boxes[role]:
            mask[max(y0 - 3, 0) : y1 + 4, max(x0 - 3, 0) : x1 + 4] = False
            p_face = R @ optics.target.p_target[k] + t
            range_k = float(np.linalg.norm(p_face))
            centre = camera.project(_lit_centre_sensor(cubes[k], p_face, v_axis))
            incidence, azimuth = _incidence(p_face, v_axis, laser_offset)
            # the pixels whose centres lie within the aperture's image, the blur and a
            # pixel of the lit centre: this spot's, not a neighbour's
            reach = optics.target.image_radius_px(camera.fl, range_k)
            reach += float(spot_blur_px(camera, range_k)) + 1.0
            yy, xx = np.mgrid[y0 : y1 + 1, x0 : x1 + 1]
            near = np.hypot(xx - centre[0], yy - centre[1]) <= reach
            spot = e["laser.850"][y0 : y1 + 1, x0 : x1 + 1][near]
            reflectors.append(
                {
                    "role": role,
                    "name": optics.target.names[k],
                    "index": k,
                    "range_m": range_k,
                    "incidence_rad": incidence,
                    "incidence_azimuth_rad": azimuth,
                    "peak_e_per_j": float(spot.max()) if spot.size else math.nan,
                    "total_e_per_j": float(spot.sum(dtype=np.float64)),
                    "centre_px": (float(centre[0]), float(centre[1])),
                    "reach_px": reach,
                }
            )
    # the sunlit plate as the on-axis pixel would see it (the solid angle's fall-off off
    # the boresight taken out), both bands
    omega = camera.pixel_solid_angles()
    sun = sum(e[f"sun.{b:g}"] for b in BANDS_NM) * (1.0 / camera.fl**2 / omega)
    plate = sun[mask & (sun > 0)]
    for ref in reflectors:  # two spots whose lights meet in the disc measured
        others = [o for o in reflectors if o["role"] == ref["role"] and o is not ref]
        ref["merged"] = any(
            math.dist(ref["centre_px"], o["centre_px"]) < ref["reach_px"] + o["reach_px"] - 1.0
            for o in others
        )
    return {
        "reflectors": reflectors,
        # a pixel wholly on a plate: the brightest (the others are the plates' edges)
        "plate_sun_e_per_s": float(plate.max()) if plate.size else math.nan,
    }


def check_envelope(
    sensor,
    ranges_m=(10.0, 30.0, 100.0),
    *,
    tilt_deg=15.0,
    tilt_azimuth_deg=0.0,
    sun_incidence_deg=0.0,
    spp=2,
    seed=1,
    spot_rel_error=0.02,
):
    """The analytic model against renders (``render_point``) at a few ranges.

    Per reflector: the rendered spot total and brightest pixel (electrons per joule)
    against the link budget and the link budget times ``pixel_fraction`` at the
    reflector's phase (its lit area's centre), both at its own incidence (off the
    boresight it differs from the tilt); per range, the plate's sunlight against
    ``plate_sun_e_per_s``.

    Parameters
    ----------
    sensor : SensorDescription
        The sensor.
    ranges_m : sequence of float
        Metres.
    tilt_deg, tilt_azimuth_deg, sun_incidence_deg : float
        Degrees, as in ``envelope``.
    spp, seed, spot_rel_error
        As in ``render_point``.

    Returns
    -------
    list of dict
        One per reflector in the frame and range: ``range_m``, ``role``, ``name``,
        ``total_ratio`` and ``peak_ratio`` (analytic over rendered), ``phase_px`` (the
        centre's offset from its pixel's centre), ``fraction`` (the predicted peak share),
        ``merged`` (a neighbour's spot overlaps: its ratios measure both) and
        ``sun_ratio`` (the plate's, the same for every reflector of a range).
    """
    laser = sensor.lasers[_BAND_FG]
    offset, _ = _laser_offset_m(laser)
    cam, im = sensor.camera, sensor.imager
    sun = plate_sun_e_per_s(sensor, incidence_deg=sun_incidence_deg)
    rows = []
    for r in ranges_m:
        got = render_point(
            sensor,
            r,
            tilt_deg=tilt_deg,
            tilt_azimuth_deg=tilt_azimuth_deg,
            sun_incidence_deg=sun_incidence_deg,
            spp=spp,
            seed=seed,
            spot_rel_error=spot_rel_error,
        )
        for ref in got["reflectors"]:
            optics = sensor.targets[ref["role"]]
            cube = _reflector_cubes(optics)[ref["index"]]
            budget = LinkBudget(
                cube, cam, im, laser_divergence=float(laser.divergence_rad), laser_offset=offset
            )
            incidence = ref["incidence_rad"]  # off the boresight, not quite the tilt
            total = float(
                budget.electrons(
                    ref["range_m"], incidence, ref["incidence_azimuth_rad"], power=1.0,
                    exposure=1.0, band_nm=_BAND_FG,
                )
            )  # fmt: skip
            q = np.asarray(ref["centre_px"])
            phase = q - np.round(q)
            a = spot_radius_px(optics.target, cube, cam.fl, ref["range_m"], incidence)
            b = blur_radius_px(cam, ref["range_m"])
            fraction = float(pixel_fraction(a, b, phase, sigma_px=cam.blur_sigma_px(_BAND_FG)))
            rows.append(
                {
                    "range_m": float(r),
                    "role": ref["role"],
                    "name": ref["name"],
                    "total_ratio": total / ref["total_e_per_j"],
                    "peak_ratio": total * fraction / ref["peak_e_per_j"],
                    "phase_px": (float(phase[0]), float(phase[1])),
                    "fraction": fraction,
                    "merged": ref["merged"],
                    "sun_ratio": sun / got["plate_sun_e_per_s"],
                }
            )
    return rows


def check_table(rows):
    """``check_envelope``'s rows as Markdown.

    Parameters
    ----------
    rows : list of dict
        ``check_envelope``'s result.

    Returns
    -------
    str
        One row per reflector and range: the phase, the predicted peak share, and the
        analytic / rendered ratios of the spot total, the peak pixel and the plate's sun
        (spots a neighbour's overlaps marked "merged"), then the worst ratio of each over
        the spots that are not merged.
    """
    lines = [
        "| range (m) | reflector | phase (px) | peak share | total ratio | peak ratio | "
        "plate sun ratio |",
        "|---|---|---|---|---|---|---|",
    ]
    for row in rows:
        px, py = row["phase_px"]
        name = row["name"] + (" (merged)" if row["merged"] else "")
        lines.append(
            f"| {row['range_m']:g} | {name} | ({px:+.2f}, {py:+.2f}) | "
            f"{row['fraction']:.3f} | {row['total_ratio']:.3f} | {row['peak_ratio']:.3f} | "
            f"{row['sun_ratio']:.4f} |"
        )
    worst = check_worst(rows)
    lines += [
        "",
        "Worst analytic / rendered, spots not merged: "
        + ", ".join(f"{k} {v:.3f}" for k, v in worst.items()),
    ]
    unmeasured = sorted({row["range_m"] for row in rows if not np.isfinite(row["sun_ratio"])})
    if unmeasured:
        lines.append(
            "The plate's sun was not measured at "
            + ", ".join(f"{r:g}" for r in unmeasured)
            + " m (no plate pixel clear of the spots): its worst is over the other ranges."
        )
    return "\n".join(lines) + "\n"


def check_worst(rows):
    """The ratios of ``check_envelope`` farthest from 1, over the spots not merged.

    Parameters
    ----------
    rows : list of dict
        ``check_envelope``'s result.

    Returns
    -------
    dict of str to float
        ``{"total": r, "peak": r, "plate sun": r}``: each the ratio with the largest
        ``|log(ratio)|`` (NaN where no spot stands alone).
    """
    out = {}
    clean = [row for row in rows if not row["merged"]]
    for name, key in (("total", "total_ratio"), ("peak", "peak_ratio"), ("plate sun", "sun_ratio")):
        values = [row[key] for row in (clean if key != "sun_ratio" else rows)]
        values = [v for v in values if np.isfinite(v) and v > 0]
        out[name] = max(values, key=lambda v: abs(math.log(v))) if values else math.nan
    return out
