"""The approach run's configuration: one validated record, read from TOML or the command line.

Every input of ``avgsim approach`` is a field of :class:`ApproachConfig` with its default,
unit, bounds and meaning; ``avgsim config show`` prints them as a TOML file that
``avgsim approach --config FILE`` reads back. Options given on the command line override
the file. A file with problems is refused as a whole, every problem listed (an unknown key,
a wrong type, a value out of bounds), before anything is written.
"""

import dataclasses
import math
import tomllib
import typing
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from avgsim.files import toml_value
from avgsim.render.layers import SPOT_BATCH_SPP, SPOT_REL_ERROR, SPP
from avgsim.scenes import CornerCube, spacecraft_face
from avgsim.scenes.cornercube import KINDS
from avgsim.scenes.spacecraft import MATERIALS
from avgsim.sim.description import SensorDescription, default_sensor, iload_sensor
from avgsim.sim.source import RenderedFrameSource
from avgsim.validation import ProblemsError

__all__ = ["SCENE_KEYS", "SEED_MAX", "ApproachConfig", "ConfigError", "load_config"]

#: The keys of a configuration that make a study's scene and its sampling (what a sweep
#: task needs of the configuration: ApproachConfig.scene_settings).
SCENE_KEYS = (
    "cube", "spread_alpha", "plate", "face", "sun", "sun_phase_deg", "spp", "spot_rel_error",
)  # fmt: skip

#: The largest seed: layer files carry the seed as a 32-bit integer header attribute.
SEED_MAX = 2**31 - 1


class ConfigError(ProblemsError):
    """A configuration with problems; ``problems`` lists each."""

    what = "configuration"


def _f(default, help, *, unit="", low=None, high=None, choices=None, optional=False):
    meta = {
        "help": help,
        "unit": unit,
        "low": low,
        "high": high,
        "choices": choices,
        "optional": optional,
    }
    return field(default=default, metadata=meta)


def _cube_kinds():

    return tuple(KINDS)


def _materials():

    return tuple(MATERIALS)


@dataclass(frozen=True)
class ApproachConfig:
    """The inputs of one approach run (defaults: the README demo)."""

    start_range: float = _f(120.0, "Start range", unit="m", low=1.5, high=300.0)
    end_range: float = _f(3.0, "End range", unit="m", low=1.5, high=300.0)
    duration: float = _f(
        10.0, "Simulated seconds from start to end range", unit="s", low=0.2, high=3600.0
    )
    trajectory: str | None = _f(
        None,
        "Trajectory CSV (time_s, x_m, y_m, z_m, pitch/yaw/roll_deg) instead of the "
        "generated approach",
        optional=True,
    )
    range_estimate: float | None = _f(
        None,
        "Host's range estimate for the Acquisition command (default: the true start range)",
        unit="m",
        low=0.1,
        high=1000.0,
        optional=True,
    )
    cube: str = _f("solid_metal", "Reflector kind", choices=_cube_kinds)
    spread_alpha: float = _f(
        0.0,
        "Front-face roughness (Beckmann alpha) of lens-less cubes; 0: every reflector has its "
        "target's designed negative lens (docs/oct.md, target designs)",
        low=0.0,
        high=1.0,
    )
    plate: str = _f("black", "Material of the targets' mounting plates", choices=_materials)
    face: str = _f(
        "mli",
        "Material of the spacecraft face behind the targets ('none': no face)",
        choices=lambda: (*_materials(), "none"),
    )
    sun: bool = _f(True, "Sunlight on the scene")
    sun_phase_deg: float = _f(
        45.0,
        "Angle at the target between the sun and the sensor (0: the sun behind the sensor)",
        unit="deg",
        low=0.0,
        high=180.0,
    )
    spp: int = _f(SPP, "Rays per pixel away from the reflector spots", low=1, high=1024)
    spot_rel_error: float = _f(
        SPOT_REL_ERROR,
        "Render noise (relative standard error) of each spot's total the adaptive sampling "
        "stops at",
        low=0.001,
        high=0.5,
    )
    spot_batch_spp: int = _f(
        SPOT_BATCH_SPP,
        "Rays per pixel per adaptive batch over a spot, four batches at least, an even number "
        "(the batches share pupil points in antithetic pairs; approach and serve frames)",
        low=2,
        high=4096,
    )
    host_reacquire_cycles: int = _f(
        10,
        "The host re-sends Acquisition with its navigation range after N cycles in "
        "Acquisition (0: never)",
        low=0,
        high=36000,
    )
    host_range_error: float = _f(
        0.05,
        "Relative error (1 sigma) of the host's navigation range in those commands",
        low=0.0,
        high=0.08,
    )
    save_every: int = _f(20, "Save frames and layers every N cycles (0: none)", low=0)
    max_cycles: int | None = _f(None, "Stop after N cycles", low=1, high=36000, optional=True)
    seed: int = _f(1, "Trajectory, render and noise seed", low=0, high=SEED_MAX)
    crlb_centroid_px: float | None = _f(
        None,
        "Centroid noise per axis and exposure the Cramer-Rao bound of the table and plots "
        "assumes (unset: each cycle's, from each spot's photon and read noise)",
        unit="px",
        low=1e-6,
        optional=True,
    )

    def problems(self):
        """Every problem of this configuration, as sentences (empty when valid)."""
        out = []
        for f in dataclasses.fields(self):
            out += _check(f, getattr(self, f.name))
        b = self.spot_batch_spp
        if isinstance(b, int) and not isinstance(b, bool) and b >= 2 and b % 2:
            out.append(
                f"spot_batch_spp is {b}; expected an even number (the adaptive batches' rays "
                f"share pupil points in antithetic pairs)"
            )
        return out

    def validated(self, where="ApproachConfig"):
        """This configuration, or ConfigError listing every problem."""
        problems = self.problems()
        if problems:
            raise ConfigError(where, problems)
        return self

    def trajectory_problems(self, trajectory):
        """The problems of ``trajectory`` (a Trajectory) against this configuration's bounds:
        every sample's range inside the start/end range bounds, the duration inside
        ``duration``'s (empty when it can be flown)."""

        meta = {f.name: f.metadata for f in dataclasses.fields(self)}
        low, high = meta["start_range"]["low"], meta["start_range"]["high"]
        out = []
        r = np.linalg.norm(trajectory.t_sensor, axis=-1)
        for k in (int(np.argmin(r)), int(np.argmax(r))):
            if not low <= r[k] <= high:
                out.append(
                    f"sample {k} (t = {trajectory.time[k]:g} s) is at {r[k]:.4g} m; expected "
                    f"ranges from {low:g} to {high:g} m"
                )
        span = trajectory.end - trajectory.start
        if span > meta["duration"]["high"]:
            out.append(f"it lasts {span:g} s; expected at most {meta['duration']['high']:g} s")
        return out

    def describe(self, trajectory, variant):
        """One sentence on what a run of this configuration flies, for its summary."""
        sun = f"sun at {self.sun_phase_deg:g} deg phase" if self.sun else "no sun"
        where = f"file {self.trajectory}" if self.trajectory else "approach"
        r0, r1 = float(trajectory.range(trajectory.start)), float(trajectory.range(trajectory.end))
        return (
            f"Trajectory: {where} {r0:.1f} m to {r1:.1f} m over "
            f"{trajectory.end - trajectory.start:g} s; cube {self.cube}, spread alpha "
            f"{self.spread_alpha:g}, face {self.face}, {sun}, seed {self.seed}, {variant}."
        )

    def scene_settings(self, **changes):
        """The scene and sampling keys (SCENE_KEYS) as the plain dict a sweep carries to its
        tasks (``Sweep.settings``: JSON, and part of the resumable run's definition), with
        ``changes``; ``from_settings`` reads it back."""
        return {k: getattr(self, k) for k in SCENE_KEYS} | changes

    @classmethod
    def from_settings(cls, settings, where="sweep settings"):
        """The configuration of a sweep task's settings dict (``scene_settings``), validated;
        keys it leaves out keep their defaults."""
        return cls(**(settings or {})).validated(where)

    def replace(self, **changes):
        return dataclasses.replace(self, **changes)

    def sun_direction(self):
        """Where sunlight travels, target frame (None without sun): from a sun at
        ``sun_phase_deg`` from the sensor's direction (-X), in the target's X-Z plane,
        above the target (-Z is up)."""
        if not self.sun:
            return None
        phi = math.radians(self.sun_phase_deg)
        return (math.cos(phi), 0.0, math.sin(phi))

    def geometry(self, sensor=None):
        """``geometry(band) -> MeshSpecs``: the two targets of ``sensor`` (a
        SensorDescription, or an ILOAD: ``description.iload_sensor``; default: the shipped
        description) as built (the truth the renderer draws, whatever the flown ILOAD
        believes), their cubes of ``cube`` kind on ``plate`` plates, and, unless ``face``
        is "none", the spacecraft face behind them."""

        if sensor is None:
            sensor = default_sensor()
        elif not isinstance(sensor, SensorDescription):
            sensor = iload_sensor(sensor)
        extra = None
        if self.face != "none":
            targets = (sensor.targets["srt"].target, sensor.targets["lrt"].target)

            def extra(band):
                return [spacecraft_face(targets, self.face, band)]

        cube = CornerCube(0.01, kind=self.cube, spread_alpha=self.spread_alpha)
        return sensor.geometry(cube, plate=self.plate, extra=extra)

    def frame_source(self, iload, pose, *, keep_layers=False, sensor=None, roi_noise_only=False):
        """The RenderedFrameSource of this configuration's scene for ``pose``
        (``pose(time) -> (R_sensor_target, t_sensor)``, e.g. a Trajectory): the camera,
        imager, lasers and targets of ``sensor`` (default: the sensor ``iload`` implies,
        ``description.iload_sensor``; the shipped description for the shipped ILOAD),
        flown by ``iload``; ``roi_noise_only`` as RenderedFrameSource's."""

        sensor = sensor or iload_sensor(iload)
        return RenderedFrameSource(
            self.geometry(sensor=sensor),
            iload,
            pose,
            camera=sensor.camera,
            imager=sensor.imager,
            **sensor.laser_settings(),
            sun_bandwidth_nm=sensor.filter_bandwidth_nm,
            sun_direction=self.sun_direction(),
            spp=self.spp,
            spot_rel_error=self.spot_rel_error,
            spot_batch_spp=self.spot_batch_spp,
            seed=self.seed,
            keep_layers=keep_layers,
            truth=sensor,
            roi_noise_only=roi_noise_only,
        )

    def to_toml(self, *, header="avgsim approach configuration", table=None):
        """The configuration as TOML with each field's meaning, unit and bounds as comments
        (fields left at None are written commented out), under ``[table]`` if given."""
        lines = [f"# {header}", "# avgsim approach --config FILE reads this back.", ""]
        if table:
            lines += [f"[{table}]", ""]
        for f in dataclasses.fields(self):
            m = f.metadata
            info = [m["unit"]] if m["unit"] else []
            if m["low"] is not None and m["high"] is not None:
                info.append(f"{m['low']:g} to {m['high']:g}")
            elif m["low"] is not None:
                info.append(f"at least {m['low']:g}")
            if m["choices"] is not None:
                info.append(" | ".join(m["choices"]()))
            lines.append(f"# {m['help']}" + (f" ({'; '.join(info)})" if info else "") + ".")
            v = getattr(self, f.name)
            lines.append(f"# {f.name} = ..." if v is None else f"{f.name} = {toml_value(v)}")
            lines.append("")
        return "\n".join(lines)


_EXPECTED = {bool: "true or false", int: "an integer", float: "a finite number", str: "a string"}


def _check(f, v):
    m = f.metadata
    if v is None:
        return [] if m["optional"] else [f"{f.name} is missing; expected a value"]
    kind = _kind(f)
    if kind is bool:
        ok = isinstance(v, bool)
    elif kind is int:
        ok = isinstance(v, int) and not isinstance(v, bool)
    elif kind is float:
        ok = isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)
    else:
        ok = isinstance(v, str)
    if not ok:
        return [f"{f.name} is {v!r}; expected {_EXPECTED[kind]}"]
    out = []
    if m["low"] is not None and v < m["low"]:
        out.append(f"{f.name} is {v!r}; expected at least {m['low']:g}")
    if m["high"] is not None and v > m["high"]:
        out.append(f"{f.name} is {v!r}; expected at most {m['high']:g}")
    if m["choices"] is not None and v not in m["choices"]():
        out.append(f"{f.name} is {v!r}; expected one of {', '.join(m['choices']())}")
    return out


def _kind(f):
    """The field's value type (``X | None`` -> X)."""
    kind = f.type
    if not isinstance(kind, type):
        kind = next(a for a in typing.get_args(kind) if a is not type(None))
    return kind


def load_config(path, base=None):
    """Read an approach configuration file (TOML, the keys of ApproachConfig at top level or
    under ``[config]``, as ``config.toml`` of a run writes them); keys it leaves out keep
    ``base``'s values (default: the defaults). Raises ConfigError naming the file and every
    problem."""
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise ConfigError(path, [f"{path} does not exist"]) from None
    except IsADirectoryError:
        raise ConfigError(path, [f"{path} is a folder; expected a TOML file"]) from None
    except OSError as e:
        raise ConfigError(path, [f"cannot read {path}: {e.strerror}"]) from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as e:
        raise ConfigError(path, [f"not TOML: {e}"]) from None
    if "config" in data:
        # a run's config.toml: the keys under [config], beside the [run] and [versions]
        # tables it records; anything else at the top level is a mistake, not ignored
        if not isinstance(data["config"], dict):
            raise ConfigError(path, [f"config is {data['config']!r}; expected a [config] table"])
        stray = [k for k in data if k not in ("config", "run", "versions")]
        if stray:
            raise ConfigError(
                path,
                [
                    f"top-level key {k!r} beside the [config] table; move it into [config] "
                    "(or drop the [config] header)"
                    for k in stray
                ],
            )
        data = data["config"]
    names = {f.name for f in dataclasses.fields(ApproachConfig)}
    problems = [
        f"unknown key {k!r}; known: {', '.join(sorted(names))}" for k in data if k not in names
    ]
    known = {k: v for k, v in data.items() if k in names}
    cfg = dataclasses.replace(base or ApproachConfig(), **known)
    problems += cfg.problems()
    if problems:
        raise ConfigError(path, problems)
    return cfg
