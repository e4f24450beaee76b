"""Analytic link budget of a corner-cube reflector: laser -> cube -> camera (docs/link-budget.md).

The closed form the renders are checked against, and the tool to design targets with.
Geometry is that of ``avgsim.scenes.single_reflector(cube, range_m, tilt, tilt_azimuth)``:
the cube's front-face centre at the origin, its axis tilted by ``tilt`` from the line of
sight (world +Z, toward the sensor) toward the azimuth ``tilt_azimuth`` about it, the cube
placed by ``cube_to_world(axis)`` (roll 0); the sensor at ``range_m`` on +Z looking down,
the laser ``laser_offset`` metres from the camera along the sensor's +Y axis (world +X).
Every function broadcasts over range, tilt and tilt azimuth arrays.

The model
---------
Laser: a top-hat beam of power P and half-angle theta_L, so the irradiance normal to the
beam at range D is ``E = P / (pi (D theta_L)^2)`` (what ``scenes.laser_radiance`` is built
for; the renderer's default theta_L is 0.14 rad).

Throughput rho: the product of

- the front face's unpolarised Fresnel transmittance squared, in at theta and out at
  theta_r (equal), for a solid cube (1 for a hollow one);
- ``window_transmittance^2`` (the filter, crossed twice);
- the three mirror reflectances at the faces' incidence cosines ``|d_i|``, d the internal
  direction (refracted at the front face, index n) in the cube frame, whose faces are the
  coordinate planes: ``"solid_tir"``: 1 while total internal reflection holds at all three
  (``scenes.tir_holds``), else the dielectric Fresnel reflectance (glass to vacuum) at each;
  ``"hollow"`` / ``"solid_metal"``: the unpolarised Fresnel reflectance of the metal
  (``optics.spectra.metal_ior``) relative to the outside medium (1, or the glass);
  ``metal=None``: 1.

Active area: the overlap ``Ov = circle(+d) & circle(-d)`` of radius R in the window plane,
``|d| = L tan(theta_r)`` along the tilt direction, ``theta_r = asin(sin(theta) / n)``;
seen along the beam its area is ``effective_area_fraction(theta, n) pi R^2``.

With a lens (k = ``cube.lobe_scale`` > 0): the return is uniform over ``k Ov`` in the
window plane's tangential direction cosines, with intensity
``I = E rho g cos^2(theta) / k^2`` (W/sr), ``g = cube.lobe_gain = (1 + 2 L / (n |f|))^-2``
the part of the light the stop lets back out (the lens walks rays entering near the rim
outward, onto the mount). A source at distance D sees the return spread over
``(2 + D k) Ov``, so the irradiance at the camera is

    E_cam = E rho g cos^2(theta) / (2 + D k)^2

while ``w = (b_par cos(theta), b_perp) / (2 + D k)`` lies in Ov, and 0 outside. ``b`` is
the camera's offset from the laser (``b_par`` along the tilt direction), so its direction
from the cube is ``b / D`` off the laser's. This is the renderer's lobe
(``avgsim.render.retrolobe``, scale ``k + 2 / D`` in direction cosines), and it conserves
the returned power; docs/link-budget.md lists what it leaves out. The footprint's
``D^-2`` (near) regime turns into ``D^-4`` (far) at ``transition_range = 2 / k``.

Without a lens (k = 0): beyond ``D_F = (2 R)^2 / lambda`` (``fraunhofer_range``) the
Fraunhofer far field of the effective pupil, ``I(alpha) = E rho |FT pupil|^2 / lambda^2``
(``optics.diffraction.far_field`` of ``cube_pupil``, interpolated at the camera's
angle ``alpha = b / D``; on axis ``E sigma / (4 pi)``), and ``E_cam = I / D^2``. Closer, the
geometric footprint: each returned ray is its incoming ray displaced by twice the exit
point's offset, so the return fills the beam-projected overlap doubled, and

    E_cam = E rho / 4

while ``(b_par / cos(theta), b_perp) / 2`` lies in Ov, 0 outside. The Fresnel regime
around D_F is not modelled: the switch there is abrupt.

Electrons per spot, band lambda, exposure t:
``N = E_cam A_pupil tau(lambda) QE(lambda) t / (h c / lambda)``.

Units: SI (metres, radians, watts, seconds), wavelengths in nm (docs/conventions.md).
"""

from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from scipy.interpolate import RectBivariateSpline
from scipy.optimize import brentq

from avgsim.optics.diffraction import cube_pupil, far_field
from avgsim.optics.spectra import metal_ior, photon_energy, qe
from avgsim.scenes.cornercube import LASER_DIVERGENCE_RAD, LASER_OFFSET_M, CornerCube, tir_holds
from avgsim.validation import check_finite

__all__ = [
    "LASER_DIVERGENCE",
    "LASER_OFFSET",
    "LensDesign",
    "LinkBudget",
    "design_lens",
    "face_cosines",
    "fraunhofer_range",
    "laser_irradiance",
    "return_irradiance",
    "spot_electrons",
    "throughput",
    "transition_range",
]

LASER_DIVERGENCE = LASER_DIVERGENCE_RAD  # rad, half-angle, as render_layers has it
LASER_OFFSET = float(np.linalg.norm(LASER_OFFSET_M))  # m, the laser from the camera
_AXIS = np.ones(3) / np.sqrt(3.0)  # the cube axis in the cube frame
# Far-field sampling of a cube without a lens: cells across the aperture, zero padding
# (angular spacing lambda / (2 R pad)), bicubic interpolation between samples.
_FF_GRID = 64
_FF_PAD = 8
_MAX_DIVERGENCE = 0.2999  # rad: CornerCube.with_divergence's paraxial limit is 0.3


# -- checks ---------------------------------------------------------------------------------


def _check_cube(func, cube):
    if not isinstance(cube, CornerCube):
        raise TypeError(
            f"{func}(): cube is {type(cube).__name__}; expected an avgsim.scenes.CornerCube"
        )
    if cube.aperture != "circular":
        raise ValueError(
            f"{func}(): cube.aperture is {cube.aperture!r}; the link budget models the "
            "circular aperture only (CornerCube(aperture='circular'))"
        )
    if cube.dihedral_offset != 0.0:
        raise ValueError(
            f"{func}(): cube.dihedral_offset is {cube.dihedral_offset}; the link budget "
            "models a perfect cube (dihedral_offset=0), not the six-beam return"
        )
    if cube.spread_alpha != 0.0:
        raise ValueError(
            f"{func}(): cube.spread_alpha is {cube.spread_alpha}; surface roughness is not "
            "modelled (give spread_alpha=0; a lens sets the return spread)"
        )


def _check_geometry(func, range_m, tilt, tilt_azimuth):
    """range_m > 0, |tilt| <= pi / 2, finite azimuth; broadcast together (float64)."""
    D = check_finite(func, "range_m", range_m)
    if np.any(D <= 0):
        raise ValueError(
            f"{func}(): range_m is {range_m!r}; expected ranges > 0 m (the sensor-to-cube distance)"
        )
    tilt = check_finite(func, "tilt", tilt)
    if np.any(np.abs(tilt) > np.pi / 2):
        raise ValueError(
            f"{func}(): tilt is {tilt!r}; expected |tilt| <= pi/2 "
            "rad (radians, not degrees: the cube must face the sensor)"
        )
    phi = check_finite(func, "tilt_azimuth", tilt_azimuth)
    try:
        return np.broadcast_arrays(np.asarray(D, float), np.asarray(tilt, float), phi)
    except ValueError:
        raise ValueError(
            f"{func}(): range_m {np.shape(D)}, tilt {np.shape(tilt)} and tilt_azimuth "
            f"{np.shape(phi)} do not broadcast together"
        ) from None


def _check_laser(func, laser_divergence, laser_offset):
    div = float(check_finite(func, "laser_divergence", laser_divergence, positive=True))
    if div >= np.pi / 2:
        raise ValueError(
            f"{func}(): laser_divergence is {laser_divergence!r} rad; expected a half-angle "
            "below pi/2 (0.14 rad by default)"
        )
    b = float(check_finite(func, "laser_offset", laser_offset, nonnegative=True))
    return div, b


def _check_band(func, cube, band_nm):
    if band_nm is None:
        return float(cube.band_nm)
    band = float(check_finite(func, "band_nm", band_nm, positive=True))
    if band != float(cube.band_nm):
        raise ValueError(
            f"{func}(): band_nm is {band} but the cube's optical constants are at "
            f"{cube.band_nm} nm; make the cube at that band "
            f"(dataclasses.replace(cube, band_nm={band}))"
        )
    return band


# -- geometry and throughput ------------------------------------------------------------------


def _incoming_cube(tilt, tilt_azimuth):
    """Direction of the incoming light (world -Z) in the frame of the cube placed by
    ``cube_to_world(axis)``, (..., 3). That rotation is the shortest arc from the cube axis
    a to ``axis``; its inverse, the shortest arc from ``axis`` to a, is applied to -Z by
    Rodrigues' formula."""
    axis = np.stack(
        [
            np.sin(tilt) * np.cos(tilt_azimuth),
            np.sin(tilt) * np.sin(tilt_azimuth),
            np.cos(tilt) * np.ones_like(tilt_azimuth),
        ],
        axis=-1,
    )
    w = np.zeros(axis.shape)
    w[..., 2] = -1.0
    v = np.cross(axis, _AXIS)  # rotation axis times sin(angle)
    c = axis @ _AXIS  # > -1: with |tilt| <= pi/2 the axis has z >= 0, so it is never -a
    vxw = np.cross(v, w)
    return w + vxw + np.cross(v, vxw) / (1.0 + c)[..., None]


def _refract(d, n):
    """Direction inside after refraction at the front face (outward normal a), (..., 3)."""
    if n == 1.0:
        return d
    cos_i = -(d @ _AXIS)[..., None]
    cos_t = np.sqrt(1.0 - (1.0 - cos_i**2) / n**2)
    return d / n + (cos_i / n - cos_t) * _AXIS


def _fresnel(cos_i, m):
    """Unpolarised Fresnel reflectance at incidence cosine ``cos_i`` into a medium of
    relative index ``m`` (real, or complex ``n + ik`` for a metal; m < 1 gives TIR)."""
    cos_i = np.asarray(cos_i, float)
    m2 = complex(m) ** 2
    w = np.sqrt(m2 - (1.0 - cos_i**2) + 0j)  # m cos(theta_t), the decaying branch
    rs = (cos_i - w) / (cos_i + w)
    rp = (m2 * cos_i - w) / (m2 * cos_i + w)
    return 0.5 * (np.abs(rs) ** 2 + np.abs(rp) ** 2)


def face_cosines(cube, tilt, tilt_azimuth=0.0):
    """Incidence cosines of the light on the cube's three faces, ``|d_i|``.

    Parameters
    ----------
    cube : CornerCube
    tilt, tilt_azimuth : (...) array_like
        The cube axis's tilt from the line of sight and its azimuth about it, radians, as
        in ``avgsim.scenes.single_reflector``.

    Returns
    -------
    (..., 3) ndarray
        ``|d_i|`` for the faces in the planes ``x_i = 0`` of the cube frame, d the
        internal direction after refraction at the front face (index ``cube.n_glass``).
        Each reflection flips one component, so the cosines hold for all three bounces.

    Examples
    --------
    >>> from avgsim.scenes import CornerCube
    >>> face_cosines(CornerCube(0.01), 0.0).round(4).tolist()  # 1 / sqrt(3) face-on
    [0.5774, 0.5774, 0.5774]
    """
    _check_cube("face_cosines", cube)
    _, tilt, phi = _check_geometry("face_cosines", 1.0, tilt, tilt_azimuth)
    return np.abs(_refract(_incoming_cube(tilt, phi), cube.n_glass))


def _throughput(cube, tilt, phi):
    n = cube.n_glass
    d = _refract(_incoming_cube(tilt, phi), n)
    cos_f = np.abs(d)
    rho = np.full(tilt.shape, float(cube.window_transmittance) ** 2)
    if cube.kind != "hollow":
        rho = rho * (1.0 - _fresnel(np.cos(tilt), n)) ** 2
    if cube.kind == "solid_tir":
        partial = np.prod(_fresnel(cos_f, 1.0 / n), axis=-1)
        rho = rho * np.where(tir_holds(d, n), 1.0, partial)
    elif cube.metal is not None:
        m = complex(metal_ior(cube.metal, cube.band_nm)) / n
        rho = rho * np.prod(_fresnel(cos_f, m), axis=-1)
    return rho


def throughput(cube, tilt, tilt_azimuth=0.0):
    """Throughput rho of the cube: front face, window (filter) and three mirrors.

    Parameters
    ----------
    cube : CornerCube
    tilt, tilt_azimuth : (...) array_like
        Radians, as in ``avgsim.scenes.single_reflector``.

    Returns
    -------
    (...) ndarray
        rho (0-1): the front face's unpolarised Fresnel transmittance squared (solid
        cubes), ``window_transmittance^2`` and the product of the three mirror reflectances
        (module docstring). The active area is not included.

    Examples
    --------
    >>> from avgsim.scenes import CornerCube
    >>> round(float(throughput(CornerCube(0.01, kind="solid_metal", metal=None), 0.0)), 4)
    0.9331
    """
    _check_cube("throughput", cube)
    _, tilt, phi = _check_geometry("throughput", 1.0, tilt, tilt_azimuth)
    return _throughput(cube, tilt, phi)


def transition_range(cube):
    """Range 2 / k where a lens cube's return turns from D^-2 (near) to D^-4 (far), metres.

    Examples
    --------
    >>> from avgsim.scenes import CornerCube
    >>> cube = CornerCube(0.0095, kind="solid_metal").with_divergence(0.03)
    >>> round(float(transition_range(cube)), 3)  # 2 R / divergence
    0.633
    """
    _check_cube("transition_range", cube)
    if cube.lobe_scale <= 0.0:
        raise ValueError(
            "transition_range(): the cube has no lens (lobe_scale 0); without one the return "
            "turns to the far field at fraunhofer_range(cube) = (2 R)^2 / lambda"
        )
    return 2.0 / cube.lobe_scale


def fraunhofer_range(cube):
    """``(2 R)^2 / lambda``, metres: beyond it a cube without a lens is in the far field.

    Examples
    --------
    >>> from avgsim.scenes import CornerCube
    >>> round(float(fraunhofer_range(CornerCube(0.0095, band_nm=850.0))))
    425
    """
    _check_cube("fraunhofer_range", cube)
    return (2.0 * cube.radius) ** 2 / (cube.band_nm * 1e-9)


def laser_irradiance(power, range_m, *, divergence=LASER_DIVERGENCE):
    """Irradiance of the top-hat laser beam normal to it, ``P / (pi (D theta_L)^2)``, W/m^2.

    Parameters
    ----------
    power : (...) array_like
        Laser power P, W (>= 0).
    range_m : (...) array_like
        Distance D, metres (> 0).
    divergence : float
        Half-angle theta_L, radians.

    Examples
    --------
    >>> round(float(laser_irradiance(2.0, 10.0)), 4)
    0.3248
    """
    P = check_finite("laser_irradiance", "power", power, nonnegative=True)
    D, _, _ = _check_geometry("laser_irradiance", range_m, 0.0, 0.0)
    div, _ = _check_laser("laser_irradiance", divergence, 0.0)
    return P / (np.pi * (D * div) ** 2)


# -- the return -----------------------------------------------------------------------------


def _in_overlap(w_par, w_perp, d, R):
    """Whether window-plane points (along, across the tilt) lie in circle(+d) & circle(-d)."""
    return (d < R) & ((np.abs(w_par) + d) ** 2 + w_perp**2 <= R**2)


@lru_cache(maxsize=16)
def _far_field_spline(radius, depth, n_glass, band_nm, theta, phi):
    """The no-lens far field per unit irradiance (W/sr per W/m^2) of the effective pupil at
    incidence theta, tilt direction phi, as a bicubic spline over (alpha_y, alpha_x), and
    the largest angle it covers."""
    pupil, dx = cube_pupil(
        radius, depth, theta, n_glass, tilt_axis_angle=phi, grid=_FF_GRID, oversample=4
    )
    intensity, ax, ay = far_field(pupil, dx, band_nm, pad=_FF_PAD)
    return RectBivariateSpline(ay, ax, intensity), min(-ax[0], ax[-1], -ay[0], ay[-1])


def _far_field_per_irradiance(cube, theta, phi, alpha):
    """I / E at camera angle ``alpha`` (along world X) for each entry of the arrays."""
    out = np.zeros(theta.shape)
    if theta.size == 0:
        return out
    pairs, index = np.unique(
        np.stack([theta.ravel(), phi.ravel()], -1), axis=0, return_inverse=True
    )
    index = index.reshape(-1)
    a = alpha.ravel()
    flat = out.reshape(-1)
    for i, (th, ph) in enumerate(pairs):
        sel = index == i
        spline, limit = _far_field_spline(
            cube.radius, cube.depth, cube.n_glass, float(cube.band_nm), float(th), float(ph)
        )
        if np.any(a[sel] > limit):
            raise ValueError(
                f"return_irradiance(): the camera is {a[sel].max():.3g} rad off the laser, "
                f"beyond the sampled far field ({limit:.3g} rad); reduce laser_offset"
            )
        flat[sel] = np.maximum(spline.ev(np.zeros(sel.sum()), a[sel]), 0.0)
    return out


def return_irradiance(
    cube,
    range_m,
    tilt,
    tilt_azimuth=0.0,
    *,
    laser_divergence=LASER_DIVERGENCE,
    laser_offset=LASER_OFFSET,
):
    """Irradiance of the return at the camera per watt of laser power, E_cam / P.

    Parameters
    ----------
    cube : CornerCube
        A perfect (``dihedral_offset=0``, ``spread_alpha=0``) circular-aperture cube, with
        or without a lens.
    range_m : (...) array_like
        Sensor-to-cube distance D (to the front-face centre), metres (> 0).
    tilt : (...) array_like
        The cube axis's angle from the line of sight, radians, ``|tilt| <= pi/2``.
    tilt_azimuth : (...) array_like
        The direction it tilts toward, about the line of sight, radians (0: world +X, the
        direction of the camera-to-laser offset).
    laser_divergence : float
        Half-angle theta_L of the top-hat laser beam, radians.
    laser_offset : float
        Distance b between the laser and the camera's pupil, metres (>= 0).

    Returns
    -------
    (...) ndarray
        E_cam / P, (W/m^2) per W, the arguments broadcast together; 0 where the camera is
        outside the return or the cube has no active area. The model is the module
        docstring's (docs/link-budget.md).

    Examples
    --------
    >>> from avgsim.scenes import CornerCube
    >>> cube = CornerCube(0.0095, kind="solid_metal").with_divergence(0.03)
    >>> e = return_irradiance(cube, [10.0, 100.0], 0.0)
    >>> bool(e[0] > 0 and 8000 < e[0] / e[1] < 10000)  # near D^-4 beyond 2 / k = 0.63 m
    True
    """
    func = "return_irradiance"
    _check_cube(func, cube)
    D, tilt, phi = _check_geometry(func, range_m, tilt, tilt_azimuth)
    div, b = _check_laser(func, laser_divergence, laser_offset)
    E = 1.0 / (np.pi * (D * div) ** 2)
    rho = _throughput(cube, tilt, phi)
    theta = np.abs(tilt)
    # theta = pi/2 leaves no active area; keep 1 / cos finite there
    cos_t = np.cos(theta)
    safe_cos = np.where(cos_t > 1e-12, cos_t, 1.0)
    R = cube.radius
    d = cube.depth * np.tan(np.arcsin(np.sin(theta) / cube.n_glass))
    b_par, b_perp = b * np.cos(phi), b * np.sin(phi)  # offset along world X
    k = cube.lobe_scale
    if k > 0.0:
        s = 2.0 + D * k
        inside = _in_overlap(b_par * cos_t / s, b_perp / s, d, R)
        gain = cube.lobe_gain  # what the stop leaves of the light the lens walks outward
        return np.where(inside, E * rho * gain * cos_t**2 / s**2, 0.0)
    near = D < fraunhofer_range(cube)
    inside = _in_overlap(b_par / safe_cos / 2.0, b_perp / 2.0, d, R) & (cos_t > 1e-12)
    e_near = np.where(inside, E * rho / 4.0, 0.0)
    far = ~near & (d < R)
    e_far = np.zeros(D.shape)
    e_far[far] = (
        E[far] * rho[far] * _far_field_per_irradiance(cube, theta[far], phi[far], b / D[far])
    ) / D[far] ** 2
    return np.where(near, e_near, e_far)


def _electrons_per_irradiance(func, camera, band, exposure, imager):
    """Electrons per (W/m^2) at the pupil: A_pupil tau QE t / (h c / lambda)."""
    t = float(check_finite(func, "exposure", exposure, positive=True))
    tau = camera.transmittance.get(band)
    if tau is None:
        raise ValueError(
            f"{func}(): the camera has no transmittance at {band} nm; it has "
            f"{sorted(camera.transmittance)}"
        )
    q = float(qe(band, variant="nir")) if imager is None else imager.quantum_efficiency(band)
    return camera.pupil_area * tau * q * t / photon_energy(band)


def spot_electrons(
    cube,
    camera,
    range_m,
    tilt,
    tilt_azimuth=0.0,
    *,
    power,
    exposure,
    band_nm=None,
    imager=None,
    laser_divergence=LASER_DIVERGENCE,
    laser_offset=LASER_OFFSET,
):
    """Mean signal electrons of one reflector's spot, summed over its pixels.

    ``N = E_cam A_pupil tau QE t / (h c / lambda)`` with E_cam from
    :func:`return_irradiance` times the laser power.

    Parameters
    ----------
    cube : CornerCube
    camera : CameraModel
        ``pupil_area`` and ``transmittance[band]``.
    range_m, tilt, tilt_azimuth : (...) array_like
        As in :func:`return_irradiance`.
    power : (...) array_like
        Laser power P, W.
    exposure : float
        Seconds.
    band_nm : float, optional
        The band; it must be the cube's ``band_nm`` (the default).
    imager : ImagerModel, optional
        Its ``qe_variant`` (the default ImagerModel's "nir" when None).
    laser_divergence, laser_offset : float
        As in :func:`return_irradiance`.

    Returns
    -------
    (...) ndarray
        Electrons, the arguments broadcast together.

    Examples
    --------
    >>> from avgsim.optics.camera import CameraModel
    >>> from avgsim.scenes import CornerCube
    >>> cube = CornerCube(0.0095, kind="solid_metal").with_divergence(0.03)
    >>> n = spot_electrons(cube, CameraModel.pinhole(3643.0), [10.0, 100.0], 0.0,
    ...                    power=2.0, exposure=0.05)
    >>> n.shape
    (2,)
    """
    func = "spot_electrons"
    band = _check_band(func, cube, band_nm)
    P = check_finite(func, "power", power, nonnegative=True)
    per_irradiance = _electrons_per_irradiance(func, camera, band, exposure, imager)
    e = return_irradiance(
        cube,
        range_m,
        tilt,
        tilt_azimuth,
        laser_divergence=laser_divergence,
        laser_offset=laser_offset,
    )
    return e * P * per_irradiance


@dataclass(frozen=True)
class LinkBudget:
    """A configured link budget: one cube, one camera, one laser.

    Parameters
    ----------
    cube : CornerCube
    camera : CameraModel
    imager : ImagerModel, optional
        Sets the QE variant (the default ImagerModel's when None).
    laser_divergence : float
        Top-hat half-angle, radians.
    laser_offset : float
        Laser-to-camera distance, metres.

    Examples
    --------
    >>> from avgsim.optics.camera import CameraModel
    >>> from avgsim.scenes import CornerCube
    >>> budget = LinkBudget(CornerCube(0.019, kind="solid_metal").with_divergence(0.01),
    ...                     CameraModel.pinhole(3643.0))
    >>> budget.electrons(np.array([[10.0], [100.0]]), np.radians([0.0, 15.0]),
    ...                  power=2.0, exposure=0.05).shape
    (2, 2)
    """

    cube: CornerCube
    camera: object
    imager: object = None
    laser_divergence: float = LASER_DIVERGENCE
    laser_offset: float = LASER_OFFSET

    def __post_init__(self):
        _check_cube("LinkBudget", self.cube)
        _check_laser("LinkBudget", self.laser_divergence, self.laser_offset)

    def throughput(self, tilt, tilt_azimuth=0.0):
        """:func:`throughput` of the cube."""
        return throughput(self.cube, tilt, tilt_azimuth)

    def irradiance_per_watt(self, range_m, tilt, tilt_azimuth=0.0):
        """:func:`return_irradiance`: E_cam per watt of laser power, (W/m^2) / W."""
        return return_irradiance(
            self.cube,
            range_m,
            tilt,
            tilt_azimuth,
            laser_divergence=self.laser_divergence,
            laser_offset=self.laser_offset,
        )

    def electrons(self, range_m, tilt, tilt_azimuth=0.0, *, power, exposure, band_nm=None):
        """:func:`spot_electrons`: mean signal electrons of the reflector's spot."""
        return spot_electrons(
            self.cube,
            self.camera,
            range_m,
            tilt,
            tilt_azimuth,
            power=power,
            exposure=exposure,
            band_nm=band_nm,
            imager=self.imager,
            laser_divergence=self.laser_divergence,
            laser_offset=self.laser_offset,
        )


# -- design ---------------------------------------------------------------------------------


@dataclass(frozen=True)
class LensDesign:
    """What :func:`design_lens` found.

    Attributes
    ----------
    divergence_min : float
        Smallest return half-angle k R (radians) that keeps the camera inside the return
        at ``min_range`` for every tilt up to the margin and every tilt direction. It
        leaves no margin for lens tolerances.
    divergence_max : float
        Largest k R that still gives ``min_electrons`` at ``signal_range`` at the worst tilt
        up to the margin, at most 0.2999 rad (the paraxial lens model's limit); NaN when
        even no spreading (k = 0) does not.
    feasible : bool
        Whether ``divergence_min <= divergence_max``.
    cube : CornerCube
        The cube with the lens of the chosen divergence (``divergence_min``, or the
        diffraction spread lambda / (2 R) if that is larger).
    ranges : (n,) ndarray
        Metres.
    electrons : (2, n) ndarray
        Predicted electrons of the chosen cube at ``ranges``, at tilt 0 (row 0) and at the
        tilt margin (row 1), tilt azimuth 0.
    """

    divergence_min: float
    divergence_max: float
    feasible: bool
    cube: CornerCube
    ranges: np.ndarray
    electrons: np.ndarray


def design_lens(
    cube,
    camera,
    *,
    min_range,
    tilt_margin,
    signal_range,
    min_electrons,
    power,
    exposure,
    imager=None,
    ranges=None,
    laser_divergence=LASER_DIVERGENCE,
    laser_offset=LASER_OFFSET,
):
    """The return divergence a reflector's lens needs, and the signal it then gives.

    Two requirements bound the lobe scale k (divergence k R) of the lens model: the camera,
    ``laser_offset`` from the laser, must lie inside the return ``(2 + D k) Ov`` at
    ``min_range`` for every tilt up to ``tilt_margin`` in any direction (a lower bound:
    the return grows with k and with range), and the spot must reach ``min_electrons`` at
    ``signal_range`` at the worst tilt up to the margin (an upper bound, through
    ``gain(k) (2 + D k)^-2``). Worst cases are taken over grids of tilts (31 from 0 to
    the margin) and tilt directions (1 deg steps).

    Parameters
    ----------
    cube : CornerCube
        The reflector; any lens it has is replaced.
    camera : CameraModel
    min_range, signal_range : float
        Metres (``signal_range >= min_range``).
    tilt_margin : float
        Radians (below the cube's active-area cutoff).
    min_electrons : float
        Electrons required at ``signal_range``.
    power, exposure : float
        Laser power (W) and exposure (s).
    imager : ImagerModel, optional
    ranges : (n,) array_like, optional
        Where to predict the signal; 12 ranges from ``min_range`` to ``signal_range`` by
        default.
    laser_divergence, laser_offset : float
        As in :func:`return_irradiance`.

    Returns
    -------
    LensDesign

    Examples
    --------
    >>> from avgsim.optics.camera import CameraModel
    >>> from avgsim.scenes import CornerCube
    >>> design = design_lens(CornerCube(0.0095, kind="solid_metal"),
    ...                      CameraModel.pinhole(3643.0), min_range=1.0,
    ...                      tilt_margin=np.radians(15.0), signal_range=100.0,
    ...                      min_electrons=2000.0, power=2.0, exposure=0.05)
    >>> bool(design.divergence_min < design.divergence_max) and design.feasible
    True
    """
    func = "design_lens"
    _check_cube(func, cube)
    D_min = float(check_finite(func, "min_range", min_range, positive=True))
    D_sig = float(check_finite(func, "signal_range", signal_range, positive=True))
    if D_sig < D_min:
        raise ValueError(
            f"{func}(): signal_range {D_sig} m is below min_range {D_min} m; expected "
            "signal_range >= min_range"
        )
    margin = float(check_finite(func, "tilt_margin", tilt_margin, nonnegative=True))
    n_min = float(check_finite(func, "min_electrons", min_electrons, positive=True))
    _, b = _check_laser(func, laser_divergence, laser_offset)
    R, L, n = cube.radius, cube.depth, cube.n_glass
    d_margin = L * np.tan(np.arcsin(np.sin(margin) / n)) if margin < np.pi / 2 else np.inf
    if not d_margin < R:
        raise ValueError(
            f"{func}(): tilt_margin {margin} rad is at or beyond the cube's active-area "
            "cutoff (tan(theta_r) = 1/sqrt(2)); no lens can help there"
        )
    # Geometry: w = u / s must lie in Ov, u = b (cos psi cos theta, sin psi) with psi the
    # offset's angle from the tilt direction; inside for s >= s_min (Ov is convex, symmetric
    # and holds 0), where 1 / s_min solves (|u_par| t + d)^2 + u_perp^2 t^2 = R^2.
    theta, psi = np.meshgrid(np.linspace(0.0, margin, 31), np.linspace(0.0, np.pi / 2, 91))
    d = L * np.tan(np.arcsin(np.sin(theta) / n))
    u_par, u_perp = b * np.cos(psi) * np.cos(theta), b * np.sin(psi)
    u2 = u_par**2 + u_perp**2
    if b > 0.0:
        t_max = (-u_par * d + np.sqrt(u_par**2 * d**2 + u2 * (R**2 - d**2))) / u2
        k_min = max(float(np.max((1.0 / t_max - 2.0) / D_min)), 0.0)
    else:
        k_min = 0.0
    # Signal: N = C gain(k) / (2 + D k)^2, C the worst over tilts and tilt directions;
    # decreasing in k (the lens's gain falls as its focal length shortens).
    band = float(cube.band_nm)
    per_irradiance = _electrons_per_irradiance(func, camera, band, exposure, imager)
    tilts, phis = np.meshgrid(
        np.linspace(0.0, margin, 16), np.linspace(0.0, 2 * np.pi, 24, endpoint=False)
    )
    rho = _throughput(cube, tilts, phis)
    E = laser_irradiance(power, D_sig, divergence=laser_divergence)
    C = float(np.min(E * rho * np.cos(tilts) ** 2)) * per_irradiance

    def shortfall(divergence):
        lens = cube.with_divergence(divergence)
        return C * lens.lobe_gain / (2.0 + D_sig * lens.lobe_scale) ** 2 - n_min

    lo, hi = 1e-6, _MAX_DIVERGENCE
    if shortfall(lo) < 0.0:
        divergence_max = np.nan
    elif shortfall(hi) >= 0.0:
        divergence_max = hi
    else:
        divergence_max = brentq(shortfall, lo, hi, xtol=1e-12, rtol=1e-10)
    if k_min * R >= _MAX_DIVERGENCE:
        raise ValueError(
            f"{func}(): the camera needs a return half-angle of {k_min * R:.3g} rad at "
            f"{D_min} m, beyond the paraxial lens model (< 0.3 rad); raise min_range"
        )
    wavelength = cube.band_nm * 1e-9
    chosen = max(k_min * R, wavelength / (2.0 * R))
    lens_cube = cube.with_divergence(chosen)
    ranges = (
        np.geomspace(D_min, D_sig, 12)
        if ranges is None
        else np.asarray(check_finite(func, "ranges", ranges, positive=True), float)
    )
    electrons = spot_electrons(
        lens_cube,
        camera,
        ranges[None, :],
        np.array([[0.0], [margin]]),
        power=power,
        exposure=exposure,
        imager=imager,
        laser_divergence=laser_divergence,
        laser_offset=laser_offset,
    )
    return LensDesign(
        divergence_min=k_min * R,
        divergence_max=float(divergence_max),
        feasible=bool(np.isfinite(divergence_max) and k_min * R <= divergence_max),
        cube=lens_cube,
        ranges=ranges,
        electrons=electrons,
    )
