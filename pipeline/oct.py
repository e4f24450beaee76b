"""The Optical Calibration Table: imaging settings as a function of range (seed 002).

In Acquisition and Track modes the sensor looks up, at its range estimate, the foreground
and background laser powers, the exposure time, the Pixel Intensity Threshold and the minimum
and maximum SRT and LRT spot sizes. Orbital Express interpolated a table linearly in range;
DART fitted each column with second-order polynomials, split at 100 m for the LRT.
"""

from dataclasses import dataclass, field

import numpy as np

__all__ = ["OCT_COLUMNS", "OctSettings", "OpticalCalibrationTable"]

#: Dependent columns of the OCT, in ILOAD order, with their units.
OCT_COLUMNS = (
    "fg_power_w",  # foreground (850 nm) laser power, W
    "bg_power_w",  # background (808 nm) laser power, W
    "exposure_s",  # image exposure time, s
    "threshold_dn",  # Pixel Intensity Threshold, DN
    "srt_spot_min",  # SRT spot size gates, pixels
    "srt_spot_max",
    "lrt_spot_min",  # LRT spot size gates, pixels
    "lrt_spot_max",
)
INTERPOLATIONS = ("linear", "piecewise_polynomial")


@dataclass(frozen=True)
class OctSettings:
    """The OCT's settings at one range.

    Parameters
    ----------
    range_m : float
        The range estimate they apply at, metres.
    fg_power_w, bg_power_w : float
        Foreground (850 nm) and background (808 nm) laser power, watts.
    exposure_s : float
        Image exposure time, seconds.
    threshold_dn : int
        Pixel Intensity Threshold, DN (0-255).
    srt_spot_min, srt_spot_max : int
        SRT spot size gates, pixels (inclusive; the minimum at least 1).
    lrt_spot_min, lrt_spot_max : int
        LRT spot size gates, pixels (inclusive; the minimum at least 1).
    """

    range_m: float
    fg_power_w: float
    bg_power_w: float
    exposure_s: float
    threshold_dn: int
    srt_spot_min: int
    srt_spot_max: int
    lrt_spot_min: int
    lrt_spot_max: int


@dataclass(frozen=True, eq=False)
class OpticalCalibrationTable:
    """Range-dependent imaging settings.

    An :class:`~avgsim.pipeline.iload.Iload` checks its table on construction
    (``Iload.problems``); this class does not validate it.

    Parameters
    ----------
    range_m : (n,) array_like
        Table ranges, metres, strictly increasing.
    columns : dict of str -> (n,) array_like
        One entry per name in ``OCT_COLUMNS``, in the unit its name or comment gives (W, s,
        DN, pixels).
    interpolation : {"linear", "piecewise_polynomial"}
        "linear": interpolate between rows, clamped at the ends (Orbital Express).
        "piecewise_polynomial": evaluate ``polynomials`` (DART), clamped to the table's
        range; a column without a polynomial is interpolated linearly.
    polynomials : dict of str -> (2, 3) array_like, optional
        Second-order coefficients (highest power first) below and above ``split_m``, per
        column; "piecewise_polynomial" needs at least one.
    split_m : float
        Where the two polynomial pieces meet, metres (DART: 100 m).
    """

    range_m: np.ndarray
    columns: dict
    interpolation: str = "linear"
    polynomials: dict = field(default_factory=dict)
    split_m: float = 100.0

    def __post_init__(self):
        object.__setattr__(self, "range_m", np.asarray(self.range_m, np.float64))
        cols = {k: np.asarray(v, np.float64) for k, v in self.columns.items()}
        object.__setattr__(self, "columns", cols)
        polys = {k: np.asarray(v, np.float64) for k, v in self.polynomials.items()}
        object.__setattr__(self, "polynomials", polys)

    def __eq__(self, other):
        if not isinstance(other, OpticalCalibrationTable):
            return NotImplemented
        return (
            np.array_equal(self.range_m, other.range_m)
            and self.columns.keys() == other.columns.keys()
            and all(np.array_equal(self.columns[k], other.columns[k]) for k in self.columns)
            and self.interpolation == other.interpolation
            and self.polynomials.keys() == other.polynomials.keys()
            and all(
                np.array_equal(self.polynomials[k], other.polynomials[k]) for k in self.polynomials
            )
            and self.split_m == other.split_m
        )

    __hash__ = None

    def column(self, name, range_m):
        """One column at ``range_m`` (broadcasting), clamped to the table's ranges.

        Parameters
        ----------
        name : str
            A name in ``OCT_COLUMNS``.
        range_m : float or array_like
            Range(s), metres.

        Returns
        -------
        ndarray
            The column's value(s), unrounded, in its unit; the shape of ``range_m``.
        """
        r = np.clip(np.asarray(range_m, np.float64), self.range_m[0], self.range_m[-1])
        if self.interpolation == "linear":
            return np.interp(r, self.range_m, self.columns[name])
        if name not in self.polynomials:  # a column the fit leaves tabulated
            return np.interp(r, self.range_m, self.columns[name])
        lo, hi = self.polynomials[name]
        return np.where(r < self.split_m, np.polyval(lo, r), np.polyval(hi, r))

    def at(self, range_m):
        """The settings at one range estimate.

        Parameters
        ----------
        range_m : float
            Range estimate, metres.

        Returns
        -------
        OctSettings
            Every column there; the threshold rounded and clipped to 0-255 DN, the minimum
            spot sizes rounded down (at least 1 pixel), the maximum ones rounded up.
        """
        r = float(range_m)
        v = {name: float(self.column(name, r)) for name in OCT_COLUMNS}
        return OctSettings(
            range_m=r,
            fg_power_w=v["fg_power_w"],
            bg_power_w=v["bg_power_w"],
            exposure_s=v["exposure_s"],
            threshold_dn=int(np.clip(round(v["threshold_dn"]), 0, 255)),
            srt_spot_min=max(int(np.floor(v["srt_spot_min"])), 1),
            srt_spot_max=int(np.ceil(v["srt_spot_max"])),
            lrt_spot_min=max(int(np.floor(v["lrt_spot_min"])), 1),
            lrt_spot_max=int(np.ceil(v["lrt_spot_max"])),
        )
