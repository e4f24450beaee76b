"""Synthetic frame pairs for exercising the flight pipeline without a renderer.

Spots are pixel-integrated circular Gaussians (the exact integral of the Gaussian over each
pixel's square, via the error function), so a spot's true centre is known to machine
precision. This is a test and demo source, not a sensor model: the physical imager lives in
``avgsim.optics``.
"""

import numba
import numpy as np
from scipy.spatial.transform import Rotation
from scipy.special import erf

from avgsim.validation import check_finite, check_integer

__all__ = ["SpotFrameSource", "gaussian_spots", "random_poses", "synthetic_frame_pair"]


def _pixel_integrals(centre, sigma, lo, hi):
    """Fraction of a 1-D Gaussian falling in each pixel lo..hi (pixel i spans i +/- 0.5)."""
    edges = (np.arange(lo, hi + 2) - 0.5 - centre) / (np.sqrt(2.0) * sigma)
    return 0.5 * np.diff(erf(edges))


def gaussian_spots(shape, x, y, *, sigma, total):
    """Image of pixel-integrated Gaussian spots.

    Parameters
    ----------
    shape : (rows, cols) int
        Image size, pixels.
    x, y : (n,) array_like
        Spot centres, imager pixels (docs/conventions.md).
    sigma : float or (n,) array_like
        Gaussian standard deviation, pixels.
    total : float or (n,) array_like
        Integrated signal of each spot over the whole plane, DN; the part that falls outside
        the frame is lost, as it would be on a real imager.

    Returns
    -------
    image : (rows, cols) float64 ndarray
        The spots' signal per pixel, DN (not rounded), indexed ``image[y, x]``.

    Examples
    --------
    >>> img = gaussian_spots((32, 32), [15.3], [16.0], sigma=1.5, total=1000.0)
    >>> round(float(img.sum()), 6), round(float((img.sum(0) * np.arange(32)).sum() / 1000), 6)
    (1000.0, 15.3)
    """
    rows = check_integer("gaussian_spots", "shape[0]", shape[0], low=1)
    cols = check_integer("gaussian_spots", "shape[1]", shape[1], low=1)
    x = np.atleast_1d(check_finite("gaussian_spots", "x", x))
    y = np.atleast_1d(check_finite("gaussian_spots", "y", y))
    sigma = np.broadcast_to(check_finite("gaussian_spots", "sigma", sigma, positive=True), x.shape)
    total = np.broadcast_to(check_finite("gaussian_spots", "total", total), x.shape)
    if x.shape != y.shape or x.ndim != 1:
        raise ValueError(
            f"gaussian_spots(): x has shape {x.shape} and y {y.shape}; "
            f"expected two equal 1-D arrays"
        )
    image = np.zeros((rows, cols))
    for cx, cy, s, a in zip(x, y, sigma, total, strict=True):
        half = int(np.ceil(8.0 * s)) + 1
        x0, x1 = max(int(np.floor(cx)) - half, 0), min(int(np.ceil(cx)) + half, cols - 1)
        y0, y1 = max(int(np.floor(cy)) - half, 0), min(int(np.ceil(cy)) + half, rows - 1)
        if x0 > x1 or y0 > y1:
            continue
        gx = _pixel_integrals(cx, s, x0, x1)
        gy = _pixel_integrals(cy, s, y0, y1)
        image[y0 : y1 + 1, x0 : x1 + 1] += a * np.outer(gy, gx)
    return image


def synthetic_frame_pair(
    signal, *, common=None, offset=2.0, noise_dn=0.0, seed=None, noise_rois=None
):
    """An 8-bit foreground/background pair whose difference holds ``signal``.

    Parameters
    ----------
    signal : (rows, cols) array_like
        What only the foreground sees (the retro-reflected 850 nm return), DN.
    common : (rows, cols) array_like, optional
        What both exposures see alike (sunlit structure, hot pixels), DN.
    offset : float
        Dark level of both frames, DN.
    noise_dn : float
        Standard deviation of independent Gaussian noise added to each frame, DN.
    seed : int or numpy.random.Generator, optional
        The noise source; the same seed gives the same frames.
    noise_rois : sequence of (x0, y0, x1, y1), optional
        Draw the noise only inside these inclusive rectangles (the pixels a Track cycle
        reads); elsewhere the frames are noiseless. Default: everywhere.

    Returns
    -------
    fg, bg : (rows, cols) uint8 ndarray
        Rounded and clipped to 0-255 as an 8-bit ADC would.
    """
    signal = check_finite("synthetic_frame_pair", "signal", signal)
    if signal.ndim != 2:
        raise ValueError(
            f"synthetic_frame_pair(): signal has shape {signal.shape}; expected a 2-D image"
        )
    base = np.full(signal.shape, float(offset))
    if common is not None:
        common = check_finite("synthetic_frame_pair", "common", common)
        if common.shape != signal.shape:
            raise ValueError(
                f"synthetic_frame_pair(): common has shape {common.shape} but signal has "
                f"{signal.shape}; expected equal shapes"
            )
        base = base + common
    rng = np.random.default_rng(seed)
    fg_dn = np.empty(signal.shape, np.uint8)
    bg_dn = np.empty(signal.shape, np.uint8)
    if noise_dn > 0 and noise_rois is None:
        # the same draws, in the same order, as adding them to each frame in turn
        n_fg = rng.normal(0.0, noise_dn, signal.shape)
        n_bg = rng.normal(0.0, noise_dn, signal.shape)
        _digitise_pair(base, signal, n_fg, n_bg, fg_dn, bg_dn)
        return fg_dn, bg_dn
    fg = base + signal
    bg = base.copy()
    if noise_dn > 0:
        for x0, y0, x1, y1 in noise_rois:
            win = (slice(int(y0), int(y1) + 1), slice(int(x0), int(x1) + 1))
            fg[win] += rng.normal(0.0, noise_dn, fg[win].shape)
            bg[win] += rng.normal(0.0, noise_dn, bg[win].shape)
    _dn(fg, fg_dn)
    _dn(bg, bg_dn)
    return fg_dn, bg_dn


@numba.njit(cache=True, nogil=True)
def _dn(a, out):
    """8-bit counts of a frame: rounded half to even (as np.rint), clipped to 0-255."""
    for i in range(a.shape[0]):
        for j in range(a.shape[1]):
            out[i, j] = np.uint8(min(max(np.rint(a[i, j]), 0.0), 255.0))


@numba.njit(cache=True, nogil=True)
def _digitise_pair(base, signal, n_fg, n_bg, fg, bg):
    """``fg = dn(base + signal + n_fg)``, ``bg = dn(base + n_bg)`` in one pass (``_dn``),
    summed in the order the frames were built in, so the counts are the same."""
    for i in range(base.shape[0]):
        for j in range(base.shape[1]):
            b = base[i, j]
            fg[i, j] = np.uint8(min(max(np.rint(b + signal[i, j] + n_fg[i, j]), 0.0), 255.0))
            bg[i, j] = np.uint8(min(max(np.rint(b + n_bg[i, j]), 0.0), 255.0))


_DEG = np.pi / 180.0


def random_poses(
    n, *, range_m=(1.0, 300.0), max_tilt=40 * _DEG, fov_half=8 * _DEG, max_roll=np.pi, seed=None
):
    """Random target poses in front of the sensor, for tests and benchmarks.

    The target origin lies in a cone of half-angle ``fov_half`` about the boresight at a
    range drawn log-uniformly from ``range_m``; the tilt (angle between the target's -X face
    normal and the direction back to the sensor) is uniform in [0, max_tilt] about a random
    axis; the roll about the line of sight is uniform in [-max_roll, max_roll].

    Parameters
    ----------
    n : int
        Number of poses.
    range_m : (float, float)
        Smallest and largest range to the target origin, metres.
    max_tilt : float
        Largest tilt, radians.
    fov_half : float
        Half-angle of the cone about the boresight (+X) holding the target origin, radians.
    max_roll : float
        Largest |roll| about the line of sight, radians.
    seed : int or numpy.random.Generator, optional
        The random source; the same seed gives the same poses.

    Returns
    -------
    R_sensor_target, t_sensor : (n, 3, 3) and (n, 3) ndarray
        The pose (docs/conventions.md): target-to-sensor rotations; sensor-frame vectors to the
        target origin, metres.
    """
    rng = np.random.default_rng(seed)
    lo, hi = range_m
    r = np.exp(rng.uniform(np.log(lo), np.log(hi), n))
    # Direction within the cone (uniform over the cap's solid angle).
    cos_c = rng.uniform(np.cos(fov_half), 1.0, n)
    phi = rng.uniform(0.0, 2.0 * np.pi, n)
    sin_c = np.sqrt(1.0 - cos_c**2)
    los = np.stack([cos_c, sin_c * np.cos(phi), sin_c * np.sin(phi)], axis=-1)
    t = r[:, None] * los
    # Target +X along the line of sight (facing the sensor), rolled, then tilted.
    roll = Rotation.from_euler("x", rng.uniform(-max_roll, max_roll, (n, 1)))
    axis = np.cross([1.0, 0.0, 0.0], los)  # rotates +X onto the line of sight
    norm = np.linalg.norm(axis, axis=-1, keepdims=True)
    axis = np.where(norm > 0, axis / np.where(norm > 0, norm, 1.0), [0.0, 0.0, 1.0])
    align = Rotation.from_rotvec(axis * np.arccos(np.clip(los[:, :1], -1.0, 1.0)))
    tilt_axis = np.cross(los, rng.normal(size=(n, 3)))
    tilt_axis /= np.linalg.norm(tilt_axis, axis=-1, keepdims=True)
    tilt = Rotation.from_rotvec(tilt_axis * rng.uniform(0.0, max_tilt, n)[:, None])
    R = (tilt * align * roll).as_matrix()
    return R, t


class SpotFrameSource:
    """A frame source for the flight sensor: targets drawn as Gaussian spots, not rendered.

    Projects every reflector of the ILOAD's SRT and LRT at the truth of the exposure
    through the inverse of eqs 3-5 and draws a pixel-integrated Gaussian spot of fixed total
    for each one inside the frame, plus noise. Laser powers and exposure are ignored: this
    tests the logic, not the radiometry. Called as ``source(request, pose)`` with the
    sensor's ImagingRequest and ``pose = (R_sensor_target, t_sensor)``, as every frame
    source is (``avgsim.sim.source``), it returns the pair ``(fg, bg)``, ``(rows, cols)``
    uint8 frames in DN.

    Parameters
    ----------
    iload : Iload
        Its targets, imager calibration and frame size are drawn.
    sigma_px, total_dn : float
        Spot width (pixels) and integrated signal (DN).
    noise_dn, offset_dn : float
        Frame noise and dark level, DN.
    extras : callable, optional
        ``extras(time, rng) -> (x, y, total, fg_only[, sigma])`` arrays of additional spots
        (sun glints, hot pixels, flares, the sun's disc, the other target's reflections...).
        ``fg_only`` spots appear in the foreground only, so differencing keeps them;
        ``sigma`` (pixels, per spot) defaults to ``sigma_px``.
    hidden : callable, optional
        ``hidden(time) -> set`` of (role, index) reflectors not drawn (occlusion).
    seed : int
        Seed of the frame noise and of ``extras``' random source.
    roi_noise_only : bool
        For requests with ROIs (Track), draw the noise only inside them: the sensor reads
        nothing else, and a frame costs a fraction of a full one (campaigns).
    """

    def __init__(
        self,
        iload,
        *,
        sigma_px=1.2,
        total_dn=1500.0,
        noise_dn=1.0,
        offset_dn=3.0,
        extras=None,
        hidden=None,
        seed=0,
        roi_noise_only=False,
    ):
        self.iload = iload
        self.sigma_px, self.total_dn = sigma_px, total_dn
        self.noise_dn, self.offset_dn = noise_dn, offset_dn
        self.extras, self.hidden = extras, hidden
        self.roi_noise_only = bool(roi_noise_only)
        self.rng = np.random.default_rng(seed)
        self._last, self._count = None, 0
        self._draw_key = int(seed) if isinstance(seed, int | np.integer) else 0

    def noise_draws(self, box, draws):
        """More noise draws of a window of the last pair: the same spots, independent noise.

        Seeded by the source's seed, the pair's count and the window.

        Parameters
        ----------
        box : (x0, y0, x1, y1) int
            The window, inclusive imager pixel bounds.
        draws : int
            Number of draws.

        Returns
        -------
        fg, bg : (draws, h, w) uint8 ndarray
            Foreground and background stacks of the window, DN.

        Raises
        ------
        RuntimeError
            Before the source has made a pair.
        """
        if self._last is None:
            raise RuntimeError("SpotFrameSource.noise_draws(): no pair has been made yet")
        signal, common, count = self._last
        x0, y0, x1, y1 = (int(v) for v in box)
        win = (slice(y0, y1 + 1), slice(x0, x1 + 1))
        base = np.full(signal[win].shape, float(self.offset_dn))
        if common is not None:
            base = base + common[win]
        rng = np.random.default_rng([self._draw_key, count, x0, y0])
        shape = (int(draws), *base.shape)
        fg = base + signal[win] + rng.normal(0.0, self.noise_dn, shape)
        bg = base + rng.normal(0.0, self.noise_dn, shape)
        to_dn = lambda a: np.clip(np.rint(a), 0, 255).astype(np.uint8)  # noqa: E731
        return to_dn(fg), to_dn(bg)

    def reflector_pixels(self, R_sensor_target, t_sensor):
        """Imager (x, y) of every reflector at a pose.

        Parameters
        ----------
        R_sensor_target : (3, 3) ndarray
        t_sensor : (3,) ndarray
            Metres, sensor frame.

        Returns
        -------
        dict of str -> (n, 2) ndarray
            ``{"srt": ..., "lrt": ...}``: imager pixel coordinates (x, y) of each target's n
            reflectors (inside the frame or not).
        """
        out = {}
        for role in ("srt", "lrt"):
            target = getattr(self.iload, role)
            x, y = target.project(R_sensor_target, t_sensor, self.iload.imager)
            out[role] = np.column_stack([x, y])
        return out

    def __call__(self, request, pose):
        """The frame pair of ``request`` with the reflectors at ``pose``.

        Parameters
        ----------
        request : ImagingRequest
            Its time (s) is passed to ``extras`` and ``hidden``; its ROIs bound the noise
            with ``roi_noise_only``.
        pose : tuple of ndarray
            ``(R_sensor_target (3, 3), t_sensor (3,) m)`` at the exposure.

        Returns
        -------
        fg, bg : (rows, cols) uint8 ndarray
        """
        shape = (self.iload.rows, self.iload.cols)
        xs, ys, totals, fg_only, sigmas = [], [], [], [], []
        hidden = self.hidden(request.time) if self.hidden else set()
        for role, xy in self.reflector_pixels(*pose).items():
            for k, (x, y) in enumerate(xy):
                if (role, k) not in hidden:
                    xs.append(x)
                    ys.append(y)
                    totals.append(self.total_dn)
                    fg_only.append(True)
                    sigmas.append(self.sigma_px)
        if self.extras is not None:
            ex, ey, et, ef, *es = self.extras(request.time, self.rng)
            xs += list(ex)
            ys += list(ey)
            totals += list(et)
            fg_only += list(ef)
            sigmas += (
                list(np.broadcast_to(es[0], np.shape(ex))) if es else [self.sigma_px] * len(ex)
            )
        xs, ys, totals, fg_only, sigmas = map(np.asarray, (xs, ys, totals, fg_only, sigmas))
        reach = 10 + 4 * sigmas
        inside = (xs > -reach) & (xs < shape[1] + reach) & (ys > -reach) & (ys < shape[0] + reach)
        fgo = inside & fg_only.astype(bool)
        both = inside & ~fg_only.astype(bool)
        signal = gaussian_spots(shape, xs[fgo], ys[fgo], sigma=sigmas[fgo], total=totals[fgo])
        common = (
            gaussian_spots(shape, xs[both], ys[both], sigma=sigmas[both], total=totals[both])
            if both.any()
            else None
        )
        rois = getattr(request, "rois", None) if self.roi_noise_only else None
        self._count += 1
        self._last = (signal, common, self._count)
        return synthetic_frame_pair(
            signal,
            common=common,
            offset=self.offset_dn,
            noise_dn=self.noise_dn,
            seed=self.rng,
            noise_rois=rois,
        )
