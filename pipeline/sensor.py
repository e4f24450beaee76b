"""The flight sensor: modes, timing, commands and responses (seed 002, section II).

:class:`Sensor` is a state machine driven by commands and by a simulated clock (never the
wall clock). A host drives it like this::

    sensor = Sensor(iload)
    sensor.command(AcquisitionCommand(range_estimate=50.0))
    while (request := sensor.request()) is not None:
        fg, bg = frame_source(request)          # laser powers, exposure, threshold, ROIs, time
        for response in sensor.step(fg, bg):
            ...

Modes and rates (docs/flight-sensor.md): Spot, Acquisition, Segment and Diagnostic image at
5 Hz; Track images at 10 Hz, averages the spot data of each pair of cycles and reports at
5 Hz. Track is never commanded: Acquisition enters it on the cycle after a target is found,
and it falls back to Acquisition on the cycle after neither target is found.
"""

import math
import zlib
from dataclasses import dataclass
from enum import StrEnum
from typing import ClassVar

import numpy as np

from avgsim.pipeline import messages as msg
from avgsim.pipeline.attitude import rotation_angle
from avgsim.pipeline.azel import v_sensor_from_azel, xy_to_azel
from avgsim.pipeline.centroid import CENTROID_ESTIMATORS, FIT_MAX_SPAN_PX, gaussian_centroids
from avgsim.pipeline.iload import Iload, IloadError
from avgsim.pipeline.pattern import companions_seen, recognise
from avgsim.pipeline.segments import line_segments
from avgsim.pipeline.spots import cluster_centroid, group_spots, spot_span
from avgsim.pipeline.track import (
    TargetTrack,
    associate,
    carried_pose,
    drop_merged,
    pair_average,
    predicted_boxes,
    solve_target,
    spots_near,
)
from avgsim.validation import check_frame

__all__ = [
    "MODES",
    "PERIOD",
    "TRANSITIONS",
    "ImagingRequest",
    "Mode",
    "Sensor",
    "SensorError",
    "merge_rois",
]


class Mode(StrEnum):
    """The sensor's modes (seed 002). Members compare equal to their names as strings."""

    STANDBY = "standby"
    SPOT = "spot"
    ACQUISITION = "acquisition"
    TRACK = "track"
    DIAGNOSTIC = "diagnostic"
    MAINTENANCE = "maintenance"
    SEGMENT = "segment"


MODES = tuple(m.value for m in Mode)
#: Imaging period per imaging mode, s (Track images at 10 Hz and reports at 5 Hz).
PERIOD = {Mode.SPOT: 0.2, Mode.ACQUISITION: 0.2, Mode.SEGMENT: 0.2, Mode.DIAGNOSTIC: 0.2,
          Mode.TRACK: 0.1}  # fmt: skip
_OPERATIONAL = frozenset({Mode.STANDBY, Mode.SPOT, Mode.ACQUISITION, Mode.TRACK,
                          Mode.DIAGNOSTIC, Mode.SEGMENT})  # fmt: skip
_EVERY = frozenset(Mode)
#: Track's own events: a target found in Acquisition, both targets lost in Track.
FOUND, LOST = "a target found", "both targets lost"
#: Every way the mode changes, in one table: event -> (the modes it may happen in, the mode
#: it enters; None: it stays). The commands' events are their classes (a command is refused
#: in the other modes); Track is never commanded, it is entered and left on Track's own
#: events (seed 002).
TRANSITIONS = {
    msg.StandbyCommand: (_EVERY, Mode.STANDBY),
    msg.SpotCommand: (_OPERATIONAL, Mode.SPOT),
    msg.AcquisitionCommand: (_OPERATIONAL, Mode.ACQUISITION),
    msg.SegmentCommand: (_OPERATIONAL, Mode.SEGMENT),
    msg.DiagnosticCommand: (_OPERATIONAL, Mode.DIAGNOSTIC),
    msg.ResetCommand: (_EVERY, Mode.STANDBY),
    msg.MaintenanceCommand: (frozenset({Mode.STANDBY}), Mode.MAINTENANCE),
    msg.UploadChunkCommand: (frozenset({Mode.MAINTENANCE}), None),
    msg.UploadEndCommand: (frozenset({Mode.MAINTENANCE}), None),
    FOUND: (frozenset({Mode.ACQUISITION}), Mode.TRACK),
    LOST: (frozenset({Mode.TRACK}), Mode.ACQUISITION),
}


class SensorError(RuntimeError):
    """The host used the sensor out of turn (e.g. stepped it while it does not image)."""


@dataclass(frozen=True)
class ImagingRequest:
    """What the sensor wants the imager to take next.

    The settings are spelled as the OCT's (``OctSettings``) and the service's ``Imaged``:
    one spelling per quantity from the ILOAD to the imager.

    Parameters
    ----------
    time : float
        Simulated time of the foreground exposure, s.
    fg_power_w, bg_power_w : float
        Foreground and background laser powers, W.
    exposure_s : float
        Exposure time, s.
    threshold_dn : int
        Pixel Intensity Threshold, DN.
    rois : tuple of (x_min, y_min, x_max, y_max) int or None
        Regions of interest (Track), inclusive pixel indices, imager frame; None for the
        full frame.
    """

    time: float
    fg_power_w: float
    bg_power_w: float
    exposure_s: float
    threshold_dn: int
    rois: tuple | None = None


#: A spot with this many saturated background pixels inside its rectangle is blinded; one
#: or two are hot pixels (a hole in the spot, not a clipped spot).
BLINDED_PIXELS = 3


def _fit_small_spots(spots, fg, bg):
    """Replace, in place, the eqs 1-2 centroids of the spots no wider than
    ``FIT_MAX_SPAN_PX`` by ``gaussian_centroids``' fit, where it converges."""
    small = np.flatnonzero(spot_span(spots) <= FIT_MAX_SPAN_PX)
    if small.size == 0:
        return
    start = np.stack([spots["x_centroid"][small], spots["y_centroid"][small]], -1)
    xy, _ = gaussian_centroids(fg, bg, start)
    ok = np.isfinite(xy[:, 0])
    spots["x_centroid"][small[ok]] = xy[ok, 0]
    spots["y_centroid"][small[ok]] = xy[ok, 1]


def _blinded(spots, bg):
    """Spots on a saturated background: ``BLINDED_PIXELS`` or more pixels at 255 in the
    background exposure inside their rectangle (a saturated surface merely beside a spot,
    the sunlit face next to a small spot at 100 m, is not counted). Where the background is
    saturated the difference carries no information (a reflector's spot there is clipped
    to whatever the saturation left of it: the sun's disc, a flare), so such a spot is not a
    measurement. (m,) bool."""
    out = np.zeros(spots.size, bool)
    rows, cols = bg.shape
    for i, s in enumerate(spots):
        y0, y1 = max(int(s["y_min"]), 0), min(int(s["y_max"]) + 1, rows)
        x0, x1 = max(int(s["x_min"]), 0), min(int(s["x_max"]) + 1, cols)
        out[i] = int(np.count_nonzero(bg[y0:y1, x0:x1] == 255)) >= BLINDED_PIXELS
    return out


def merge_rois(rects, limit=4):
    """Merge rectangles until they are disjoint and at most ``limit`` (Track's four ROIs).

    Overlapping (or touching) rectangles are merged first; then, while too many remain,
    the pair whose bounding rectangle is smallest.

    Parameters
    ----------
    rects : iterable of (x_min, y_min, x_max, y_max)
        Rectangles, inclusive pixel indices (docs/conventions.md).
    limit : int
        The most rectangles to return.

    Returns
    -------
    list of (x_min, y_min, x_max, y_max) int
        Disjoint rectangles covering ``rects``, at most ``limit``, sorted.
    """
    rects = [tuple(int(v) for v in r) for r in rects]

    def union(a, b):
        return (min(a[0], b[0]), min(a[1], b[1]), max(a[2], b[2]), max(a[3], b[3]))

    def overlap(a, b):
        return a[0] <= b[2] + 1 and b[0] <= a[2] + 1 and a[1] <= b[3] + 1 and b[1] <= a[3] + 1

    changed = True
    while changed:
        changed = False
        for i in range(len(rects)):
            for j in range(i + 1, len(rects)):
                if overlap(rects[i], rects[j]):
                    rects[i] = union(rects[i], rects[j])
                    del rects[j]
                    changed = True
                    break
            if changed:
                break
        if not changed and len(rects) > limit:
            best = None
            for i in range(len(rects)):
                for j in range(i + 1, len(rects)):
                    u = union(rects[i], rects[j])
                    area = (u[2] - u[0] + 1) * (u[3] - u[1] + 1)
                    if best is None or area < best[0]:
                        best = (area, i, j)
            _, i, j = best
            rects[i] = union(rects[i], rects[j])
            del rects[j]
            changed = True
    return sorted(rects)


class Sensor:
    """The AVGS flight software over one ILOAD (see the module docstring).

    Parameters
    ----------
    iload : Iload
        The active initial load.
    centroid : str
        The centroid estimator of Acquisition and Track (``CENTROID_ESTIMATORS``):
        ``"moments"``, seed 002's eqs 1-2 with the ILOAD's centroid correction (the
        reference path; where the correction calibrates a fixed-width fit at a target's
        range, its spots of at most ``FIT_MAX_SPAN_PX`` are centred by that fit), or
        ``"gaussian"``, a pixel-integrated Gaussian fitted to each
        spot of at most ``FIT_MAX_SPAN_PX`` pixels across (``gaussian_centroids``; the
        ILOAD's correction, calibrated for eqs 1-2, is then not applied). Spot, Segment
        and Diagnostic modes always report eqs 1-2.
    """

    def __init__(self, iload, centroid="moments"):
        if not isinstance(iload, Iload):
            raise TypeError(f"Sensor(): iload is {type(iload).__name__}; expected an Iload")
        if centroid not in CENTROID_ESTIMATORS:
            raise ValueError(
                f"Sensor(): centroid is {centroid!r}; expected one of {CENTROID_ESTIMATORS}"
            )
        self._iload = iload
        self._estimator = centroid
        self._staged = None
        self._time = 0.0
        self._reset_state()

    def _reset_state(self):
        self._request = None  # the next cycle's ImagingRequest, once computed
        self._mode = Mode.STANDBY
        self._settings = None  # commanded (Spot/Segment) settings
        self._range_estimate = None
        self._tracks = {}
        # the targets tracked with Pattern Confidence in the last Track report that had
        # any, and their ranges (seed 002's range for Acquisition after a loss)
        self._confident_ranges = {}
        self._upload = None
        self._cycle = 0
        self._track_phase = 0

    # -- transitions -------------------------------------------------------------------

    def _enter(self, event):
        """The one place the mode changes: to the mode ``TRANSITIONS`` gives ``event``.
        Leaving Track (or not entering it) forgets the tracked targets; entering Track
        starts a new pair of 10 Hz cycles; entering Acquisition keeps the range it was
        given (by the command or by a loss)."""
        modes, mode = TRANSITIONS[event]
        if self._mode not in modes:
            raise SensorError(f"Sensor: {event} cannot happen in {self._mode} mode")
        if mode is None:
            return
        if mode != Mode.TRACK:
            self._tracks = {}
        elif self._mode != Mode.TRACK:
            self._track_phase = 0
        self._mode = mode

    # -- state -------------------------------------------------------------------------

    @property
    def mode(self):
        """Mode: the current mode (``TRANSITIONS`` changes it)."""
        return self._mode

    @property
    def time(self):
        """Simulated time, s: it advances by each imaging period. A host that runs the
        sensor on a clock of its own (``avgsim serve --paced``) sets it: the time of the
        next exposure, and of the responses made until then."""
        return self._time

    @time.setter
    def time(self, t):
        t = float(t)
        if not math.isfinite(t):
            raise ValueError(f"Sensor.time: {t!r} is not a finite time in seconds")
        if t != self._time:
            self._request = None  # the next exposure's request carries its time
        self._time = t

    @property
    def iload(self):
        """The active ILOAD."""
        return self._iload

    @property
    def centroid(self):
        """The centroid estimator of Acquisition and Track (``CENTROID_ESTIMATORS``)."""
        return self._estimator

    @property
    def staged(self):
        """An uploaded ILOAD waiting for a Reset, or None."""
        return self._staged

    @property
    def range_estimate(self):
        """float or None: the range the OCT settings and the range gate apply about, m.

        Set by an Acquisition command, then by Track (the tracked targets' range, or after
        a loss the last confident range); None before any Acquisition command.
        """
        return self._range_estimate

    @property
    def tracks(self):
        """The targets being tracked, ``{role: (R_sensor_target, t_sensor)}``: the pose each
        was last solved at (after Acquisition, the acquisition pose). Copies."""
        return {role: (tr.R.copy(), tr.t.copy()) for role, tr in self._tracks.items()}

    # -- commands ----------------------------------------------------------------------

    def command(self, command):
        """Handle a command and return the response.

        A command that is malformed (a field of the wrong type or outside its encoding's
        range: ``messages.validate``), invalid or not allowed in the current mode gets an
        ErrorResponse and changes nothing, except that a refused UploadEndCommand discards
        the upload it ended.

        Parameters
        ----------
        command : Message, bytes or str
            A command message, its binary packet (``messages.encode``) or its JSON text
            (``messages.to_json``).

        Returns
        -------
        AckResponse or ErrorResponse
            The acceptance, with the mode after the command, or the refusal and why; at
            the sensor's time.
        """
        if isinstance(command, bytes | bytearray):
            try:
                command = msg.decode(command)
            except msg.MessageError as e:
                return msg.ErrorResponse(time=self._time, command=0, reason=str(e))
        elif isinstance(command, str):
            try:
                command = msg.from_json(command)
            except msg.MessageError as e:
                return msg.ErrorResponse(time=self._time, command=0, reason=str(e))
        kind = type(command)
        if kind not in self._HANDLERS:
            return self._error(command, f"{kind.__name__} is not a command")
        try:
            msg.validate(command)
        except msg.MessageError as e:
            return self._error(command, str(e))
        if self._mode not in TRANSITIONS[kind][0]:
            return self._error(command, f"{kind.__name__} is not allowed in {self._mode} mode")
        self._request = None
        problem = self._HANDLERS[kind](self, command)
        if problem:
            return self._error(command, problem)
        self._enter(kind)
        return msg.AckResponse(time=self._time, command=command.TYPE, mode=self._mode)

    def _error(self, command, reason):
        code = command.TYPE if isinstance(command, msg.Message) else 0
        return msg.ErrorResponse(time=self._time, command=code, reason=reason)

    @staticmethod
    def _check_settings(c):
        """Why a Spot or Segment command's settings cannot be used, or None (the threshold
        is a u8, so messages.validate has already kept it within 0-255 DN)."""
        if not (
            np.isfinite(c.fg_power)
            and c.fg_power > 0
            and np.isfinite(c.bg_power)
            and c.bg_power > 0
        ):
            return f"laser powers must be finite and > 0 W (got {c.fg_power}, {c.bg_power})"
        if not (np.isfinite(c.exposure) and c.exposure > 0):
            return f"exposure must be finite and > 0 s (got {c.exposure})"
        return None

    # Each command's handler changes the state the command sets, or returns why it cannot;
    # the mode change is TRANSITIONS', after it (``command``).

    def _on_standby(self, c):
        self._upload = None

    def _on_spot(self, c):
        problem = self._check_settings(c)
        if problem:
            return problem
        self._settings = (float(c.fg_power), float(c.bg_power), float(c.exposure), int(c.threshold))

    def _on_acquisition(self, c):
        r = c.range_estimate
        if not (np.isfinite(r) and r > 0):
            return f"range estimate must be finite and > 0 m (got {r})"
        self._range_estimate = float(r)
        self._confident_ranges = {}

    def _on_diagnostic(self, c):
        return None

    def _on_reset(self, c):
        if c.scope not in (0, 1):
            return f"reset scope must be 0 (AP) or 1 (sensor), got {c.scope}"
        if self._staged is not None:
            self._iload, self._staged = self._staged, None
        self._reset_state()

    def _on_maintenance(self, c):
        self._upload = bytearray()

    def _on_upload_chunk(self, c):
        if c.offset != len(self._upload):
            return f"chunk at offset {c.offset}; expected {len(self._upload)} (chunks in order)"
        self._upload += c.data

    def _on_upload_end(self, c):
        image, self._upload = bytes(self._upload), bytearray()
        if len(image) != c.length:
            return f"upload has {len(image)} bytes; the end command announces {c.length}"
        if zlib.crc32(image) & 0xFFFFFFFF != c.crc32:
            return "upload CRC-32 does not match the end command's; image discarded"
        try:
            new = Iload.from_bytes(image)
        except IloadError as e:
            return f"uploaded ILOAD rejected: {'; '.join(e.problems)}"
        new_problems = new.problems()
        if new_problems:
            return f"uploaded ILOAD rejected: {'; '.join(new_problems)}"
        self._staged = new

    #: command class -> its handler (the modes it is allowed in: TRANSITIONS)
    _HANDLERS: ClassVar[dict] = {
        msg.StandbyCommand: _on_standby,
        msg.SpotCommand: _on_spot,
        msg.AcquisitionCommand: _on_acquisition,
        msg.SegmentCommand: _on_spot,  # Spot's settings, imaged as segments
        msg.DiagnosticCommand: _on_diagnostic,
        msg.ResetCommand: _on_reset,
        msg.MaintenanceCommand: _on_maintenance,
        msg.UploadChunkCommand: _on_upload_chunk,
        msg.UploadEndCommand: _on_upload_end,
    }

    # -- imaging -----------------------------------------------------------------------

    def _current_settings(self):
        if self._mode in (Mode.SPOT, Mode.SEGMENT):
            return self._settings
        if self._mode == Mode.DIAGNOSTIC:
            s = self._iload.settings(self._iload.oct.range_m[0])
        else:
            s = self._iload.settings(self._range_estimate)
        return (s.fg_power_w, s.bg_power_w, s.exposure_s, s.threshold_dn)

    def request(self):
        """The next imaging cycle's settings.

        Returns
        -------
        ImagingRequest or None
            Laser powers, exposure, threshold, ROIs and time of the next exposure; None
            when the mode does not image.
        """
        if self._mode not in PERIOD:
            return None
        if self._request is None:
            self._request = self._make_request()
        return self._request

    def _make_request(self):
        fg, bg, exposure, threshold = self._current_settings()
        rois = None
        if self._mode == Mode.TRACK:
            rois = tuple(self._track_rois())
        return ImagingRequest(self._time, fg, bg, exposure, threshold, rois)

    def _pickup(self):
        """Untracked targets the range rules want searched, and where their spots must be
        (``track.predicted_boxes``: the SRT and LRT share the target frame, so a tracked
        target's pose predicts the other's spots). ``{role: (n, 4) boxes}``."""
        if not self._tracks:
            return {}
        wanted = [
            r for r in self._iload.targets_to_search(self._range_estimate) if r not in self._tracks
        ]
        return predicted_boxes(next(iter(self._tracks.values())), self._iload, wanted)

    def _track_rois(self):
        il = self._iload
        m = il.roi_margin_px
        boxes = [tr.boxes for tr in self._tracks.values()] + list(self._pickup().values())
        if "srt" not in self._tracks and "lrt" in self._tracks:
            # where the pose of an LRT its SRT companion verifies puts the SRT (the LRT,
            # where an SRT's pose needs it, is in the pickup's boxes)
            lrt = self._tracks["lrt"]
            if self._witness("lrt", lrt) is not None:
                boxes += list(predicted_boxes(lrt, il, ["srt"]).values())
        rects = []
        for box in (b for group in boxes for b in group):
            rect = (
                max(box[0] - m, 0),
                max(box[1] - m, 0),
                min(box[2] + m, il.cols - 1),
                min(box[3] + m, il.rows - 1),
            )
            # a reflector predicted beyond the frame (leaving the field, or a missing one
            # moved off it) has nothing to image there
            if rect[0] <= rect[2] and rect[1] <= rect[3]:
                rects.append(rect)
        return merge_rois(rects, 4)

    def step(self, fg, bg):
        """Process one imaging cycle's frame pair, taken as ``request()`` asked.

        Parameters
        ----------
        fg, bg : (rows, cols) uint8 ndarray
            The foreground and background exposures, DN, indexed ``[y, x]``; the ILOAD's
            imager size.

        Returns
        -------
        list of Message
            The responses of the cycle: one per cycle in Spot, Segment, Diagnostic and
            Acquisition; in Track one per pair of cycles (none on the first of a pair).

        Raises
        ------
        SensorError
            In a mode that does not image.
        ValueError, TypeError
            For frames that are not 8-bit or not the ILOAD's size (nothing changes).
        """
        if self._mode not in PERIOD:
            raise SensorError(
                f"Sensor.step(): the sensor is in {self._mode} mode, which takes no images; "
                f"command Spot, Acquisition, Segment or Diagnostic first"
            )
        fg = check_frame("Sensor.step", "fg", fg)
        bg = check_frame("Sensor.step", "bg", bg)
        shape = (self._iload.rows, self._iload.cols)
        if fg.shape != shape or bg.shape != shape:
            raise ValueError(
                f"Sensor.step(): frames have shapes {fg.shape} and {bg.shape}; the ILOAD's "
                f"imager is {shape}"
            )
        request = self.request()
        segments = line_segments(fg, bg, request.threshold_dn, rois=request.rois)
        spots = group_spots(segments)
        if self._mode in (Mode.ACQUISITION, Mode.TRACK) and spots.size:
            spots = spots[~_blinded(spots, bg)]
            if self._estimator == "gaussian":
                _fit_small_spots(spots, fg, bg)
        period = PERIOD[self._mode]
        responses = self._CYCLES[self._mode](self, fg, bg, segments, spots, request)
        self._request = None
        self._time += period
        self._cycle += 1
        return responses

    def _spot_azel(self, spots):
        return np.stack(
            xy_to_azel(spots["x_centroid"], spots["y_centroid"], self._iload.imager), -1
        )

    def _target_azel(self, spots, role, range_m, fg, bg, cycle_spots):
        """Az/El of a target's spots, their centroids corrected for the ILOAD's centroid
        bias of that target at the track's range (``Iload.centroid``; none: eqs 1-2's).
        Where the correction calibrates a fixed-width fit at that range
        (``CentroidCorrection.fit_width``), the spots no wider than ``FIT_MAX_SPAN_PX`` are
        centred by it instead (``gaussian_centroids(..., width=)``, each window's pixels
        nearer another of the cycle's spots left out); a fit that fails keeps the corrected
        eqs 1-2 centroid."""
        correction = self._iload.centroid.get(role)
        if correction is None or self._estimator != "moments":
            return self._spot_azel(spots)
        x, y = correction.apply(spots["x_centroid"], spots["y_centroid"], range_m)
        width = correction.fit_width(range_m)
        small = np.flatnonzero(spot_span(spots) <= FIT_MAX_SPAN_PX) if width > 0 else []
        if len(small):
            own = np.stack([spots["x_centroid"][small], spots["y_centroid"][small]], -1)
            # the cycle's spots, the target's own among them: a neighbour at a fitted
            # centre is no nearer any pixel than that centre, so it leaves out nothing
            rest = np.stack([cycle_spots["x_centroid"], cycle_spots["y_centroid"]], -1)
            xy, _ = gaussian_centroids(fg, bg, own, width=width, neighbours=rest)
            ok = np.isfinite(xy[:, 0])
            x[small[ok]], y[small[ok]] = xy[ok, 0], xy[ok, 1]
        return np.stack(xy_to_azel(x, y, self._iload.imager), -1)

    def _cycle_spot(self, fg, bg, segments, spots, request):
        top = spots[: self._iload.max_spots]
        ae = self._spot_azel(top)
        rows = (
            np.column_stack(
                [top["n_pixels"], top["sum_i"], top["x_centroid"], top["y_centroid"], ae]
            )
            if top.size
            else np.zeros((0, 6))
        )
        c = cluster_centroid(top)
        cae = xy_to_azel(c.x_centroid, c.y_centroid, self._iload.imager)
        cluster = np.array(
            [
                [
                    c.n_pixels,
                    c.mean_intensity,
                    c.x_centroid,
                    c.y_centroid,
                    float(cae[0]),
                    float(cae[1]),
                ]
            ]
        )
        return [msg.SpotResponse(time=self._time, spots=rows, cluster=cluster)]

    def _cycle_segment(self, fg, bg, segments, spots, request):
        seg = segments.view(np.int64).reshape(-1, 5).astype(np.float64)
        return [msg.SegmentResponse(time=self._time, segments=seg)]

    def _cycle_diagnostic(self, fg, bg, segments, spots, request):
        return [
            msg.DiagnosticResponse(
                time=self._time,
                cycles=self._cycle,
                fg_mean=float(fg.mean()),
                bg_mean=float(bg.mean()),
                saturated=int(np.count_nonzero((fg == 255) | (bg == 255))),
                lit=int(segments["x_end"].sum() - segments["x_start"].sum() + segments.size),
                iload=self._iload.name,
                iload_crc32=zlib.crc32(self._iload.to_bytes()) & 0xFFFFFFFF,
            )
        ]

    def _recognise(self, role, spots, ae, range_estimate, candidates=None):
        il = self._iload
        s = il.settings(range_estimate)
        target = getattr(il, role)
        gate = (
            (s.srt_spot_min, s.srt_spot_max) if role == "srt" else (s.lrt_spot_min, s.lrt_spot_max)
        )
        # the companion (the solve triples and the roll envelope are the target's own)
        kwargs = self._companion(range_estimate) if role == "lrt" else {}
        return recognise(
            target,
            ae,
            spots["n_pixels"],
            range_estimate=range_estimate,
            size_gate=gate,
            max_tilt=il.max_tilt_rad,
            range_gate=il.range_gate,
            match_tolerance=il.match_tolerance_rad,
            candidates=candidates,
            **kwargs,
        )

    def _companion(self, range_estimate):
        """The companion ``recognise`` wants for the LRT at ``range_estimate``.

        seed 002: the LRT pattern also needs a spot where the SRT appears (within the
        SRT's own extent of a reflector's predicted place: far away its reflectors merge
        into one spot at their centroid). An LRT without a check reflector has no other
        verification, so where the SRT's spots are resolved (8 px apart or more) every one
        must be there.
        """
        il = self._iload
        srt = il.srt.p_target
        extent = float(np.max(np.linalg.norm(srt - srt.mean(axis=0), axis=-1)))
        kwargs = {
            "companion": srt,
            "companion_radius": max(5 * il.match_tolerance_rad, extent / range_estimate),
        }
        if il.lrt.n_reflectors == 3:
            sep = min(
                np.linalg.norm(srt[i] - srt[j])
                for i in range(len(srt))
                for j in range(i + 1, len(srt))
            )
            if sep / range_estimate * il.imager.fl >= 8.0:
                kwargs["companion_min"] = len(srt)
        return kwargs

    def _witness(self, role, tr):
        """What must confirm a tracked target without a check reflector in each Track
        cycle that counts toward Pattern Confidence: ``(p_target, radius)``, the other
        target's reflectors (target frame, metres) and how far from where ``tr``'s pose
        puts them (radians) one of their spots must lie; None when nothing is asked.

        - The LRT: its SRT companion, as at Acquisition (a glint beside a reflector can
          pass for it once, not cycle after cycle).
        - The SRT: the LRT, where the range rules want it searched and it is imaged inside
          the frame, unless it is tracked itself (then the two poses must agree). A
          three-reflector SRT has other roots inside the range gate when the range estimate
          is 15-25% off, and nothing else tells them from the truth.
        - Four-reflector targets: nothing (their check reflector verifies each pose).
        """
        il = self._iload
        if getattr(il, role).n_reflectors != 3:
            return None
        if role == "lrt":
            kw = self._companion(tr.range)
            return kw["companion"], kw["companion_radius"]
        wanted = "lrt" in il.targets_to_search(tr.range)
        if "lrt" in self._tracks or not wanted or not predicted_boxes(tr, il, ["lrt"]):
            return None
        return il.lrt.p_target, 5 * il.match_tolerance_rad

    def _cycle_acquisition(self, fg, bg, segments, spots, request):
        ae = self._spot_azel(spots[: 2 * self._iload.max_spots])
        cand = spots[: 2 * self._iload.max_spots]
        found = {}
        status = {"srt": "not searched", "lrt": "not searched"}
        for role in self._iload.targets_to_search(self._range_estimate):
            rec = self._recognise(role, cand, ae, self._range_estimate)
            status[role] = "found" if rec.found else rec.reason
            if rec.found:
                found[role] = rec
        if len(found) == 2:
            a, b = found["srt"], found["lrt"]
            if not self._agree(a.R_sensor_target, a.t_sensor, b.R_sensor_target, b.t_sensor):
                # one target frame, two poses: neither is trusted
                found = {}
                status = dict.fromkeys(status, "the targets' poses disagree")
        response = msg.AcquisitionResponse(
            time=self._time,
            range_estimate=self._range_estimate,
            n_spots=int(spots.size),
            srt_found="srt" in found,
            lrt_found="lrt" in found,
            srt_status=status["srt"],
            lrt_status=status["lrt"],
        )
        if found:
            self._tracks = {}
            for role, rec in found.items():
                self._tracks[role] = self._new_track(role, cand[rec.spot_index], rec, fg, bg, cand)
            self._enter(FOUND)  # Track from the next cycle on
            self._range_estimate = self._preferred_range(
                {r: t.range for r, t in self._tracks.items()}
            )
        return [response]

    def _new_track(self, role, s, rec, fg, bg, cycle_spots):
        """A track from an identification: its spots' Az/El with the ILOAD's centroid
        correction of that target, and, where it has one and all four reflectors are seen,
        the pose solved again from them (``solve_target``; the identification's pose where
        that finds none). Acquisition reports no pose; this one seeds Track."""
        ae = self._target_azel(s, role, rec.range, fg, bg, cycle_spots)
        R, t = rec.R_sensor_target, rec.t_sensor
        if role in self._iload.centroid and s.size == 4 and np.all(rec.spot_index >= 0):
            sol = solve_target(self._iload, role, ae, rec.range)
            if sol is not None:
                R, t = sol.R_sensor_target, sol.t_sensor
        return TargetTrack.from_spots(s, ae, R, t, time=self._time)

    #: SRT and LRT poses agree (they describe one target frame) within these.
    AGREE_RANGE, AGREE_ATTITUDE_RAD = 0.03, np.radians(5.0)

    @classmethod
    def _agree(cls, R_a, t_a, R_b, t_b):
        ra, rb = float(np.linalg.norm(t_a)), float(np.linalg.norm(t_b))
        return abs(ra - rb) <= cls.AGREE_RANGE * max(ra, rb) and (
            rotation_angle(R_a, R_b) <= cls.AGREE_ATTITUDE_RAD
        )

    def _preferred_range(self, ranges):
        if "srt" in ranges and "lrt" in ranges:
            srt = ranges["srt"]
            return srt if srt < self._iload.srt_preferred_below_m else ranges["lrt"]
        return next(iter(ranges.values()))

    def _cycle_track(self, fg, bg, segments, spots, request):
        il = self._iload
        ae_all = self._spot_azel(spots) if spots.size else np.zeros((0, 2))
        u_all = v_sensor_from_azel(ae_all[:, 0], ae_all[:, 1]).reshape(-1, 3)
        for role, tr in self._tracks.items():
            # the rate check over the real time since the spots it compares with: 0.2 s
            # after an Acquisition cycle, 0.1 s within Track, more where a host's clock
            # skipped exposures (a paced overrun) or stepped late
            dt = self._time - tr.time
            if not dt > 0:
                dt = PERIOD[Mode.TRACK]
            n = getattr(il, role).n_reflectors
            nearest = associate(tr, spots, il.roi_margin_px)
            assigned = drop_merged(tr, spots, nearest)
            present = assigned >= 0
            merged = bool(np.any((nearest >= 0) & ~present))
            # all reflectors, or three of a four-reflector target (solved without check),
            # or, where glints merged with spots of a four-reflector target, two clean
            # ones: the pair's other exposure gives the merged reflectors (``pair_average``),
            # the check reflector still verifies the pose, and the cycle does not count
            # toward Pattern Confidence. A three-reflector target has no check to verify a
            # pose mixed from two exposures: its merged cycles are not tracked.
            if present.all() or (
                n == 4 and (present.sum() == 3 or (merged and present.sum() == 2))
            ):
                s = spots[assigned[present]]
                edge = bool(
                    np.any(
                        (s["x_min"] == 0)
                        | (s["y_min"] == 0)
                        | (s["x_max"] == il.cols - 1)
                        | (s["y_max"] == il.rows - 1)
                    )
                )
                ae = np.full((n, 2), np.nan)
                ae[present] = self._target_azel(s, role, tr.range, fg, bg, spots)
                rate = np.max(np.abs(ae[present] - tr.azel[present])) / dt
                # a cycle without every reflector (no check) is tracked but does not count
                # toward Pattern Confidence: three spots fix a pose without verifying it
                good = present.all() and not edge and rate <= il.tbav_rad_s
                witness = self._witness(role, tr) if good else None
                if witness is not None:
                    # no check reflector: the other target, seen where the track's pose
                    # puts it, is the cycle's verification (``_witness``)
                    p_other, radius = witness
                    own = assigned[present]
                    R_now, t_now = carried_pose(
                        tr.R, tr.t, getattr(il, role).p_target[present], u_all[own]
                    )
                    good = companions_seen(R_now, t_now, p_other, u_all, radius, own) >= 1
                tr.good_cycles = tr.good_cycles + 1 if good else 0
                tr.update(spots, assigned, ae, self._time)
                tr.pending.append(ae)
            else:
                tr.good_cycles = 0
                tr.pending.append(None)
        self._track_phase ^= 1
        if self._track_phase == 1:
            return []  # the first 10 Hz cycle of a pair: imaging only
        # Second cycle of the pair: average, solve, report at 5 Hz.
        vectors = dict.fromkeys(("srt", "lrt"), msg.TargetVector.NOT_FOUND)
        lost = []
        confident_now = {}
        for role, tr in list(self._tracks.items()):
            pair, tr.pending = tr.pending[-2:], []
            sol = None
            if len(pair) == 2 and all(a is not None for a in pair):
                sol = self._solve(role, pair_average(pair), tr)
            if sol is None:
                # The nearest-spot association failed (a glint in the ROI, a lost spot):
                # run the pattern recognition on this cycle's spots in the ROIs before
                # declaring the target lost.
                tr, sol = self._reidentify(role, tr, spots, ae_all, fg, bg)
            if sol is None:
                lost.append(role)
                continue
            rng = sol.range
            confident = tr.good_cycles >= il.confidence_cycles
            tr.range, tr.R, tr.t = rng, sol.R_sensor_target, sol.t_sensor
            if confident:
                confident_now[role] = rng
            vectors[role] = msg.TargetVector(
                found=True,
                confidence=confident,
                range=rng,
                azimuth=float(np.arctan2(sol.t_sensor[1], sol.t_sensor[0])),
                elevation=float(np.arcsin(-sol.t_sensor[2] / rng)),
                quaternion=sol.quaternion,
                tolerance_angle=sol.tolerance_angle,
                n_spots=sol.n_spots,
            )
        solved = [r for r in self._tracks if r not in lost]
        if len(solved) == 2:
            a, b = (self._tracks[r] for r in ("srt", "lrt"))
            if not self._agree(a.R, a.t, b.R, b.t):
                # the two targets share the target frame: poses that disagree cannot both
                # be right. Keep a confident one against one that is not; otherwise
                # neither (when in doubt, no target)
                conf = {r: vectors[r].confidence for r in ("srt", "lrt")}
                drops = [r for r in ("srt", "lrt") if not conf[r]] if any(conf.values()) else []
                drops = drops if len(drops) == 1 else ["srt", "lrt"]
                for drop in drops:
                    lost.append(drop)
                    vectors[drop] = msg.TargetVector.NOT_FOUND
                    confident_now.pop(drop, None)
        if confident_now:
            # seed 002: after a loss, "the last range in which one of the two targets was
            # tracked with a Pattern Confidence flag set" (SRT preferred below 10 m when
            # both were): a target lost earlier no longer supplies its old range
            self._confident_ranges = confident_now
        pickup = self._pickup()
        for role in lost:
            self._tracks.pop(role)
        self._hand_over(pickup, spots, ae_all, fg, bg)
        response = msg.TrackResponse.of(self._time, vectors["srt"], vectors["lrt"])
        if not self._tracks:
            # Neither target found: Acquisition on the next cycle, from the last confident
            # range (SRT preferred below srt_preferred_below_m).
            if self._confident_ranges:
                self._range_estimate = self._preferred_range(self._confident_ranges)
            self._enter(LOST)
        else:
            self._range_estimate = self._preferred_range(
                {r: t.range for r, t in self._tracks.items()}
            )
        return [response]

    #: imaging mode -> its cycle: what the frames of a cycle make in that mode
    _CYCLES: ClassVar[dict] = {
        Mode.SPOT: _cycle_spot,
        Mode.SEGMENT: _cycle_segment,
        Mode.DIAGNOSTIC: _cycle_diagnostic,
        Mode.ACQUISITION: _cycle_acquisition,
        Mode.TRACK: _cycle_track,
    }

    def _hand_over(self, pickup, spots, ae_all, fg, bg):
        """Look for each untracked target of ``pickup`` where the tracked one says it must
        be: pattern recognition on the spots near the predicted boxes, the companion
        reflectors taken from every spot of the cycle (the tracked SRT's own included)."""
        if not self._tracks or spots.size == 0:
            return
        for role, boxes in pickup.items():
            if role in self._tracks:
                continue
            near = spots_near(spots, boxes, self._iload.roi_margin_px)
            rec = self._recognise(role, spots, ae_all, self._range_estimate, candidates=near)
            if rec.found:
                self._tracks[role] = self._new_track(
                    role, spots[rec.spot_index], rec, fg, bg, spots
                )

    def _reidentify(self, role, tr, spots, ae_all, fg, bg):
        """Recognise a tracked target afresh among the spots of this cycle's ROIs:
        ``(track, solution)``, the new track in place of ``tr`` (a new identification
        earns its confidence again), or ``(tr, None)``."""
        if spots.size == 0:
            return tr, None
        rec = self._recognise(role, spots, ae_all, tr.range)
        if not rec.found:
            return tr, None
        new = self._new_track(role, spots[rec.spot_index], rec, fg, bg, spots)
        self._tracks[role] = new
        return new, self._solve(role, new.azel, new)

    def _solve(self, role, ae, track):
        """``track``'s target solved from ``ae`` about its last range; where a reflector is
        missing, the track then looks for it where the solution images it."""
        sol = solve_target(self._iload, role, ae, track.range, track)
        if sol is not None and sol.missing is not None:
            track.move_missing(*sol.missing)
        return sol
