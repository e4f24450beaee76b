"""Target Matrices: the reflector layouts the pattern recognition and pose solvers use.

A :class:`Target` is the ILOAD's Target Matrix for one target (seed 002): the position of
each reflector in the target frame (docs/conventions.md), which reflectors sit on the target
face and which on a pole, and the reflector size. The published DART targets and illustrative
Orbital Express-like ones ship in ``data/targets.toml``; :func:`load_target` reads them.
"""

import tomllib
from dataclasses import dataclass
from importlib import resources
from itertools import combinations

import numpy as np

from avgsim.validation import check_finite

__all__ = ["Target", "load_target", "target_names"]

ROLES = ("plane", "pole")
MIN_SEPARATION_M = 1e-4  # reflectors closer than this are one spot at any range
MIN_COLLINEARITY_M = 1e-4  # the smallest height of a reflector triangle that still fixes a pose


@dataclass(frozen=True, eq=False)
class Target:
    """A reflector target (an ILOAD Target Matrix).

    Parameters
    ----------
    name : str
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

    def __post_init__(self):
        where = f"Target({self.name!r})"
        p = check_finite(where, "p_target", self.p_target)
        if p.ndim != 2 or p.shape[1] != 3 or p.shape[0] < 3:
            raise ValueError(
                f"{where}: p_target has shape {p.shape}; expected (n, 3) with n >= 3 reflectors"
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
        if self._max_triangle_height() < MIN_COLLINEARITY_M:
            raise ValueError(
                f"{where}: all reflectors are collinear; expected at least one triangle of "
                f"reflectors with a height above {MIN_COLLINEARITY_M} m (a line fixes no roll)"
            )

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
        )

    __hash__ = None

    def to_dict(self):
        """Plain-data form (as in targets.toml)."""
        return {
            "description": self.description,
            "reflector_diameter": float(self.reflector_diameter),
            "names": list(self.names),
            "roles": list(self.roles),
            "p_target": self.p_target.tolist(),
        }

    def image_radius_px(self, fl_px, range_m):
        """Radius of a reflector's aperture imaged at ``range_m`` by a focal length of
        ``fl_px`` pixels."""
        return 0.5 * fl_px * self.reflector_diameter / range_m

    @property
    def n_reflectors(self):
        return self.p_target.shape[0]

    def index(self, name):
        """Position of the reflector labelled ``name``."""
        try:
            return self.names.index(name)
        except ValueError:
            raise KeyError(
                f"Target({self.name!r}).index(): no reflector {name!r}; it has {self.names}"
            ) from None

    def poles(self):
        """Indices of the pole reflectors."""
        return tuple(i for i, r in enumerate(self.roles) if r == "pole")

    def bales_terms(self):
        """Seed 000's D, L, H for a three-reflector post target.

        Returns ``(D, L, H)``: the distances from the post reflector to the two face
        reflectors (their mean, and D is only meaningful when they are equal), the distance
        between the face reflectors, and the post height above their midpoint.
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
    """Names of the targets shipped with avgsim."""
    return tuple(_catalogue())


def load_target(name):
    """One of the shipped targets: "dart_lrt", "dart_srt", "oe_srt", "oe_lrt".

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
