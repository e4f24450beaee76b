"""Spectral data evaluated at the laser bands (850 nm foreground, 808 nm background).

Mitsuba's spectral inputs stop at 830 nm and its mono variants integrate over the visible,
so every optical constant is evaluated here, by the project, at the band wavelength and
passed to the renderer as a scalar (docs/optics.md):

- metals: complex index n + ik from the tables Mitsuba ships (``mitsuba/data/ior/*.spd``,
  read as files; Mitsuba is not imported);
- glasses: Sellmeier dispersion (fused silica, Malitson 1965; Schott N-BK7);
- the ASTM E490 air-mass-zero solar spectrum, the imager QE and the target filter window;
- laser lines with a width: a band's value is the line-weighted mean over the line.

colour-science's SpectralDistribution holds the tables and interpolates them (linearly).
A wavelength outside a table's range is an error, never an extrapolation.
"""

import importlib.metadata
import warnings
from dataclasses import dataclass
from functools import cache
from importlib import resources
from pathlib import Path

import numpy as np

from avgsim.validation import check_finite

__all__ = [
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
]

PLANCK = 6.62607015e-34  # J s (exact, SI 2019)
LIGHT_SPEED = 299792458.0  # m / s (exact)

#: Sellmeier coefficients (B1, B2, B3), (C1, C2, C3) with C in um^2, lambda in um.
GLASSES = {
    # Malitson, "Interspecimen comparison of the refractive index of fused silica", JOSA 55, 1965
    "fused_silica": ((0.6961663, 0.4079426, 0.8974794), (0.0684043**2, 0.1162414**2, 9.896161**2)),
    # Schott N-BK7 data sheet
    "n-bk7": ((1.03961212, 0.231792344, 1.01046945), (0.00600069867, 0.0200179144, 103.560653)),
}


@dataclass(frozen=True)
class LaserLine:
    """A laser band: centre wavelength and full width at half maximum, nanometres.

    Band values are averages over a Gaussian line of this width (``band_value``).

    Parameters
    ----------
    centre_nm : float
        Centre wavelength, nanometres (> 0).
    fwhm_nm : float
        Full width at half maximum of the line, nanometres (> 0).
    """

    centre_nm: float
    fwhm_nm: float = 2.0

    def __post_init__(self):
        check_finite("LaserLine", "centre_nm", self.centre_nm, positive=True)
        check_finite("LaserLine", "fwhm_nm", self.fwhm_nm, positive=True)

    def samples(self, n=41):
        """Wavelengths (nm) and normalised weights of the line, +/- 2 FWHM.

        Parameters
        ----------
        n : int
            Number of samples, evenly spaced over the centre +/- 2 FWHM.

        Returns
        -------
        wavelength_nm : (n,) ndarray
            Sample wavelengths, nanometres.
        weights : (n,) ndarray
            Gaussian weights of the samples, summing to 1.
        """
        s = self.fwhm_nm / (2.0 * np.sqrt(2.0 * np.log(2.0)))
        wl = self.centre_nm + np.linspace(-2 * self.fwhm_nm, 2 * self.fwhm_nm, n)
        w = np.exp(-0.5 * ((wl - self.centre_nm) / s) ** 2)
        return wl, w / w.sum()


def _sd(wavelength_nm, values, name):
    # colour-science is imported here, not at module level: it pulls in matplotlib and
    # pandas (~1.4 s a process), which a worker that never reads a table should not pay
    with warnings.catch_warnings():  # colour warns at import when matplotlib is absent
        warnings.simplefilter("ignore")
        import colour

    data = dict(zip(np.asarray(wavelength_nm, float), np.asarray(values, float), strict=True))
    return colour.SpectralDistribution(data, name=name, interpolator=colour.LinearInterpolator)


def _evaluate(sd, wavelength_nm, func):
    wl = check_finite(func, "wavelength_nm", wavelength_nm, positive=True)
    lo, hi = sd.wavelengths.min(), sd.wavelengths.max()
    if np.any(wl < lo) or np.any(wl > hi):
        raise ValueError(
            f"{func}(): wavelength {wl} nm is outside the {sd.name} table ({lo:g}-{hi:g} nm)"
        )
    return np.asarray(sd[wl], float)[()]


def band_value(func, band, **kwargs):
    """Line-weighted mean of ``func(wavelength_nm, **kwargs)`` over a LaserLine.

    ``band`` may also be a plain wavelength (nm): then ``func`` is evaluated there.

    Parameters
    ----------
    func : callable
        ``func(wavelength_nm, **kwargs)``, a spectral quantity of wavelengths in
        nanometres; for a LaserLine it gets the ``(n,)`` sample wavelengths and must return
        values with the samples along the first axis.
    band : LaserLine, float or array_like
        The band, or a plain wavelength (nanometres).
    **kwargs
        Passed on to ``func``.

    Returns
    -------
    ndarray or scalar
        The line-weighted mean, in ``func``'s unit and with its per-wavelength shape; for
        a plain wavelength, ``func(band, **kwargs)`` as it is.

    Examples
    --------
    >>> round(float(band_value(solar_irradiance, LaserLine(850.0, 10.0))), 3)  # Ca II dip
    0.987
    """
    if not isinstance(band, LaserLine):
        return func(band, **kwargs)
    wl, w = band.samples()
    values = np.asarray(func(wl, **kwargs))
    return np.tensordot(w, values, axes=(0, 0))


# -- metals ---------------------------------------------------------------------------------


def _ior_dir():
    """Mitsuba's data/ior folder, found through the installed distribution's files (not by
    importing Mitsuba, whose module object changes once a variant is set)."""
    try:
        folder = Path(importlib.metadata.distribution("mitsuba").locate_file("mitsuba/data/ior"))
    except importlib.metadata.PackageNotFoundError:
        folder = None
    if folder is None or not folder.is_dir():
        raise FileNotFoundError(
            "metal_ior(): the mitsuba package is not installed; its data/ior tables are the "
            "metal optical constants avgsim uses"
        )
    return folder


@cache
def _metal_tables(name):
    folder = _ior_dir()
    eta_path, k_path = folder / f"{name}.eta.spd", folder / f"{name}.k.spd"
    if not eta_path.is_file() or not k_path.is_file():
        known = sorted(p.name.removesuffix(".eta.spd") for p in folder.glob("*.eta.spd"))
        raise ValueError(f"metal_ior(): no optical constants for {name!r}; Mitsuba ships {known}")
    eta = np.loadtxt(eta_path, comments="#")
    k = np.loadtxt(k_path, comments="#")
    return _sd(eta[:, 0], eta[:, 1], f"{name} n"), _sd(k[:, 0], k[:, 1], f"{name} k")


def metal_ior(name, wavelength_nm):
    """Complex refractive index ``n + i k`` of a metal at a wavelength (nm) or a LaserLine.

    Parameters
    ----------
    name : str
        A Mitsuba IOR table name: "Al", "Au", "Ag", "Cu", ...
    wavelength_nm : float, (...) array_like or LaserLine
        Wavelength, nanometres, inside the table's range; or a band.

    Returns
    -------
    complex or (...) complex ndarray
        ``n + i k``, dimensionless, with the shape of ``wavelength_nm`` (a scalar for a
        LaserLine: the line-weighted mean).

    Examples
    --------
    >>> n = metal_ior("Al", 850.0)
    >>> round(float(fresnel_normal_reflectance(n)), 3)
    0.871
    """
    eta, k = _metal_tables(name)

    def f(wl):
        return _evaluate(eta, wl, "metal_ior") + 1j * _evaluate(k, wl, "metal_ior")

    return band_value(f, wavelength_nm)


def fresnel_normal_reflectance(n, n_outside=1.0):
    """Reflectance at normal incidence, ``|(n - n0) / (n + n0)|^2`` (complex n allowed).

    Parameters
    ----------
    n : (...) array_like, real or complex
        Refractive index of the medium (``n + i k`` for a metal).
    n_outside : (...) array_like
        Refractive index n0 of the medium the light comes from (1: vacuum).

    Returns
    -------
    (...) ndarray
        Reflectance 0-1, the arguments broadcast.
    """
    n = np.asarray(n)
    return np.abs((n - n_outside) / (n + n_outside)) ** 2


# -- glasses --------------------------------------------------------------------------------


def glass_index(name, wavelength_nm):
    """Refractive index of a glass by its Sellmeier formula, at a wavelength (nm) or a band.

    Parameters
    ----------
    name : str
        A key of ``GLASSES``: ``"fused_silica"`` or ``"n-bk7"``.
    wavelength_nm : float, (...) array_like or LaserLine
        Wavelength, nanometres, 200-2500 nm (the formula's range); or a band.

    Returns
    -------
    float or (...) ndarray
        Refractive index, with the shape of ``wavelength_nm`` (a scalar for a LaserLine:
        the line-weighted mean).

    Examples
    --------
    >>> round(float(glass_index("fused_silica", 850.0)), 4)
    1.4525
    """
    if name not in GLASSES:
        raise ValueError(f"glass_index(): unknown glass {name!r}; known: {sorted(GLASSES)}")
    B, C = GLASSES[name]

    def f(wl):
        wl = check_finite("glass_index", "wavelength_nm", wl, positive=True)
        if np.any(wl < 200) or np.any(wl > 2500):
            raise ValueError(f"glass_index(): {wl} nm is outside the formula's 200-2500 nm")
        L2 = (np.asarray(wl) * 1e-3) ** 2
        return np.sqrt(1.0 + sum(b * L2 / (L2 - c) for b, c in zip(B, C, strict=True)))

    return band_value(f, wavelength_nm)


# -- tabulated spectra ----------------------------------------------------------------------


def _csv(name):
    text = resources.files("avgsim.optics").joinpath(f"data/{name}").read_text()
    rows = [line for line in text.splitlines() if line and not line.startswith("#")]
    return np.array([[float(v) for v in row.split(",")] for row in rows[1:]])


@cache
def _solar():
    t = _csv("solar_e490.csv")
    return _sd(t[:, 0], t[:, 1], "ASTM E490 solar")


def solar_irradiance(wavelength_nm):
    """ASTM E490 air-mass-zero solar spectral irradiance, W m^-2 nm^-1, at 701-1000 nm.

    Parameters
    ----------
    wavelength_nm : float, (...) array_like or LaserLine
        Wavelength, nanometres, 701-1000 nm; or a band.

    Returns
    -------
    float or (...) ndarray
        Spectral irradiance at 1 AU, W m^-2 nm^-1, with the shape of ``wavelength_nm`` (a
        scalar for a LaserLine: the line-weighted mean).
    """
    return band_value(lambda wl: _evaluate(_solar(), wl, "solar_irradiance"), wavelength_nm)


@cache
def _qe(variant):
    t = _csv("qe_cmv12000.csv")
    col = {"standard": 1, "nir": 2}[variant]
    return _sd(t[:, 0], t[:, col], f"CMV12000 QE ({variant})")


def qe(wavelength_nm, *, variant="nir"):
    """Imager quantum efficiency (electrons per photon), CMV12000 class, 808-850 nm.

    Parameters
    ----------
    wavelength_nm : float, (...) array_like or LaserLine
        Wavelength, nanometres, 808-850 nm (the table's range: a LaserLine's samples
        must lie inside it too).
    variant : str
        ``"nir"`` (NIR-enhanced) or ``"standard"``.

    Returns
    -------
    float or (...) ndarray
        Quantum efficiency, electrons per photon, with the shape of ``wavelength_nm`` (a
        scalar for a LaserLine: the line-weighted mean).
    """
    if variant not in ("standard", "nir"):
        raise ValueError(f"qe(): variant is {variant!r}; expected 'standard' or 'nir'")
    return band_value(lambda wl: _evaluate(_qe(variant), wl, "qe"), wavelength_nm)


def filter_transmittance(wavelength_nm, *, edge_nm=829.0, width_nm=4.0, t_pass=0.92, t_block=1e-3):
    """The target window: a long-pass filter that passes 850 nm and absorbs 808 nm.

    A logistic edge: ``t_block + (t_pass - t_block) / (1 + exp(-(lambda - edge) / width))``.
    The defaults are illustrative (a coloured-glass long-pass with its edge between the
    bands); they are parameters of a target, not a datasheet.

    Parameters
    ----------
    wavelength_nm : float or (...) array_like
        Wavelength, nanometres (> 0).
    edge_nm : float
        Wavelength of the edge (half-way between block and pass), nanometres.
    width_nm : float
        Width of the logistic edge, nanometres.
    t_pass : float
        Transmittance well above the edge, 0-1.
    t_block : float
        Transmittance well below the edge, 0-1.

    Returns
    -------
    float or (...) ndarray
        Transmittance 0-1, with the shape of ``wavelength_nm``.
    """
    wl = check_finite("filter_transmittance", "wavelength_nm", wavelength_nm, positive=True)

    def f(w):
        return t_block + (t_pass - t_block) / (1.0 + np.exp(-(np.asarray(w) - edge_nm) / width_nm))

    return band_value(f, wavelength_nm) if isinstance(wavelength_nm, LaserLine) else f(wl)


def photon_energy(wavelength_nm):
    """Energy of one photon, J.

    Parameters
    ----------
    wavelength_nm : float or (...) array_like
        Wavelength, nanometres (> 0).

    Returns
    -------
    float or (...) ndarray
        ``h c / lambda``, joules, with the shape of ``wavelength_nm``.
    """
    wl = check_finite("photon_energy", "wavelength_nm", wavelength_nm, positive=True)
    return PLANCK * LIGHT_SPEED / (wl * 1e-9)
