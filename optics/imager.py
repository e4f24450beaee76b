"""The imager: radiance at the lens -> electrons -> 8-bit counts (docs/optics.md).

Mean signal electrons of a pixel, for band radiance L (W m^-2 sr^-1) at wavelength lambda::

    N_e = L * A_pupil * Omega_pixel * tau_optics * QE(lambda) * t_exp * lambda / (h c)

(A_pupil in m^2, Omega_pixel in sr from the lens model so that off-axis fall-off follows,
t_exp in s, h c / lambda the photon energy in J.)

Noise and defects, in this order (each seeded; fixed patterns from ``pattern_seed``, frame
noise from the frame's own seed):

1. PRNU: the signal times a fixed gain map (1 + prnu * N(0, 1)).
2. Dark current: ``dark_current * t_exp`` electrons, and hot pixels (a fixed fraction with
   ``hot_pixel_current``).
3. Optional optical PSF (diffraction at the band and f-number, as a Gaussian of
   sigma = 0.42 lambda N) on the signal electrons.
4. Shot noise on signal + dark electrons, and read noise: by default one Gaussian of
   variance ``mean + read_noise^2`` (exact in mean and variance; the Poisson skew is far
   below one count at this gain), drawn by the compiled ziggurat of ``_random``;
   ``exact_poisson=True`` draws Poisson then Gaussian with numpy (slower).
5. DSNU: a fixed offset map of ``dsnu`` electrons RMS.
6. Full-well clipping (optional blooming: the excess spills down the column).
7. Gain (DN per electron), offset (DN), rounding, 8-bit saturation at 255.
"""

from dataclasses import dataclass

import numpy as np

from avgsim.optics.spectra import photon_energy, qe
from avgsim.validation import check_finite

__all__ = ["PAIR_BANDS_NM", "ImagerModel", "layer_set_problems"]

#: The bands of a frame pair's two exposures, nm: the foreground laser's (850, which the
#: targets' filters pass) and the background laser's (808, which they absorb).
PAIR_BANDS_NM = (850.0, 808.0)


def layer_set_problems(names, camera):
    """What keeps a set of radiance layers from composing into a frame pair.

    The pair's two exposures need both lasers' layers (``laser.850`` and ``laser.808``:
    one missing would be read as a laser that is off, a dark exposure, in silence), and
    every layer's band must be one the camera has a transmittance for (the optics pass it).

    Parameters
    ----------
    names : iterable of str
        Layer names, ``"<source>.<band nm>"``.
    camera : CameraModel
        The camera the layers were rendered with (its ``transmittance`` bands).

    Returns
    -------
    list of str
        One sentence per problem; empty when the layers compose.
    """
    names = list(names)
    out = []
    for band in PAIR_BANDS_NM:
        if f"laser.{band:g}" not in names:
            out.append(
                f"no laser.{band:g} layer: a frame pair needs both lasers' layers (laser.850 "
                f"for the foreground exposure, laser.808 for the background)"
            )
    bands = sorted(camera.transmittance)
    for name in names:
        _, _, b = name.partition(".")
        try:
            band = float(b)
        except ValueError:
            out.append(f"layer {name!r} is not '<source>.<band nm>'")
            continue
        if band not in camera.transmittance:
            out.append(
                f"layer {name} is at {band:g} nm, where the camera has no transmittance "
                f"(its bands: {', '.join(f'{x:g}' for x in bands)} nm)"
            )
    return out


@dataclass(frozen=True)
class ImagerModel:
    """An 8-bit NIR CMOS imager.

    Defaults: a CMV12000-class sensor (AMS datasheet: 13.5 ke- full well, 13 e- read noise,
    125 e-/s dark current at 25 C; NIR-enhanced QE), its full well mapped to 255 DN, 1%
    PRNU (the datasheet's < 1%), 3 e- DSNU.

    All quantities SI: electrons, seconds, DN.

    Parameters
    ----------
    rows, cols : int
        Imager size, pixels (> 0).
    full_well : float
        Full-well capacity, electrons (> 0).
    read_noise : float
        Read noise, electrons RMS.
    dark_current : float
        Dark current, electrons per second.
    gain : float
        Conversion gain, DN per electron (> 0).
    offset : float
        Black level, DN.
    prnu : float
        Photo-response non-uniformity, relative RMS of the fixed gain map.
    dsnu : float
        Dark-signal non-uniformity, electrons RMS of the fixed offset map.
    hot_pixel_fraction : float
        Fraction of the pixels that are hot.
    hot_pixel_current : float
        Extra dark current of a hot pixel, electrons per second.
    blooming : bool
        Spill the charge above the full well down the column.
    psf : bool
        Blur the signal electrons by the optical PSF (module docstring, step 3).
    qe_variant : str
        The QE curve, ``"nir"`` or ``"standard"`` (avgsim.optics.qe).
    qe_bands : tuple of (float, float)
        QE at the bands, ``((wavelength_nm, qe), ...)``, nanometres and electrons per
        photon; empty: the ``qe_variant`` curve.
    pattern_seed : int
        Seed of the fixed patterns (PRNU, DSNU, hot pixels).
    exact_poisson : bool
        Draw Poisson shot noise then Gaussian read noise with numpy (slower) instead of
        one Gaussian of the same mean and variance.
    shot_noise : bool
        False turns photon and dark shot noise off (for validation).
    """

    rows: int = 1024
    cols: int = 1024
    full_well: float = 13500.0  # e-
    read_noise: float = 13.0  # e- RMS
    dark_current: float = 125.0  # e-/s
    gain: float = 255.0 / 13500.0  # DN per e-
    offset: float = 3.0  # DN
    prnu: float = 0.01  # relative RMS
    dsnu: float = 3.0  # e- RMS
    hot_pixel_fraction: float = 2e-5
    hot_pixel_current: float = 2e4  # e-/s
    blooming: bool = False
    psf: bool = False
    qe_variant: str = "nir"
    #: QE at the bands, ((wavelength_nm, qe), ...); empty: the ``qe_variant`` curve
    qe_bands: tuple = ()
    pattern_seed: int = 0
    exact_poisson: bool = False
    shot_noise: bool = True  # False turns photon and dark shot noise off (for validation)

    def __post_init__(self):
        for name in ("full_well", "gain"):
            check_finite("ImagerModel", name, getattr(self, name), positive=True)
        for name in (
            "read_noise",
            "dark_current",
            "offset",
            "prnu",
            "dsnu",
            "hot_pixel_fraction",
            "hot_pixel_current",
        ):
            if not check_finite("ImagerModel", name, getattr(self, name)) >= 0:
                raise ValueError(f"ImagerModel(): {name} is {getattr(self, name)}; expected >= 0")
        if self.rows <= 0 or self.cols <= 0:
            raise ValueError(f"ImagerModel(): size {self.rows}x{self.cols}; expected positive")
        for wl, q in self.qe_bands:
            check_finite("ImagerModel", "qe_bands wavelength", wl, positive=True)
            if not 0 < check_finite("ImagerModel", "qe_bands", q) <= 1:
                raise ValueError(f"ImagerModel(): QE at {wl} nm is {q}; expected (0, 1]")

    def quantum_efficiency(self, wavelength_nm):
        """Electrons per photon at a band.

        ``qe_bands``'s value there, else the ``qe_variant`` curve (avgsim.optics.qe).

        Parameters
        ----------
        wavelength_nm : float
            Band wavelength, nanometres; with ``qe_bands``, one of its wavelengths.

        Returns
        -------
        float
            Quantum efficiency, electrons per photon.
        """
        for wl, q in self.qe_bands:
            if float(wl) == float(wavelength_nm):
                return float(q)
        if self.qe_bands:
            raise ValueError(
                f"ImagerModel.quantum_efficiency(): no QE at {wavelength_nm} nm; qe_bands has "
                f"{[float(wl) for wl, _ in self.qe_bands]}"
            )
        return float(qe(wavelength_nm, variant=self.qe_variant))

    # -- fixed patterns ---------------------------------------------------------------------

    def patterns(self):
        """The fixed PRNU gain map, DSNU offset map (e-) and hot-pixel mask, from pattern_seed.

        Computed once per (seed, size, amplitudes) and cached: they are fixed by definition.
        All three are read-only and indexed ``[y, x]``.

        Returns
        -------
        prnu : (rows, cols) float32 ndarray
            Gain map ``1 + prnu * N(0, 1)``, dimensionless.
        dsnu : (rows, cols) float32 ndarray
            Offset map, electrons.
        hot : (rows, cols) float32 ndarray
            The hot-pixel mask times ``hot_pixel_current``: extra dark current, electrons
            per second (0 at the other pixels).
        """
        key = (
            self.pattern_seed,
            self.rows,
            self.cols,
            self.prnu,
            self.dsnu,
            self.hot_pixel_fraction,
        )
        if key not in _PATTERN_CACHE:
            if len(_PATTERN_CACHE) > 4:
                _PATTERN_CACHE.clear()
            _PATTERN_CACHE[key] = self._make_patterns()
        return _PATTERN_CACHE[key]

    def _make_patterns(self):
        rng = np.random.default_rng([self.pattern_seed, 0x5EED])
        shape = (self.rows, self.cols)
        prnu = 1.0 + self.prnu * rng.standard_normal(shape, dtype=np.float32)
        dsnu = self.dsnu * rng.standard_normal(shape, dtype=np.float32)
        hot = rng.random(shape, dtype=np.float32) < self.hot_pixel_fraction
        hot_e_s = hot.astype(np.float32) * np.float32(self.hot_pixel_current)
        for a in (prnu, dsnu, hot_e_s):
            a.setflags(write=False)
        return prnu, dsnu, hot_e_s

    # -- radiometry ------------------------------------------------------------------------

    def signal_electrons(self, radiance, wavelength_nm, exposure, camera, *, window=None):
        """Mean signal electrons per pixel (the module formula), before noise and defects.

        Parameters
        ----------
        radiance : (rows, cols), (h, w) or scalar array_like
            Band radiance at the lens, W m^-2 sr^-1 (>= 0, finite); with ``window``, that
            window's pixels.
        wavelength_nm : float
            Band wavelength, nanometres; the camera must have a transmittance there.
        exposure : float
            Exposure time, seconds (> 0).
        camera : CameraModel
            Pupil area, pixel solid angles and transmittance.
        window : (4,) int sequence, optional
            ``(x0, y0, x1, y1)``, inclusive pixel indices (docs/conventions.md): only the
            pixels of this window, ``h = y1 - y0 + 1`` rows by ``w = x1 - x0 + 1``.

        Returns
        -------
        (rows, cols) or (h, w) float32 ndarray
            Mean signal electrons, indexed ``[y, x]``.
        """
        L = np.asarray(radiance, np.float32)
        # two reductions instead of two full-size masks: NaN propagates into the minimum,
        # an infinity shows in the maximum
        if L.size and not (L.min() >= 0 and np.isfinite(L.max())):
            raise ValueError(
                "ImagerModel.signal_electrons(): radiance must be finite and >= 0 "
                "(NaN, infinite or negative values found)"
            )
        check_finite("ImagerModel.signal_electrons", "exposure", exposure, positive=True)
        tau = camera.transmittance.get(float(wavelength_nm))
        if tau is None:
            raise ValueError(
                f"ImagerModel.signal_electrons(): the camera has no transmittance at "
                f"{wavelength_nm} nm; it has {sorted(camera.transmittance)}"
            )
        omega = _solid_angles(camera)
        if window is not None:
            x0, y0, x1, y1 = (int(v) for v in window)
            omega = omega[y0 : y1 + 1, x0 : x1 + 1]
        k = np.float32(
            camera.pupil_area
            * tau
            * self.quantum_efficiency(wavelength_nm)
            * exposure
            / photon_energy(wavelength_nm)
        )
        return L * omega * k

    # -- read-out --------------------------------------------------------------------------

    def read_out(
        self, signal_e, exposure, seed, *, wavelength_nm=850.0, f_number=2.8, pixel_pitch=5.5e-6
    ):
        """8-bit frame from mean signal electrons, with noise and defects.

        Parameters
        ----------
        signal_e : (rows, cols) array_like
            Mean signal electrons (finite, >= 0), indexed ``[y, x]``.
        exposure : float
            Exposure time, seconds (> 0).
        seed : int or sequence of int
            Seed of the frame noise (any numpy ``SeedSequence`` entropy).
        wavelength_nm, f_number, pixel_pitch : float
            The optical PSF's band (nm), focal ratio and pixel pitch (m); nothing else
            depends on them.

        Returns
        -------
        frame : (rows, cols) uint8 ndarray
            The frame, DN, indexed ``[y, x]``.
        """
        e = np.ascontiguousarray(signal_e, np.float32)
        if e.shape != (self.rows, self.cols):
            raise ValueError(
                f"ImagerModel.read_out(): signal has shape {e.shape}; the imager is "
                f"{(self.rows, self.cols)}"
            )
        if not np.isfinite(e).all() or (e < 0).any():
            raise ValueError("ImagerModel.read_out(): signal electrons must be finite and >= 0")
        check_finite("ImagerModel.read_out", "exposure", exposure, positive=True)
        return self._read(e, exposure, seed, self.patterns(), wavelength_nm, f_number, pixel_pitch)

    def read_out_window(
        self,
        signal_e,
        exposure,
        seeds,
        box,
        *,
        wavelength_nm=850.0,
        f_number=2.8,
        pixel_pitch=5.5e-6,
    ):
        """Independent read-outs of one window of the imager: ``(len(seeds), h, w)`` uint8.

        ``signal_e`` is the mean signal electrons of the window ``box = (x0, y0, x1, y1)``
        (inclusive, inside the imager), its fixed patterns those pixels' (so that each draw
        is what ``read_out`` would give there, with its own noise): Monte Carlo over the
        frame noise of a few pixels (``pipeline.spots.centroid_scatter``). The optical PSF
        and blooming act within the window only.

        Parameters
        ----------
        signal_e : (h, w) array_like
            Mean signal electrons of the window (finite, >= 0), ``h = y1 - y0 + 1``,
            ``w = x1 - x0 + 1``.
        exposure : float
            Exposure time, seconds (> 0).
        seeds : sequence of (int or sequence of int)
            One frame-noise seed per read-out.
        box : (4,) int sequence
            The window ``(x0, y0, x1, y1)``, inclusive pixel indices (docs/conventions.md).
        wavelength_nm, f_number, pixel_pitch : float
            As ``read_out``'s (the optical PSF).

        Returns
        -------
        (len(seeds), h, w) uint8 ndarray
            The read-outs, DN, each indexed ``[y - y0, x - x0]``.
        """
        x0, y0, x1, y1 = (int(v) for v in box)
        if not (0 <= x0 <= x1 < self.cols and 0 <= y0 <= y1 < self.rows):
            raise ValueError(
                f"ImagerModel.read_out_window(): box {box} is not inside the "
                f"{self.cols}x{self.rows} imager"
            )
        e = np.ascontiguousarray(signal_e, np.float32)
        if e.shape != (y1 - y0 + 1, x1 - x0 + 1):
            raise ValueError(
                f"ImagerModel.read_out_window(): signal has shape {e.shape}; box {box} is "
                f"{(y1 - y0 + 1, x1 - x0 + 1)}"
            )
        if not np.isfinite(e).all() or (e < 0).any():
            raise ValueError(
                "ImagerModel.read_out_window(): signal electrons must be finite and >= 0"
            )
        check_finite("ImagerModel.read_out_window", "exposure", exposure, positive=True)
        win = (slice(y0, y1 + 1), slice(x0, x1 + 1))
        patterns = tuple(np.ascontiguousarray(a[win]) for a in self.patterns())
        optics = (wavelength_nm, f_number, pixel_pitch)
        return np.stack([self._read(e, exposure, sd, patterns, *optics) for sd in seeds])

    def _read(self, e, exposure, seed, patterns, wavelength_nm, f_number, pixel_pitch):
        prnu, dsnu, hot = patterns
        if self.psf:
            sigma_px = 0.42 * wavelength_nm * 1e-9 * f_number / pixel_pitch
            from scipy import ndimage

            e = ndimage.gaussian_filter(e * prnu, sigma_px, mode="constant")
            prnu = np.ones_like(prnu)
        from avgsim.optics._exposure import digitise, expose, seed_state  # numba, on first use

        dark = np.float32(self.dark_current * exposure)
        electrons = np.empty_like(e)
        if self.exact_poisson and self.shot_noise:
            rng = np.random.default_rng(seed)
            shot = rng.poisson(e * prnu + dark + hot * np.float32(exposure)).astype(np.float32)
            z = rng.standard_normal(e.shape, dtype=np.float32)
            electrons = shot + np.float32(self.read_noise) * z + dsnu
        else:
            expose(
                e,
                prnu,
                hot,
                dark,
                np.float32(exposure),
                np.float32(self.read_noise),
                dsnu,
                1.0 if self.shot_noise else 0.0,
                seed_state(seed),
                electrons,
            )
        if self.blooming:
            electrons = _bloom(electrons, self.full_well)
        out = np.empty(e.shape, np.uint8)
        digitise(
            electrons,
            np.float32(self.full_well),
            np.float32(self.gain),
            np.float32(self.offset),
            out,
        )
        return out

    def frame_pair(self, layers, camera, *, fg_power_w, bg_power_w, exposure_s, seed=0):
        """Foreground and background frames composed from linear radiance layers.

        The laser of each exposure is seen in its own band only (``PAIR_BANDS_NM``: the
        foreground at 850 nm, the background at 808 nm); every other source (sun, Earth
        albedo) is seen in *both* exposures through every band of the camera's filter,
        since one camera behind one filter (passing both laser lines) takes both: sunlight
        does not know which laser is on. Each ambient layer is converted to electrons at
        its own band's QE and transmittance, and the sum is the same ambient signal in both
        frames, which the difference removes up to noise and saturation.

        Parameters
        ----------
        layers : dict of str -> (rows, cols) array_like
            Radiance per source and band at unit power, W m^-2 sr^-1, keyed
            ``"<source>.<band>"``: the laser layers ``"laser.850"`` and ``"laser.808"`` are
            at 1 W of laser power; any other source (``"sun.850"``, ``"earth.808"``, ...) is
            radiance as it is, in the band of the camera's filter it names.
        camera : CameraModel
            Pupil area, pixel solid angles, transmittance per band, f-number and pixel
            pitch.
        fg_power_w, bg_power_w : float
            Laser powers of the two exposures, W.
        exposure_s : float
            The exposure time of each, s.
        seed : int
            Frame noise seed; the two exposures get independent streams.

        Returns
        -------
        fg, bg : (rows, cols) uint8 ndarray
            The foreground and background frames, DN, indexed ``[y, x]``.
        """
        means = self.pair_electrons(
            layers, camera, fg_power_w=fg_power_w, bg_power_w=bg_power_w, exposure_s=exposure_s
        )
        return self.read_pair(means, camera, exposure_s=exposure_s, seed=seed)

    def read_pair(self, means, camera, *, exposure_s, seed=0):
        """The foreground and background frames of mean electrons ``means = (fg, bg)``.

        Each exposure is read out (``read_out``) with its own noise stream of ``seed``.

        Parameters
        ----------
        means : pair of (rows, cols) array_like
            Mean signal electrons ``(fg, bg)``, as ``pair_electrons`` gives them.
        camera : CameraModel
            F-number and pixel pitch (for the optical PSF).
        exposure_s : float
            The exposure time of each, s.
        seed : int
            Frame noise seed; exposure ``k`` (0 foreground, 1 background) draws from
            ``[seed, k]``.

        Returns
        -------
        fg, bg : (rows, cols) uint8 ndarray
            The foreground and background frames, DN, indexed ``[y, x]``.
        """
        frames = [
            self.read_out(
                e,
                exposure_s,
                [seed, k],
                wavelength_nm=band,
                f_number=camera.f_number,
                pixel_pitch=camera.pixel_pitch,
            )
            for k, (e, band) in enumerate(zip(means, PAIR_BANDS_NM, strict=True))
        ]
        return frames[0], frames[1]

    def read_pair_windows(
        self, layers, camera, boxes, *, fg_power_w, bg_power_w, exposure_s, seed=0
    ):
        """The pair of ``frame_pair`` read out inside ``boxes`` only: ``(fg, bg, means)``.

        For a reader of those windows alone (the flight sensor in Track reads its ROIs and
        nothing else). Each window is composed and read out as ``read_out_window`` does
        (its own noise stream of ``seed``, the window and the exposure; the optical PSF and
        blooming act within it); a pixel in several windows is the last one's. Outside them
        a frame holds the noiseless level of the dark signal. ``means`` are the mean
        electrons ``(fg, bg)``, full frames that are 0 outside the windows. Four full-frame
        layers cost ~30 ms to compose; a few ROIs, a millisecond.

        Parameters
        ----------
        layers : dict of str -> (rows, cols) array_like
            Radiance layers, W m^-2 sr^-1, as for ``frame_pair``.
        camera : CameraModel
            As for ``frame_pair``.
        boxes : sequence of (4,) int
            The windows ``(x0, y0, x1, y1)``, inclusive pixel indices (docs/conventions.md),
            clipped to the imager; a window wholly outside it is skipped.
        fg_power_w, bg_power_w, exposure_s : float
            As for ``frame_pair`` (W, W, s).
        seed : int or sequence of int
            Frame noise seed.

        Returns
        -------
        fg, bg : (rows, cols) uint8 ndarray
            The foreground and background frames, DN, indexed ``[y, x]``.
        means : tuple of 2 (rows, cols) float32 ndarray
            Mean signal electrons ``(fg, bg)``, 0 outside the windows.
        """
        shape = (self.rows, self.cols)
        means = (np.zeros(shape, np.float32), np.zeros(shape, np.float32))
        level = np.empty((1, 1), np.uint8)
        dark = np.full((1, 1), self.dark_current * exposure_s, np.float32)
        from avgsim.optics._exposure import digitise

        digitise(dark, np.float32(self.full_well), np.float32(self.gain),
                  np.float32(self.offset), level)  # fmt: skip
        frames = [np.full(shape, level[0, 0], np.uint8) for _ in PAIR_BANDS_NM]
        for box in boxes:
            x0, y0 = max(int(box[0]), 0), max(int(box[1]), 0)
            x1, y1 = min(int(box[2]), self.cols - 1), min(int(box[3]), self.rows - 1)
            if x1 < x0 or y1 < y0:
                continue
            win = (slice(y0, y1 + 1), slice(x0, x1 + 1))
            e_pair = self.pair_electrons(
                {name: np.asarray(layer)[win] for name, layer in layers.items()},
                camera,
                fg_power_w=fg_power_w,
                bg_power_w=bg_power_w,
                exposure_s=exposure_s,
                window=(x0, y0, x1, y1),
            )
            for k, (e, band) in enumerate(zip(e_pair, PAIR_BANDS_NM, strict=True)):
                means[k][win] = e
                frames[k][win] = self.read_out_window(
                    e,
                    exposure_s,
                    [[*np.atleast_1d(seed).tolist(), k, x0, y0]],
                    (x0, y0, x1, y1),
                    wavelength_nm=band,
                    f_number=camera.f_number,
                    pixel_pitch=camera.pixel_pitch,
                )[0]
        return frames[0], frames[1], means

    def pair_electrons(self, layers, camera, *, fg_power_w, bg_power_w, exposure_s, window=None):
        """The mean signal electrons ``(fg, bg)`` of the pair ``frame_pair`` reads out.

        Before noise and defects; of the pixels of ``window`` when the layers are that
        window's.

        Parameters
        ----------
        layers : dict of str -> (rows, cols) or (h, w) array_like
            Radiance layers, W m^-2 sr^-1, as for ``frame_pair``; with ``window``, that
            window's pixels.
        camera : CameraModel
            Pupil area, pixel solid angles and transmittance per band.
        fg_power_w, bg_power_w, exposure_s : float
            As for ``frame_pair`` (W, W, s).
        window : (4,) int sequence, optional
            ``(x0, y0, x1, y1)``, inclusive pixel indices (docs/conventions.md),
            ``h = y1 - y0 + 1`` rows by ``w = x1 - x0 + 1``.

        Returns
        -------
        fg, bg : (rows, cols) or (h, w) float32 ndarray
            Mean signal electrons of the two exposures, indexed ``[y, x]``.
        """
        shape = (
            (self.rows, self.cols)
            if window is None
            else (int(window[3]) - int(window[1]) + 1, int(window[2]) - int(window[0]) + 1)
        )
        ambient_per_s = None  # electrons per second of every non-laser source, all bands
        for name, layer in layers.items():
            source, _, lb = name.partition(".")
            if source == "laser":
                continue
            e = self.signal_electrons(layer, float(lb), 1.0, camera, window=window)
            ambient_per_s = e if ambient_per_s is None else ambient_per_s + e
        means = []
        for band, power in zip(PAIR_BANDS_NM, (fg_power_w, bg_power_w), strict=True):
            laser = layers.get(f"laser.{band:g}")
            e = (
                np.zeros(shape, np.float32)
                if laser is None
                else self.signal_electrons(
                    np.float32(power) * laser, band, exposure_s, camera, window=window
                )
            )
            if ambient_per_s is not None:
                e = e + np.float32(exposure_s) * ambient_per_s
            means.append(e)
        return means[0], means[1]


_SOLID_ANGLE_CACHE = {}
_PATTERN_CACHE = {}


def _solid_angles(camera):
    key = (camera.lensmodel, camera.intrinsics.tobytes(), camera.imagersize)
    if key not in _SOLID_ANGLE_CACHE:
        _SOLID_ANGLE_CACHE.clear()
        _SOLID_ANGLE_CACHE[key] = camera.pixel_solid_angles().astype(np.float32)
    return _SOLID_ANGLE_CACHE[key]


def _bloom(electrons, full_well):
    """Spill charge above the full well down the column (a simple blooming model).

    The loop is over rows (vectorised along each row), from the first that overflows until
    the charge has settled; the last row keeps what reaches it (clipped at the full well).
    """
    out = electrons.copy()
    rows = np.flatnonzero((out > full_well).any(axis=1))
    if rows.size == 0:
        return out
    for y in range(rows[0], out.shape[0] - 1):
        excess = np.maximum(out[y] - full_well, 0.0)
        if not excess.any():
            if y >= rows[-1]:
                break
            continue
        out[y] -= excess
        out[y + 1] += excess
    return out
