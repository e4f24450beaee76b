"""The camera model: an mrcal lens model plus the sensor's axes and optics (docs/optics.md).

``CameraModel`` wraps any mrcal LENSMODEL_* (read from or written to a ``.cameramodel`` file,
so a real calibrated camera can be dropped in) with what the renderer and the imager need:
the imager-to-sensor axis mapping, pixel pitch, f-number (entrance pupil), focus distance
and the optics transmittance per band.

Frames. mrcal's camera frame has x right, y down, z forward; avgsim's sensor frame has +X
forward, +Y toward positive azimuth, +Z down (docs/conventions.md). ``R_camera_sensor``
maps sensor vectors into the camera frame. The default is the mapping seed 002's eqs 3-5
imply: a sensor direction is proportional to (FL, -Y_C, -X_C), i.e. camera
``(x, y, z) = (-Z, -Y, X)`` of the sensor. It is improper (a mirror image, determinant -1);
a proper mapping (e.g. ``(Y, Z, X)``) may be given instead.
"""

import warnings
from dataclasses import dataclass, field

import numpy as np

with warnings.catch_warnings():
    warnings.simplefilter("ignore")
    import mrcal

from avgsim.validation import check_finite, check_input_file

__all__ = ["EQ345_CAMERA_FROM_SENSOR", "FILTER_BANDWIDTH_NM", "CameraModel"]

#: The illustrative camera's band-pass filter width per laser band, nm: how much sunlight it
#: admits around each line (the scene files', the sensor descriptions' and the renderer's
#: default).
FILTER_BANDWIDTH_NM = 4.0
#: Camera (mrcal) axes from sensor axes as eqs 3-5 imply: (x, y, z) = (-Z, -Y, X).
EQ345_CAMERA_FROM_SENSOR = np.array([[0.0, 0.0, -1.0], [0.0, -1.0, 0.0], [1.0, 0.0, 0.0]])


def _concentric_disc(uv):
    """Shirley-Chiu concentric map of the unit square onto the unit disc, (..., 2)."""
    a = 2.0 * uv[..., 0] - 1.0
    b = 2.0 * uv[..., 1] - 1.0
    first = np.abs(a) > np.abs(b)
    with np.errstate(divide="ignore", invalid="ignore"):
        r = np.where(first, a, b)
        phi = np.where(first, (np.pi / 4) * b / a, np.pi / 2 - (np.pi / 4) * a / b)
    phi = np.where((a == 0) & (b == 0), 0.0, phi)
    return np.stack([r * np.cos(phi), r * np.sin(phi)], axis=-1)


@dataclass(frozen=True, eq=False)
class CameraModel:
    """Lens model (mrcal), axes and optics of the sensor camera.

    Parameters
    ----------
    lensmodel : str
        An mrcal lens model name, e.g. "LENSMODEL_OPENCV8".
    intrinsics : (N,) array_like
        Its intrinsics (fx, fy, cx, cy, distortion...), pixels.
    imagersize : (int, int)
        (width, height) in pixels.
    R_camera_sensor : (3, 3) array_like
        Orthogonal matrix (proper or improper) from sensor to camera axes.
    pixel_pitch : float
        Metres.
    f_number : float
        Focal ratio; the entrance pupil diameter is the focal length over it.
    focus_distance : float
        Metres, along the boresight.
    transmittance : dict of float -> float
        Optics transmittance per band (wavelength, nm).
    diffraction : bool
        The lens's diffraction in the rendered image (``blur_sigma_px``): the Airy core of
        the entrance pupil at the band, as a Gaussian of sigma ``0.42 lambda N`` in the image
        plane, convolved with the pixel (docs/optics.md). False: geometric optics alone.
    """

    lensmodel: str
    intrinsics: np.ndarray
    imagersize: tuple = (1024, 1024)
    R_camera_sensor: np.ndarray = field(default_factory=lambda: EQ345_CAMERA_FROM_SENSOR.copy())
    pixel_pitch: float = 5.5e-6
    f_number: float = 2.8
    focus_distance: float = 30.0
    transmittance: dict = field(default_factory=lambda: {808.0: 0.9, 850.0: 0.9})
    diffraction: bool = False

    def __post_init__(self):
        where = "CameraModel"
        try:
            n = mrcal.lensmodel_num_params(self.lensmodel)
        except Exception:
            raise ValueError(
                f"{where}(): unknown lens model {self.lensmodel!r}; expected an mrcal "
                f"LENSMODEL_* name such as 'LENSMODEL_OPENCV8' or 'LENSMODEL_PINHOLE'"
            ) from None
        intr = check_finite(where, "intrinsics", self.intrinsics)
        if intr.shape != (n,):
            raise ValueError(f"{where}(): {self.lensmodel} takes {n} intrinsics; got {intr.shape}")
        if intr[0] <= 0 or intr[1] <= 0:
            raise ValueError(f"{where}(): focal lengths fx, fy must be > 0 (got {intr[:2]})")
        object.__setattr__(self, "intrinsics", intr.copy())
        w, h = (int(v) for v in self.imagersize)
        if w <= 0 or h <= 0:
            raise ValueError(f"{where}(): imagersize is {self.imagersize}; expected positive")
        object.__setattr__(self, "imagersize", (w, h))
        R = check_finite(where, "R_camera_sensor", self.R_camera_sensor)
        if R.shape != (3, 3) or not np.allclose(R @ R.T, np.eye(3), atol=1e-12):
            raise ValueError(f"{where}(): R_camera_sensor must be an orthogonal 3x3 matrix")
        object.__setattr__(self, "R_camera_sensor", R.copy())
        for name in ("pixel_pitch", "f_number", "focus_distance"):
            check_finite(where, name, getattr(self, name), positive=True)
        for band, t in self.transmittance.items():
            if not 0 < t <= 1:
                raise ValueError(f"{where}(): transmittance at {band} nm is {t}; expected (0, 1]")

    # -- construction --------------------------------------------------------------------

    @classmethod
    def default(cls, **kwargs):
        """The illustrative AVGS-like camera.

        1024x1024, 16 deg field of view, FL 3643 px, OPENCV8 with k1 = -0.05 (1.4 px of
        barrel distortion at the corners), 5.5 um pixels (a CMV12000-class CMOS), f/2.8 (a
        20 mm lens, 7.2 mm pupil), focused at 30 m.

        Parameters
        ----------
        **kwargs
            Other fields of the class (``imagersize``, ``R_camera_sensor``,
            ``pixel_pitch``, ...), overriding their defaults.

        Returns
        -------
        CameraModel
            An mrcal ``LENSMODEL_OPENCV8`` model.
        """
        fl = 512.0 / np.tan(np.radians(8.0))
        intr = np.array([fl, fl, 511.5, 511.5, -0.05, 0, 0, 0, 0, 0, 0, 0])
        return cls("LENSMODEL_OPENCV8", intr, **kwargs)

    @classmethod
    def pinhole(cls, fl, cx=511.5, cy=511.5, **kwargs):
        """A distortion-free camera with focal length ``fl`` pixels.

        Parameters
        ----------
        fl : float
            Focal length (fx = fy), pixels.
        cx, cy : float
            Principal point, pixels (docs/conventions.md: 511.5 is the centre of a
            1024-pixel axis).
        **kwargs
            Other fields of the class (``imagersize``, ``pixel_pitch``, ...).

        Returns
        -------
        CameraModel
            An mrcal ``LENSMODEL_PINHOLE`` model.
        """
        return cls("LENSMODEL_PINHOLE", np.array([fl, fl, cx, cy], float), **kwargs)

    @classmethod
    def read(cls, path, **optics):
        """Lens model and imager size from an mrcal ``.cameramodel`` file.

        Parameters
        ----------
        path : str or path-like
            The ``.cameramodel`` file.
        **optics
            The sensor axes and optics, which mrcal does not store (``R_camera_sensor``,
            ``pixel_pitch``, ``f_number``, ``focus_distance``, ``transmittance``), with the
            class defaults.

        Returns
        -------
        CameraModel
            The file's lens model, intrinsics and imager size.
        """
        try:
            check_input_file(path)
            m = mrcal.cameramodel(str(path))
        except Exception as e:
            raise ValueError(
                f"CameraModel.read(): cannot read {path} as an mrcal cameramodel: {e}"
            ) from None
        lensmodel, intr = m.intrinsics()
        return cls(lensmodel, intr, imagersize=tuple(int(v) for v in m.imagersize()), **optics)

    def write(self, path):
        """Write the lens model and imager size as an mrcal ``.cameramodel`` file.

        The sensor axes and optics are not written (mrcal does not store them).

        Parameters
        ----------
        path : str or path-like
            The file to write.
        """
        m = mrcal.cameramodel(
            intrinsics=(self.lensmodel, self.intrinsics), imagersize=np.array(self.imagersize)
        )
        m.write(str(path))

    # -- geometry ------------------------------------------------------------------------

    @property
    def fl(self):
        """Focal length in pixels (fx)."""
        return float(self.intrinsics[0])

    @property
    def focal_length(self):
        """Focal length, metres."""
        return self.fl * self.pixel_pitch

    @property
    def pupil_diameter(self):
        """Entrance pupil diameter, metres."""
        return self.focal_length / self.f_number

    def blur_sigma_px(self, band_nm):
        """The image-plane blur the renderer adds at a band, pixels (1 sigma per axis).

        With ``diffraction``, the Airy pattern of the entrance pupil: its core is a Gaussian
        of sigma ``0.42 lambda N`` (0.18 px at 850 nm, f/2.8 and 5.5 um pixels), which
        matters where a spot is smaller than a pixel (a reflector far away: its image and
        defocus at 300 m are 0.23 and 0.39 px in radius). 0 without.

        Parameters
        ----------
        band_nm : float
            Wavelength, nanometres.

        Returns
        -------
        float
            Pixels.

        Examples
        --------
        >>> cam = CameraModel.pinhole(3643.0, diffraction=True)
        >>> round(cam.blur_sigma_px(850.0), 4)
        0.1817
        """
        if not self.diffraction:
            return 0.0
        return 0.42 * float(band_nm) * 1e-9 * self.f_number / self.pixel_pitch

    @property
    def pupil_area(self):
        """Entrance pupil area, square metres."""
        return np.pi * self.pupil_diameter**2 / 4.0

    def project(self, p_sensor):
        """Pixel coordinates of sensor-frame points or directions.

        Parameters
        ----------
        p_sensor : (..., 3) array_like
            Points (metres) or directions, sensor frame (docs/conventions.md).

        Returns
        -------
        q : (..., 2) ndarray
            Pixel coordinates (X, Y), pixels, imager frame (docs/conventions.md).
        """
        p = np.asarray(p_sensor, np.float64)
        if p.shape[-1:] != (3,):
            raise ValueError(
                f"CameraModel.project(): p_sensor has shape {p.shape}; expected (..., 3)"
            )
        v_cam = p @ self.R_camera_sensor.T
        return mrcal.project(np.ascontiguousarray(v_cam), self.lensmodel, self.intrinsics)

    def unproject(self, q):
        """Unit sensor-frame directions of pixel coordinates, by mrcal's unprojection.

        Parameters
        ----------
        q : (..., 2) array_like
            Pixel coordinates (X, Y), pixels, imager frame (docs/conventions.md).

        Returns
        -------
        v_sensor : (..., 3) ndarray
            Unit directions, sensor frame.
        """
        q = np.asarray(q, np.float64)
        if q.shape[-1:] != (2,):
            raise ValueError(f"CameraModel.unproject(): q has shape {q.shape}; expected (..., 2)")
        v_cam = mrcal.unproject(
            np.ascontiguousarray(q), self.lensmodel, self.intrinsics, normalize=True
        )
        return v_cam @ self.R_camera_sensor  # R orthogonal: its inverse is its transpose

    def _plane_grid(self):
        """Normalised image-plane points (x/z, y/z) of the camera rays at every pixel centre,
        with a one-pixel border, (height + 2, width + 2, 2); computed once per model."""
        cache = self.__dict__.get("_grid")
        if cache is None:
            w, h = self.imagersize
            q = np.stack(np.meshgrid(np.arange(-1, w + 1), np.arange(-1, h + 1)), -1).astype(float)
            v = mrcal.unproject(np.ascontiguousarray(q), self.lensmodel, self.intrinsics)
            # where a strongly distorted model folds over (OpenCV's sample lens, k2 = -1.04:
            # a third of its imager) mrcal has no ray and returns NaN; the grid keeps NaN
            # there. Whether NaN / NaN raises numpy's "invalid" flag depends on the SIMD
            # loop the array's alignment picks, so the flag is not asked.
            with np.errstate(invalid="ignore", divide="ignore"):
                cache = v[..., :2] / v[..., 2:]
            object.__setattr__(self, "_grid", cache)
        return cache

    def unproject_fast(self, q):
        """Unit sensor-frame directions of pixel positions, by bilinear interpolation.

        Interpolates the model's image-plane points between pixel centres (exact for a
        pinhole; for smooth distortion far below a thousandth of a pixel). What the
        renderer uses: mrcal's iterative unprojection costs ~1 us a point, this ~0.05 us.

        Parameters
        ----------
        q : (..., 2) array_like
            Pixel coordinates (X, Y), pixels, imager frame (docs/conventions.md); clipped
            to one pixel beyond the imager.

        Returns
        -------
        v_sensor : (..., 3) ndarray
            Unit directions, sensor frame.
        """
        q = np.asarray(q, np.float64)
        g = self._plane_grid()
        h2, w2 = g.shape[:2]
        x = np.clip(q[..., 0] + 1.0, 0.0, w2 - 1.000001)
        y = np.clip(q[..., 1] + 1.0, 0.0, h2 - 1.000001)
        x0 = np.floor(x).astype(np.int64)
        y0 = np.floor(y).astype(np.int64)
        fx = (x - x0)[..., None]
        fy = (y - y0)[..., None]
        p = (1 - fy) * ((1 - fx) * g[y0, x0] + fx * g[y0, x0 + 1]) + fy * (
            (1 - fx) * g[y0 + 1, x0] + fx * g[y0 + 1, x0 + 1]
        )
        v = np.concatenate([p, np.ones(p.shape[:-1] + (1,))], axis=-1)
        v /= np.linalg.norm(v, axis=-1, keepdims=True)
        return v @ self.R_camera_sensor

    def pixel_solid_angles(self):
        """Solid angle of every pixel, from the lens model.

        Each pixel's four corners are unprojected; the solid angle is the area of the
        spherical quadrilateral they span (two triangles, to second order).

        Returns
        -------
        omega : (height, width) ndarray
            Solid angles, steradians, indexed ``[y, x]``.
        """
        w, h = self.imagersize
        xs = np.arange(w + 1) - 0.5
        ys = np.arange(h + 1) - 0.5
        corners = np.stack(np.meshgrid(xs, ys), axis=-1)
        v = self.unproject(corners)
        a, b, c, d = v[:-1, :-1], v[:-1, 1:], v[1:, 1:], v[1:, :-1]
        tri = lambda p, q, r: 0.5 * np.linalg.norm(np.cross(q - p, r - p), axis=-1)  # noqa: E731
        return tri(a, b, c) + tri(a, c, d)

    def camera_rays(self, q, pupil_uv):
        """Rays for a thin lens focused at ``focus_distance``: origins and unit directions.

        Parameters
        ----------
        q : (..., 2) array_like
            Pixel positions (integer pixel centres, docs/conventions.md; add sub-pixel
            offsets for anti-aliasing).
        pupil_uv : (..., 2) array_like
            Samples of the unit square, mapped to the entrance pupil (concentric map).

        Returns
        -------
        origin_sensor, direction_sensor : (..., 3) ndarray
            Ray origins (metres) and unit directions, sensor frame; ``...`` is the
            broadcast of the two inputs' leading shapes. Each ray starts on the pupil and
            passes through the point of the focus plane (camera z = focus distance) that
            the pixel's chief ray reaches.
        """
        q = np.asarray(q, np.float64)
        uv = np.asarray(pupil_uv, np.float64)
        chief = self.unproject_fast(q) @ self.R_camera_sensor.T  # camera frame, unit
        focus = chief * (self.focus_distance / chief[..., 2:3])
        disc = _concentric_disc(uv) * (0.5 * self.pupil_diameter)
        origin = np.concatenate([disc, np.zeros(disc.shape[:-1] + (1,))], axis=-1)
        origin, focus = np.broadcast_arrays(origin, focus)
        d = focus - origin
        d = d / np.linalg.norm(d, axis=-1, keepdims=True)
        return origin @ self.R_camera_sensor, d @ self.R_camera_sensor

    # -- flight corrections ------------------------------------------------------------------

    def ideal_from_measured(self, q):
        """Eq 4 done exactly by the model: measured pixels to ideal (FL-pinhole) pixels.

        The ideal pixel is the one an ideal pinhole camera of focal length FL (``fx``)
        and the same principal point would have recorded for the ray behind measured
        pixel ``q``.

        Parameters
        ----------
        q : (..., 2) array_like
            Measured pixel coordinates (X, Y), pixels, imager frame.

        Returns
        -------
        q_ideal : (..., 2) ndarray
            Ideal pixel coordinates, pixels; not finite where the lens model does not
            invert.
        """
        v_cam = mrcal.unproject(
            np.ascontiguousarray(np.asarray(q, float)), self.lensmodel, self.intrinsics
        )
        cx, cy = self.intrinsics[2:4]
        # NaN where mrcal has no ray; whether NaN / NaN raises numpy's "invalid" flag
        # depends on the SIMD loop the arrays' alignment picks (as for the grid above)
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.stack(
                [
                    cx + self.fl * v_cam[..., 0] / v_cam[..., 2],
                    cy + self.fl * v_cam[..., 1] / v_cam[..., 2],
                ],
                -1,
            )

    def measured_from_ideal(self, q_ideal):
        """Inverse of :meth:`ideal_from_measured`: ideal (FL-pinhole) pixels to measured.

        Parameters
        ----------
        q_ideal : (..., 2) array_like
            Ideal pixel coordinates (X, Y), pixels.

        Returns
        -------
        q : (..., 2) ndarray
            Measured pixel coordinates, pixels, imager frame.
        """
        q_ideal = np.asarray(q_ideal, float)
        cx, cy = self.intrinsics[2:4]
        v = np.stack(
            [
                (q_ideal[..., 0] - cx) / self.fl,
                (q_ideal[..., 1] - cy) / self.fl,
                np.ones(q_ideal.shape[:-1]),
            ],
            -1,
        )
        return mrcal.project(v, self.lensmodel, self.intrinsics)

    def fit_radial_correction(self, n=41):
        """Least-squares polynomial radial correction (eq 4) matching the lens model.

        Fits ``ideal = measured * (1 + k1 rho^2 + k2 rho^4 + k3 rho^6)``, ``rho`` the
        measured radius over FL, on an n x n grid over the imager (the points where the
        lens model inverts).

        Parameters
        ----------
        n : int
            Grid points along each imager axis.

        Returns
        -------
        k : tuple of 3 float
            The coefficients (k1, k2, k3), dimensionless.
        residual_px : float
            The largest remaining difference from the model, pixels.
        """
        w, h = self.imagersize
        cx, cy = self.intrinsics[2:4]
        g = np.stack(np.meshgrid(np.linspace(0, w - 1, n), np.linspace(0, h - 1, n)), -1)
        q = g.reshape(-1, 2)
        ideal = self.ideal_from_measured(q) - (cx, cy)
        # where the lens model does not invert (a polynomial that folds over near the
        # corners), there is nothing to match: fit the rest
        valid = np.isfinite(ideal).all(-1)
        if valid.sum() < 10:
            raise ValueError(
                f"CameraModel.fit_radial_correction(): {self.lensmodel} inverts at "
                f"{int(valid.sum())} of {len(q)} grid points; expected most of the imager"
            )
        ideal, q = ideal[valid], q[valid]
        m = q - (cx, cy)
        rho2 = np.sum(m**2, -1) / self.fl**2
        A = np.stack(
            [np.concatenate([m[:, 0] * rho2**k, m[:, 1] * rho2**k]) for k in (1, 2, 3)], -1
        )
        b = np.concatenate([ideal[:, 0] - m[:, 0], ideal[:, 1] - m[:, 1]])
        k, *_ = np.linalg.lstsq(A, b, rcond=None)
        resid = np.abs(A @ k - b).max()
        return tuple(float(v) for v in k), float(resid)
