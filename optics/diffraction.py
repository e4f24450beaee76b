"""Fraunhofer diffraction of reflector apertures: the Airy pattern, FFT far fields, pupils.

A pupil is a 2-D transmission (amplitude) array ``pupil[iy, ix]`` sampled on a square grid
of spacing ``dx`` metres in the plane normal to the beam; sample ``(iy, ix)`` is the centre
of its cell. Lit by a plane wave of irradiance 1 W/m^2 at normal incidence, its far field
is the radiant intensity (W/sr)

    I(alpha_x, alpha_y) = |T(alpha_x / lambda, alpha_y / lambda)|^2 / lambda^2,
    T(f_x, f_y) = integral of pupil(x, y) exp(-2 pi i (f_x x + f_y y)) dx dy,

with ``alpha`` the direction-cosine offsets from the beam (small angles, radians). An open
aperture of area A gives ``I(0) = A^2 / lambda^2``, and (Parseval) the integral of I over
solid angle is the transmitted power, ``sum |pupil|^2 dx^2``.

Wavelengths are in nanometres (``wavelength_nm``, docs/conventions.md); everything else is
SI. This module depends on numpy and scipy only.
"""

import numpy as np
from scipy.special import j1

from avgsim.validation import check_finite, check_integer

__all__ = ["airy_pattern", "circle_pupil", "cross_section", "cube_pupil", "far_field"]


def _wavelength_m(func, wavelength_nm):
    """``wavelength_nm`` (nm, checked to be a plausible optical wavelength) in metres."""
    wl = check_finite(func, "wavelength_nm", wavelength_nm, positive=True)
    if np.any(wl < 100.0) or np.any(wl > 1e5):
        raise ValueError(
            f"{func}(): wavelength_nm is {wavelength_nm!r}; expected nanometres between 100 "
            "and 100000 (850.0 for the laser band, not 8.5e-07 m)"
        )
    return wl * 1e-9


def airy_pattern(alpha, diameter, wavelength_nm):
    """Normalised Airy intensity of a circular aperture, ``[2 J1(x) / x]^2``.

    Parameters
    ----------
    alpha : (...) array_like
        Angle from the beam axis, radians (small angles).
    diameter : (...) array_like
        Aperture diameter D, metres (> 0).
    wavelength_nm : (...) array_like
        Wavelength, nanometres.

    Returns
    -------
    (...) ndarray
        ``[2 J1(x) / x]^2`` with ``x = pi D alpha / lambda``; 1 at ``alpha = 0``. The
        arguments broadcast.

    Examples
    --------
    >>> float(airy_pattern(0.0, 0.019, 850.0))
    1.0
    >>> x0 = 3.8317059702  # first zero of J1
    >>> bool(airy_pattern(x0 * 850e-9 / (np.pi * 0.019), 0.019, 850.0) < 1e-20)
    True
    """
    alpha = check_finite("airy_pattern", "alpha", alpha)
    diameter = check_finite("airy_pattern", "diameter", diameter, positive=True)
    wl = _wavelength_m("airy_pattern", wavelength_nm)
    x = np.abs(np.pi * diameter * alpha / wl)
    safe = np.where(x > 0, x, 1.0)  # 2 J1(x) / x -> 1 as x -> 0
    return np.where(x > 0, 2.0 * j1(safe) / safe, 1.0) ** 2


def cross_section(area, wavelength_nm, reflectance=1.0):
    """Peak optical cross-section of a retroreflector, ``rho 4 pi A^2 / lambda^2`` (m^2).

    The on-axis radiant intensity of the return is ``E sigma / (4 pi)`` for an irradiance
    E at the reflector.

    Parameters
    ----------
    area : (...) array_like
        Effective (active, projected) area A, m^2 (>= 0).
    wavelength_nm : (...) array_like
        Wavelength, nanometres.
    reflectance : (...) array_like
        Throughput rho of the reflector (0-1).

    Returns
    -------
    (...) ndarray
        sigma, m^2.

    Examples
    --------
    >>> round(float(cross_section(np.pi * 0.0095**2, 850.0)) / 1e6, 3)  # a 19 mm cube
    1.398
    """
    area = check_finite("cross_section", "area", area, nonnegative=True)
    rho = check_finite("cross_section", "reflectance", reflectance, nonnegative=True)
    if np.any(rho > 1.0):
        raise ValueError(f"cross_section(): reflectance is {reflectance!r}; expected 0-1")
    wl = _wavelength_m("cross_section", wavelength_nm)
    return rho * 4.0 * np.pi * area**2 / wl**2


def far_field(pupil, dx, wavelength_nm, *, pad=4):
    """Fraunhofer far field of a pupil lit by a plane wave of 1 W/m^2, by FFT.

    Parameters
    ----------
    pupil : (..., ny, nx) array_like
        Amplitude transmission, real or complex, indexed ``[iy, ix]`` on a square grid
        (the module docstring); leading dimensions are a batch.
    dx : float
        Grid spacing, metres (> 0).
    wavelength_nm : float
        Wavelength, nanometres.
    pad : int
        Zero-padding factor (>= 1): the transform has ``pad * ny`` by ``pad * nx`` points,
        spaced ``lambda / (pad * n * dx)`` radians.

    Returns
    -------
    intensity : (..., pad * ny, pad * nx) ndarray
        Radiant intensity I, W/sr; ``intensity[..., j, i]`` is at
        ``(alpha_x[i], alpha_y[j])``. ``sum(intensity) * dalpha_x * dalpha_y`` equals
        ``sum(|pupil|^2) * dx^2`` to rounding.
    alpha_x : (pad * nx,) ndarray
        Direction-cosine offsets along x, radians, increasing, 0 at index ``pad * nx // 2``.
    alpha_y : (pad * ny,) ndarray
        The same along y.

    Examples
    --------
    >>> pupil, dx = circle_pupil(0.0095, 64)
    >>> intensity, ax, ay = far_field(pupil, dx, 850.0)
    >>> peak = intensity[len(ay) // 2, len(ax) // 2]
    >>> area = pupil.sum() * dx**2
    >>> bool(np.isclose(peak, area**2 / 850e-9**2))
    True
    """
    try:
        arr = np.asarray(pupil)
    except (TypeError, ValueError):
        arr = None
    if arr is None or arr.ndim < 2 or min(arr.shape[-2:], default=0) < 1:
        raise ValueError(
            f"far_field(): pupil has shape {getattr(arr, 'shape', '?')}; expected a 2-D "
            "transmission array (ny, nx), optionally with leading batch dimensions"
        )
    if arr.dtype == bool:
        arr = arr.astype(np.float64)
    if arr.dtype.kind not in "iufc":
        raise TypeError(
            f"far_field(): pupil has dtype {arr.dtype}; expected real or complex transmission"
        )
    if not np.all(np.isfinite(arr)):
        raise ValueError("far_field(): pupil contains NaN or infinity; expected finite numbers")
    dx = float(check_finite("far_field", "dx", dx, positive=True))
    wl = float(_wavelength_m("far_field", wavelength_nm))
    pad = check_integer("far_field", "pad", pad, low=1)
    ny, nx = arr.shape[-2:]
    Ny, Nx = pad * ny, pad * nx
    # T(f) ~ dx^2 * DFT; I = |T|^2 / lambda^2 at alpha = lambda f
    spectrum = np.fft.fftshift(np.fft.fft2(arr, s=(Ny, Nx)), axes=(-2, -1))
    intensity = (np.abs(spectrum) * dx**2 / wl) ** 2
    alpha_x = np.fft.fftshift(np.fft.fftfreq(Nx, dx)) * wl
    alpha_y = np.fft.fftshift(np.fft.fftfreq(Ny, dx)) * wl
    return intensity, alpha_x, alpha_y


def _cell_centres(radius, n, oversample):
    """Sub-sample coordinates of an n x n grid of cells spanning [-radius, radius]^2.

    Returns ``(x, y, dx)`` with x, y of shape (n, n, m, m): cell (iy, ix), sub-sample
    (sy, sx).
    """
    dx = 2.0 * radius / n
    centres = (np.arange(n) + 0.5 - n / 2.0) * dx
    sub = (np.arange(oversample) + 0.5 - oversample / 2.0) * (dx / oversample)
    x = centres[None, :, None, None] + sub[None, None, None, :]
    y = centres[:, None, None, None] + sub[None, None, :, None]
    return (
        np.broadcast_to(x, (n, n, oversample, oversample)),
        np.broadcast_to(y, (n, n, oversample, oversample)),
        dx,
    )


def circle_pupil(radius, n, *, oversample=4):
    """An open circular aperture of ``radius`` on an n x n grid spanning its diameter.

    Parameters
    ----------
    radius : float
        Aperture radius R, metres (> 0).
    n : int
        Cells across the diameter (>= 8); the grid spacing is ``2 R / n``.
    oversample : int
        Sub-samples per cell and axis: edge cells hold the fraction of their area inside
        the circle (anti-aliasing), so the area ``sum(pupil) dx^2`` converges far faster
        than with point samples (the power ``sum(pupil^2) dx^2`` is then a little less:
        a grey edge cell is a partial transmitter, not a partly open one).

    Returns
    -------
    pupil : (n, n) ndarray
        Transmission 0-1, indexed ``[iy, ix]``, the circle centred on the grid.
    dx : float
        Grid spacing, metres.

    Examples
    --------
    >>> pupil, dx = circle_pupil(0.01, 128)
    >>> bool(abs(pupil.sum() * dx**2 / (np.pi * 0.01**2) - 1) < 1e-3)
    True
    """
    R = float(check_finite("circle_pupil", "radius", radius, positive=True))
    n = check_integer("circle_pupil", "n", n, low=8)
    m = check_integer("circle_pupil", "oversample", oversample, low=1, high=64)
    x, y, dx = _cell_centres(R, n, m)
    return (x**2 + y**2 <= R**2).mean(axis=(-2, -1)), dx


def cube_pupil(
    radius, depth, incidence, n_glass=1.0, *, tilt_axis_angle=0.0, grid=256, oversample=4
):
    """Effective pupil of a circular-aperture corner cube at incidence ``incidence``.

    The light that goes through the cube and back leaves through the overlap of the
    aperture circle (radius R) with its copy point-reflected through the projected vertex:
    ``circle(+d) & circle(-d)`` in the window plane, ``|d| = depth tan(theta_r)`` along the
    tilt direction, ``theta_r = asin(sin(theta) / n_glass)``. Seen along the beam, the
    coordinate along the tilt direction shrinks by cos(theta). Its area is
    ``avgsim.scenes.effective_area_fraction(theta, n) * pi R^2``.

    Parameters
    ----------
    radius : float
        Aperture radius R, metres (> 0).
    depth : float
        Vertex-to-front-face depth L, metres (> 0; ``sqrt(2) R`` for the usual cube).
    incidence : float
        Angle theta between the beam and the cube axis, radians, 0 <= theta < pi / 2.
    n_glass : float
        Refractive index inside (>= 1; 1 for a hollow cube).
    tilt_axis_angle : float
        Direction of the tilt in the pupil plane, radians from +x toward +y.
    grid : int
        Cells across the grid (>= 8), which spans [-R, R]^2 in the plane normal to the
        beam; the spacing is ``2 R / grid``.
    oversample : int
        Sub-samples per cell and axis (anti-aliased edges, as in :func:`circle_pupil`).

    Returns
    -------
    pupil : (grid, grid) ndarray
        Transmission 0-1, indexed ``[iy, ix]``, in the plane normal to the beam. Front-face
        Fresnel losses, mirror reflectances and polarisation are not included.
    dx : float
        Grid spacing, metres.

    Examples
    --------
    >>> pupil, dx = cube_pupil(0.01, np.sqrt(2) * 0.01, 0.0)
    >>> bool(abs(pupil.sum() * dx**2 / (np.pi * 0.01**2) - 1) < 1e-3)
    True
    """
    R = float(check_finite("cube_pupil", "radius", radius, positive=True))
    L = float(check_finite("cube_pupil", "depth", depth, positive=True))
    theta = float(check_finite("cube_pupil", "incidence", incidence))
    if not 0.0 <= theta < np.pi / 2:
        raise ValueError(
            f"cube_pupil(): incidence is {incidence!r} rad; expected 0 <= theta < pi/2 "
            "(the angle between the beam and the cube axis)"
        )
    n = float(check_finite("cube_pupil", "n_glass", n_glass))
    if n < 1.0:
        raise ValueError(f"cube_pupil(): n_glass is {n_glass!r}; expected >= 1 (1: hollow)")
    psi = float(check_finite("cube_pupil", "tilt_axis_angle", tilt_axis_angle))
    grid = check_integer("cube_pupil", "grid", grid, low=8)
    m = check_integer("cube_pupil", "oversample", oversample, low=1, high=64)
    d = L * np.tan(np.arcsin(np.sin(theta) / n))
    x, y, dx = _cell_centres(R, grid, m)
    # beam-plane coordinates along and across the tilt, then the window plane
    along = (x * np.cos(psi) + y * np.sin(psi)) / np.cos(theta)
    across = -x * np.sin(psi) + y * np.cos(psi)
    inside = (np.abs(along) + d) ** 2 + across**2 <= R**2
    return inside.mean(axis=(-2, -1)), dx
