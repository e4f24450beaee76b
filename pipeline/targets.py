"""Target Matrices: the reflector layouts the pattern recognition and pose solvers use.

A :class:`Target` is the ILOAD's Target Matrix for one target (seed 002): the position of
each reflector in the target frame (docs/conventions.md), which reflectors sit on the target
face and which on a pole, and the reflector size; and the target's flight rules, as data:
the reflector triples a pose is solved with (each checked by the remaining reflector of a
four-reflector target) and the roll envelope inside which its pattern is unique. The
published DART targets and illustrative Orbital Express-like ones ship in
``data/targets.toml``; :func:`load_target` reads them. Pattern recognition, the Sensor, the
approach loop and the studies all take the rules from here.
"""

import math
import tomllib
from dataclasses import dataclass
from importlib import resources
from itertools import combinations

import numpy as np

from avgsim.pipeline.azel import azel_to_xy
from avgsim.pipeline.pose import apparent_points, predict_azel
from avgsim.validation import check_finite

__all__ = ["MAX_REFLECTORS", "Target", "load_target", "target_names"]

ROLES = ("plane", "pole")
MIN_SEPARATION_M = 1e-4  # reflectors closer than this are one spot at any range
#: The most reflectors a Target Matrix holds. Pattern recognition and the pose solve try
#: the target's reflector triples against triples of the spots found, so the work grows
#: with the cube of the count (16 reflectors: 560 triples; a matrix of 200 took a minute
#: to load); the flown targets have 3 to 5, and Acquisition searches at most 20 spots.
MAX_REFLECTORS = 16
MIN_COLLINEARITY_M = 1e-4  # the smallest height of a reflector triangle that still fixes a pose
MAX_APPARENT_DEPTH_M = 1.0  # the corner-cube correction's largest apparent depth


@dataclass(frozen=True, eq=False)
class Target:
    """A reflector target (an ILOAD Target Matrix).

    Parameters
    ----------
    name : str
        The target's name (e.g. ``"oe_srt"``).
    p_target : (n, 3) array_like
        Reflector positions in the target frame, metres; n >= 3.
    roles : sequence of str, optional
        "plane" (on the target face) or "pole" (on a post) per reflector; all "plane" if
        omitted.
    names : sequence of str, optional
        Reflector labels; "1".."n" if omitted.
    reflector_diameter : float
        Corner-cube clear aperture, metres.
    description : str
        Free text.
    triples : sequence of 3-sequences of int, optional
        Reflector triples the pose is solved with, in order of preference; for four
        reflectors each is checked by the fourth (the smallest Spot Tolerance Angle wins).
        Default: (0, 1, 2) for three reflectors; for four, every triple with the pole
        reflector (seed 002's LRT rule: 412, 413, 423), or all four triples without a pole.
        The OE-like SRT flies seed 002's ``[[0, 1, 3]]`` (solve 1, 2, 4; check 3).
    max_roll_deg : float
        Roll envelope (|roll|, PYR, degrees) inside which a pose is accepted; 180:
        unrestricted. A target symmetric under some roll (DART's: 180 deg) needs one, or its
        pattern is ambiguous.
    apparent_depth_m, refractive_index : float
        The corner-cube correction (an extension beyond seed 002's equations,
        docs/distortion.md): solid cubes return light from an apparent point behind their
        front face, ``pose.apparent_points`` with this depth (metres; the cube's depth
        times the fitted scale) and glass index. 0: no correction (the reflector is its
        face centre).

    Raises
    ------
    ValueError
        For fewer than three reflectors, non-finite coordinates, coincident reflectors, or a
        layout whose reflectors are all (nearly) collinear: such a target fixes no pose.
    """

    name: str
    p_target: np.ndarray
    roles: tuple = ()
    names: tuple = ()
    reflector_diameter: float = 0.0254
    description: str = ""
    triples: tuple = ()
    max_roll_deg: float = 180.0
    apparent_depth_m: float = 0.0
    refractive_index: float = 1.0

    def __post_init__(self):
        where = f"Target({self.name!r})"
        p = check_finite(where, "p_target", self.p_target)
        if p.ndim != 2 or p.shape[1] != 3 or not 3 <= p.shape[0] <= MAX_REFLECTORS:
            raise ValueError(
                f"{where}: p_target has shape {p.shape}; expected (n, 3) with 3 <= n <= "
                f"{MAX_REFLECTORS} reflectors (MAX_REFLECTORS: the work of recognising a "
                f"target grows as the cube of n)"
            )
        p = p.copy()
        p.setflags(write=False)
        object.__setattr__(self, "p_target", p)
        n = p.shape[0]
        roles = tuple(self.roles) if self.roles else ("plane",) * n
        names = tuple(self.names) if self.names else tuple(str(i + 1) for i in range(n))
        if len(roles) != n or any(r not in ROLES for r in roles):
            raise ValueError(
                f"{where}: roles is {roles}; expected {n} entries, each one of {ROLES}"
            )
        if len(names) != n or len(set(names)) != n:
            raise ValueError(f"{where}: names is {names}; expected {n} distinct labels")
        object.__setattr__(self, "roles", roles)
        object.__setattr__(self, "names", names)
        check_finite(where, "reflector_diameter", self.reflector_diameter, positive=True)
        for i, j in combinations(range(n), 2):
            if np.linalg.norm(p[i] - p[j]) < MIN_SEPARATION_M:
                raise ValueError(
                    f"{where}: reflectors {names[i]} and {names[j]} coincide (closer than "
                    f"{MIN_SEPARATION_M} m); expected distinct reflector positions"
                )
        object.__setattr__(self, "triples", self._checked_triples(where, n, roles))
        check_finite(where, "max_roll_deg", self.max_roll_deg, positive=True)
        if not 0 < float(self.max_roll_deg) <= 180.0:
            raise ValueError(
                f"{where}: max_roll_deg is {self.max_roll_deg}; expected 0 < it <= 180 (180: "
                f"any roll)"
            )
        object.__setattr__(self, "max_roll_deg", float(self.max_roll_deg))
        depth = float(check_finite(where, "apparent_depth_m", self.apparent_depth_m))
        if not 0.0 <= depth <= MAX_APPARENT_DEPTH_M:
            raise ValueError(
                f"{where}: apparent_depth_m is {depth}; expected 0 (no correction) to "
                f"{MAX_APPARENT_DEPTH_M} m (a corner cube's depth)"
            )
        index = float(check_finite(where, "refractive_index", self.refractive_index))
        if not 1.0 <= index <= 4.0:
            raise ValueError(
                f"{where}: refractive_index is {index}; expected 1 to 4 (a cube's glass)"
            )
        object.__setattr__(self, "apparent_depth_m", depth)
        object.__setattr__(self, "refractive_index", index)
        if self._max_triangle_height() < MIN_COLLINEARITY_M:
            raise ValueError(
                f"{where}: all reflectors are collinear; expected at least one triangle of "
                f"reflectors with a height above {MIN_COLLINEARITY_M} m (a line fixes no roll)"
            )

    def _checked_triples(self, where, n, roles):
        if not self.triples:
            if n == 3:
                return ((0, 1, 2),)
            poles = [i for i, r in enumerate(roles) if r == "pole"]
            if n == 4 and len(poles) == 1:
                plane = [i for i in range(n) if i != poles[0]]
                return tuple((poles[0], a, b) for a, b in combinations(plane, 2))
            return tuple(combinations(range(n), 3))
        out = []
        if len(self.triples) > math.comb(n, 3):
            raise ValueError(
                f"{where}: triples has {len(self.triples)} entries; expected at most "
                f"{math.comb(n, 3)}, the distinct triples of {n} reflectors"
            )
        for tri in self.triples:
            try:
                tri = tuple(int(i) for i in tri)
            except (TypeError, ValueError):
                tri = None
            if (
                tri is None
                or len(tri) != 3
                or len(set(tri)) != 3
                or not all(0 <= i < n for i in tri)
            ):
                raise ValueError(
                    f"{where}: triples has {self.triples!r}; expected triples of three "
                    f"distinct reflector indices in 0..{n - 1}"
                )
            out.append(tri)
        if len({tuple(sorted(t)) for t in out}) != len(out):
            raise ValueError(f"{where}: triples has {self.triples!r}; a triple is listed twice")
        return tuple(out)

    def check_of(self, triple):
        """The reflector that checks a solve with ``triple`` (four reflectors), else None.

        Parameters
        ----------
        triple : sequence of int
            Indices of the three reflectors solved with.

        Returns
        -------
        int or None
            Index of the one remaining reflector; None unless exactly one remains.
        """
        rest = [i for i in range(self.n_reflectors) if i not in triple]
        return rest[0] if len(rest) == 1 else None

    @property
    def max_roll_rad(self):
        """The roll envelope (|roll|, PYR) in radians (float), or None when unrestricted."""
        return None if self.max_roll_deg >= 180.0 else float(np.radians(self.max_roll_deg))

    def _max_triangle_height(self):
        p = self.p_target
        best = 0.0
        for i, j, k in combinations(range(len(p)), 3):
            base = p[j] - p[i]
            best = max(best, np.linalg.norm(np.cross(base, p[k] - p[i])) / np.linalg.norm(base))
        return best

    def __eq__(self, other):
        if not isinstance(other, Target):
            return NotImplemented
        return (
            self.name == other.name
            and np.array_equal(self.p_target, other.p_target)
            and self.roles == other.roles
            and self.names == other.names
            and self.reflector_diameter == other.reflector_diameter
            and self.description == other.description
            and self.triples == other.triples
            and self.max_roll_deg == other.max_roll_deg
            and self.apparent_depth_m == other.apparent_depth_m
            and self.refractive_index == other.refractive_index
        )

    __hash__ = None

    def to_dict(self):
        """Plain-data form (as in targets.toml); the corner-cube correction only when set.

        Returns
        -------
        dict
            The fields other than ``name``, arrays as lists, in the fields' units (metres,
            degrees for ``max_roll_deg``).
        """
        out = {
            "description": self.description,
            "reflector_diameter": float(self.reflector_diameter),
            "names": list(self.names),
            "roles": list(self.roles),
            "p_target": self.p_target.tolist(),
            "triples": [list(t) for t in self.triples],
            "max_roll_deg": float(self.max_roll_deg),
        }
        # the correction's keys when it is not the default (no correction, index 1), so that
        # every Target reads back equal
        if self.apparent_depth_m > 0 or self.refractive_index != 1.0:
            out["apparent_depth_m"] = self.apparent_depth_m
            out["refractive_index"] = self.refractive_index
        return out

    def apparent_points(self, R_sensor_target, t_sensor):
        """Where the reflectors return light from at a pose (target frame).

        Their face centres moved by the corner-cube correction (``pose.apparent_points``,
        with the near-field fan of the sensor's rays across the ``reflector_diameter``),
        or the face centres when it is off.

        Parameters
        ----------
        R_sensor_target, t_sensor : (3, 3) and (3,) array_like
            The pose (docs/conventions.md): target-to-sensor rotation; sensor-frame vector to the
            target origin, metres.

        Returns
        -------
        p_target : (n, 3) ndarray
            Apparent reflector positions, target frame, metres.
        """
        if self.apparent_depth_m == 0:
            return self.p_target
        return apparent_points(
            self.p_target,
            R_sensor_target,
            t_sensor,
            self.apparent_depth_m,
            self.refractive_index,
            radius=0.5 * self.reflector_diameter,
        )

    def project(self, R_sensor_target, t_sensor, imager):
        """Where the reflectors image at a pose (eqs 22-24, then the inverse of eqs 3-5).

        Parameters
        ----------
        R_sensor_target, t_sensor : (..., 3, 3) and (..., 3) array_like
            The pose (docs/conventions.md): target-to-sensor rotations; sensor-frame vectors to the
            target origin, metres.
        imager : ImagerCalibration
            The ILOAD's imager calibration.

        Returns
        -------
        x, y : (..., n) ndarray
            Imager pixel coordinates of the n reflectors' face centres (no corner-cube
            correction).
        """
        R = np.asarray(R_sensor_target, np.float64)[..., None, :, :]
        t = np.asarray(t_sensor, np.float64)[..., None, :]
        return azel_to_xy(*predict_azel(R, t, self.p_target), imager)

    def image_radius_px(self, fl_px, range_m):
        """Radius of a reflector's aperture imaged at a range by a focal length.

        Parameters
        ----------
        fl_px : float
            Focal length, pixels.
        range_m : float or array_like
            Range, metres.

        Returns
        -------
        float or ndarray
            Radius, pixels: ``0.5 * fl_px * reflector_diameter / range_m``.
        """
        return 0.5 * fl_px * self.reflector_diameter / range_m

    @property
    def n_reflectors(self):
        """Number of reflectors n (int), the rows of ``p_target``."""
        return self.p_target.shape[0]

    def index(self, name):
        """Position of the reflector labelled ``name``.

        Parameters
        ----------
        name : str
            A label in ``names``.

        Returns
        -------
        int
            Its row in ``p_target``.

        Raises
        ------
        KeyError
            For a label the target does not have.
        """
        try:
            return self.names.index(name)
        except ValueError:
            raise KeyError(
                f"Target({self.name!r}).index(): no reflector {name!r}; it has {self.names}"
            ) from None

    def poles(self):
        """Indices of the pole reflectors.

        Returns
        -------
        tuple of int
            Rows of ``p_target`` whose role is "pole" (empty without a pole).
        """
        return tuple(i for i, r in enumerate(self.roles) if r == "pole")

    def bales_terms(self):
        """Seed 000's D, L, H for a three-reflector post target.

        Returns
        -------
        D : float
            Distance from the post reflector to the two face reflectors, metres (their
            mean; D is only meaningful when they are equal).
        L : float
            Distance between the face reflectors, metres.
        H : float
            Post height above their midpoint, metres.

        Raises
        ------
        ValueError
            Unless the target has three reflectors, exactly one of them a pole.
        """
        (post,) = self.poles()
        a, b = (i for i in range(self.n_reflectors) if i != post)
        p = self.p_target
        d = 0.5 * (np.linalg.norm(p[post] - p[a]) + np.linalg.norm(p[post] - p[b]))
        return d, np.linalg.norm(p[b] - p[a]), np.linalg.norm(p[post] - 0.5 * (p[a] + p[b]))


def _catalogue():
    text = resources.files("avgsim.pipeline").joinpath("data/targets.toml").read_text()
    return tomllib.loads(text)


def target_names():
    """Names of the targets shipped with avgsim.

    Returns
    -------
    tuple of str
        The names :func:`load_target` accepts, in the order of data/targets.toml.
    """
    return tuple(_catalogue())


def load_target(name):
    """One of the shipped targets: "dart_lrt", "dart_srt", "oe_srt", "oe_lrt".

    Parameters
    ----------
    name : str
        A name of :func:`target_names`.

    Returns
    -------
    Target
        Its Target Matrix (data/targets.toml), coordinates in metres, target frame.

    Raises
    ------
    KeyError
        For a name that is not shipped.

    Examples
    --------
    >>> t = load_target("dart_lrt")
    >>> t.names, t.poles()
    (('LRT1', 'LRT2', 'LRT3'), (0,))
    """
    cat = _catalogue()
    if name not in cat:
        raise KeyError(f"load_target(): no target {name!r}; shipped targets are {tuple(cat)}")
    entry = dict(cat[name])
    return Target(name=name, **entry)
