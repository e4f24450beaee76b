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
from dataclasses import dataclass
from pathlib import Path
from types import MappingProxyType

import numpy as np

from avgsim.files import toml_value
from avgsim.render.quality import SPOT_BATCH_SPP, SPOT_REL_ERROR, SPP
from avgsim.validation import (
    Field,
    ProblemsError,
    Replaceable,
    dataclass_schema,
    read_input_file,
    read_table,
    value_problems,
)

__all__ = ["SCENE_KEYS", "SCHEMA", "SEED_MAX", "ApproachConfig", "ConfigError", "load_config"]

#: The keys of a configuration that make a study's scene and its sampling (what a sweep
#: task needs of the configuration: ApproachConfig.scene_settings).
SCENE_KEYS = (
    "cube", "spread_alpha", "plate", "face", "sun", "sun_phase_deg", "spp", "spot_rel_error",
)  # fmt: skip

#: The largest seed: layer files carry the seed as a 32-bit integer header attribute.
SEED_MAX = 2**31 - 1
#: The host re-sends Acquisition after this many consecutive cycles in Acquisition
#: (``sim.host.HostModel``).
REACQUIRE_AFTER_CYCLES = 10
#: The relative error (1 sigma) of the host's navigation range in those commands.
HOST_RANGE_ERROR = 0.05


class ConfigError(ProblemsError):
    """A configuration with problems; ``problems`` lists each.

    Parameters
    ----------
    where : str or path-like
        What was read (a file, ``"command line"``), the start of the message.
    problems : iterable of str
        One line per problem, each naming its key.
    """

    what = "configuration"


def _f(kind, default, help, **spec):
    """An ApproachConfig field: the key's Field (avgsim.validation) as its metadata, which
    checks it, and which ``to_toml``, the docstring and the command line's help read."""
    return Field(kind, default, help=help, **spec).dataclass_field()


def _cube_kinds():
    from avgsim.scenes.cornercube import KINDS

    return tuple(KINDS)


def _materials():
    from avgsim.scenes.spacecraft import MATERIALS

    return tuple(MATERIALS)


def _centroid_estimators():
    from avgsim.pipeline.centroid import CENTROID_ESTIMATORS

    return CENTROID_ESTIMATORS


@dataclass(frozen=True)
class ApproachConfig(Replaceable):
    """The inputs of one approach run (defaults: the README demo)."""

    start_range: float = _f(float, 120.0, "Start range", unit="m", low=1.5, high=300.0)
    end_range: float = _f(float, 3.0, "End range", unit="m", low=1.5, high=300.0)
    duration: float = _f(
        float, 10.0, "Simulated seconds from start to end range", unit="s", low=0.2, high=3600.0
    )
    trajectory: str | None = _f(
        str,
        None,
        "Trajectory CSV (time_s, x_m, y_m, z_m, pitch/yaw/roll_deg) instead of the "
        "generated approach",
        optional=True,
    )
    aim: str = _f(
        str,
        "origin",
        "Where the generated approach points the boresight: 'origin' (the target frame's "
        "origin) or 'tracked' (the target the sensor tracks: the SRT's reflectors up to the "
        "ILOAD's srt_preferred_below_m, the LRT's from twice that; sim.tracked_aim)",
        choices=("origin", "tracked"),
    )
    range_estimate: float | None = _f(
        float,
        None,
        "Host's range estimate for the Acquisition command (default: the true start range)",
        unit="m",
        low=0.1,
        high=1000.0,
        optional=True,
    )
    cube: str = _f(str, "solid_metal", "Reflector kind", choices=_cube_kinds)
    spread_alpha: float = _f(
        float,
        0.0,
        "Front-face roughness (Beckmann alpha) of lens-less cubes; 0: every reflector has its "
        "target's designed negative lens (docs/oct.md, target designs)",
        low=0.0,
        high=1.0,
    )
    plate: str = _f(str, "black", "Material of the targets' mounting plates", choices=_materials)
    face: str = _f(
        str,
        "mli",
        "Material of the spacecraft face behind the targets ('none': no face)",
        choices=lambda: (*_materials(), "none"),
    )
    sun: bool = _f(bool, True, "Sunlight on the scene")
    sun_phase_deg: float = _f(
        float,
        45.0,
        "Angle at the target between the sun and the sensor (0: the sun behind the sensor)",
        unit="deg",
        low=0.0,
        high=180.0,
    )
    spp: int = _f(int, SPP, "Rays per pixel away from the reflector spots", low=1, high=1024)
    spot_rel_error: float = _f(
        float,
        SPOT_REL_ERROR,
        "Render noise (relative standard error) of each spot's total the adaptive sampling "
        "stops at",
        low=0.001,
        high=0.5,
    )
    spot_batch_spp: int = _f(
        int,
        SPOT_BATCH_SPP,
        "Rays per pixel per adaptive batch over a spot, four batches at least, an even number "
        "(the batches share pupil points in antithetic pairs; approach and serve frames)",
        low=2,
        high=4096,
    )
    host_reacquire_cycles: int = _f(
        int,
        REACQUIRE_AFTER_CYCLES,
        "The host re-sends Acquisition with its navigation range after N cycles in "
        "Acquisition (0: never)",
        low=0,
        high=36000,
    )
    host_range_error: float = _f(
        float,
        HOST_RANGE_ERROR,
        "Relative error (1 sigma) of the host's navigation range in those commands",
        low=0.0,
        high=0.08,
    )
    centroid: str = _f(
        str,
        "moments",
        "Flight centroid estimator of Acquisition and Track: 'moments' (seed 002's eqs 1-2 "
        "with the ILOAD's centroid correction) or 'gaussian' (a pixel-integrated Gaussian "
        "fitted to each small spot; docs/distortion.md)",
        choices=_centroid_estimators,
    )
    save_every: int = _f(int, 20, "Save frames and layers every N cycles (0: none)", low=0)
    max_cycles: int | None = _f(int, None, "Stop after N cycles", low=1, high=36000, optional=True)
    seed: int = _f(int, 1, "Trajectory, render and noise seed", low=0, high=SEED_MAX)
    crlb_centroid_px: float | None = _f(
        float,
        None,
        "Centroid noise per axis and exposure the Cramer-Rao bound of the table and plots "
        "assumes (unset: each cycle's, from each spot's photon and read noise)",
        unit="px",
        low=1e-6,
        optional=True,
    )

    def problems(self):
        """Every problem of this configuration.

        Returns
        -------
        list of str
            One sentence per problem, each naming its key (empty when valid): a Field's
            (type, bounds, choices), then the cross-field rule that ``spot_batch_spp`` be
            even.
        """
        out = value_problems(SCHEMA, self)
        b = self.spot_batch_spp
        if SCHEMA["spot_batch_spp"].problem(b) is None and b % 2:
            out.append(
                f"spot_batch_spp is {b}; expected an even number (the adaptive batches' rays "
                f"share pupil points in antithetic pairs)"
            )
        return out

    def validated(self, where="ApproachConfig"):
        """This configuration, once checked.

        Parameters
        ----------
        where : str
            What the configuration came from, to start the error message.

        Returns
        -------
        ApproachConfig
            ``self``, when it has no problem.

        Raises
        ------
        ConfigError
            Listing every problem (``problems``).
        """
        problems = self.problems()
        if problems:
            raise ConfigError(where, problems)
        return self

    def flown_trajectory(self, iload):
        """The trajectory this configuration flies: its ``trajectory`` file, else the
        generated approach (``sim.approach``, aimed as ``aim`` says).

        Parameters
        ----------
        iload : Iload
            The sensor's ILOAD (its targets, for ``aim = "tracked"``).

        Returns
        -------
        Trajectory

        Raises
        ------
        TrajectoryError
            For a file that cannot be read or a trajectory that cannot be made.
        """
        from avgsim.sim.trajectory import approach, load_trajectory, tracked_aim

        if self.trajectory is not None:
            return load_trajectory(self.trajectory)
        aim = tracked_aim(iload) if self.aim == "tracked" else None
        return approach(self.start_range, self.end_range, self.duration, seed=self.seed, aim=aim)

    def trajectory_problems(self, trajectory):
        """The problems of a trajectory against this configuration's bounds.

        Parameters
        ----------
        trajectory : Trajectory
            The trajectory to fly (``t_sensor``, m; ``time``, s).

        Returns
        -------
        list of str
            A sentence for a sample whose range is outside the start/end range bounds
            (``start_range``'s, m) and for a span beyond ``duration``'s bound (s); empty when
            it can be flown.
        """
        low, high = SCHEMA["start_range"].low, SCHEMA["start_range"].high
        out = []
        r = np.linalg.norm(trajectory.t_sensor, axis=-1)
        for k in (int(np.argmin(r)), int(np.argmax(r))):
            if not low <= r[k] <= high:
                out.append(
                    f"sample {k} (t = {trajectory.time[k]:g} s) is at {r[k]:.4g} m; expected "
                    f"ranges from {low:g} to {high:g} m"
                )
        span = trajectory.end - trajectory.start
        if span > SCHEMA["duration"].high:
            out.append(f"it lasts {span:g} s; expected at most {SCHEMA['duration'].high:g} s")
        return out

    def describe(self, trajectory, variant):
        """One sentence on what a run of this configuration flies, for its summary.

        Parameters
        ----------
        trajectory : Trajectory
            The trajectory flown (``range(t)``, m; ``start``, ``end``, s).
        variant : str
            The renderer's variant, named at the end.

        Returns
        -------
        str
            ``"Trajectory: approach 120.0 m to 3.0 m over 10 s; cube ..., seed 1, <variant>."``
        """
        sun = f"sun at {self.sun_phase_deg:g} deg phase" if self.sun else "no sun"
        where = f"file {self.trajectory}" if self.trajectory else "approach"
        r0, r1 = float(trajectory.range(trajectory.start)), float(trajectory.range(trajectory.end))
        return (
            f"Trajectory: {where} {r0:.1f} m to {r1:.1f} m over "
            f"{trajectory.end - trajectory.start:g} s; cube {self.cube}, spread alpha "
            f"{self.spread_alpha:g}, face {self.face}, {sun}, seed {self.seed}, {variant}."
        )

    def scene_settings(self, **changes):
        """The scene and sampling keys as the plain dict a sweep carries to its tasks.

        Parameters
        ----------
        **changes
            Values that replace this configuration's (or add keys) in the dict.

        Returns
        -------
        dict
            ``SCENE_KEYS``' values (``Sweep.settings``: JSON, and part of the resumable
            run's definition), with ``changes``; ``from_settings`` reads it back.
        """
        return {k: getattr(self, k) for k in SCENE_KEYS} | changes

    @classmethod
    def from_settings(cls, settings, where="sweep settings"):
        """The configuration of a sweep task's settings dict (``scene_settings``).

        Parameters
        ----------
        settings : dict or None
            Field values by name; keys it leaves out keep their defaults.
        where : str
            What the settings came from, to start the error message.

        Returns
        -------
        ApproachConfig
            The configuration, validated (``validated``: ConfigError listing every problem).
        """
        return cls(**(settings or {})).validated(where)

    def sun_direction(self):
        """Where sunlight travels, target frame.

        Returns
        -------
        (3,) tuple of float or None
            The unit vector from a sun at ``sun_phase_deg`` from the sensor's direction
            (-X), in the target's X-Z plane, above the target (-Z is up); None without sun.
        """
        if not self.sun:
            return None
        phi = math.radians(self.sun_phase_deg)
        return (math.cos(phi), 0.0, math.sin(phi))

    def geometry(self, sensor=None):
        """The scene's meshes as the renderer draws them, per band.

        Parameters
        ----------
        sensor : SensorDescription or Iload, optional
            Whose two targets are built (an ILOAD: ``description.iload_sensor``); default
            the shipped description. The targets are the truth the renderer draws,
            whatever the flown ILOAD believes.

        Returns
        -------
        callable
            ``geometry(band) -> list of MeshSpec``: the targets, their cubes of ``cube``
            kind on ``plate`` plates, and, unless ``face`` is "none", the spacecraft face
            behind them (target frame, m; ``band`` in nm).
        """
        from avgsim.scenes import CornerCube, spacecraft_face
        from avgsim.sim.description import SensorDescription, default_sensor, iload_sensor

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

    def frame_source(self, iload, *, keep_layers=False, sensor=None, roi_noise_only=False):
        """The RenderedFrameSource of this configuration's scene.

        Parameters
        ----------
        iload : Iload
            The ILOAD the sensor flies (its frame size; where it believes the reflectors
            are).
        keep_layers : bool
            Keep each request's layers (``RenderedFrameSource.layers``, for EXR output).
        sensor : SensorDescription, optional
            The camera, imager, lasers and targets as built; default the sensor ``iload``
            implies (``description.iload_sensor``: the shipped description for the shipped
            ILOAD).
        roi_noise_only : bool
            As ``RenderedFrameSource``'s.

        Returns
        -------
        RenderedFrameSource
            Called as ``source(request, pose)``.
        """
        from avgsim.sim.description import iload_sensor
        from avgsim.sim.source import RenderedFrameSource

        sensor = sensor or iload_sensor(iload)
        return RenderedFrameSource(
            self.geometry(sensor=sensor),
            iload,
            camera=sensor.camera,
            imager=sensor.imager,
            lasers=sensor.lasers,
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
        """The configuration as TOML, each key with its meaning, unit and bounds.

        Parameters
        ----------
        header : str
            The first comment line.
        table : str, optional
            Write the keys under ``[table]`` (a run's ``config.toml``: ``"config"``).

        Returns
        -------
        str
            TOML text that ``load_config`` reads back to this configuration; each key
            follows a comment from its Field (help, unit, bounds, choices), and a key left
            at None is written commented out.
        """
        lines = [f"# {header}", "# avgsim approach --config FILE reads this back.", ""]
        if table:
            lines += [f"[{table}]", ""]
        for name, spec in SCHEMA.items():
            lines.append(f"# {_explained(spec)}.")
            v = getattr(self, name)
            lines.append(f"# {name} = ..." if v is None else f"{name} = {toml_value(v)}")
            lines.append("")
        return "\n".join(lines)


#: ApproachConfig's keys: name -> validation.Field (its fields' metadata["field"]).
SCHEMA = MappingProxyType(dataclass_schema(ApproachConfig))


def _explained(spec):
    """A key's help with its unit, bounds and choices: ``Start range (m; 1.5 to 300)``."""
    info = [spec.unit] if spec.unit else []
    if spec.low is not None and spec.high is not None:
        info.append(f"{spec.low:g} to {spec.high:g}")
    elif spec.low is not None:
        info.append(f"at least {spec.low:g}")
    if spec.choices is not None:
        info.append(" | ".join(spec.options()))
    return spec.help + (f" ({'; '.join(info)})" if info else "")


def _parameters_doc():
    """ApproachConfig's Parameters section, from its Fields (one source for the help)."""
    lines = ["", "", "    Parameters", "    ----------"]
    for name, spec in SCHEMA.items():
        kind = spec.kind.__name__ + (" or None" if spec.optional else "")
        lines += [f"    {name} : {kind}", f"        {_explained(spec)}."]
    return "\n".join(lines) + "\n    "


if ApproachConfig.__doc__:  # None under python -OO
    ApproachConfig.__doc__ += _parameters_doc()


def load_config(path, base=None):
    """Read an approach configuration file.

    Parameters
    ----------
    path : str or path-like
        A TOML file: the keys of ApproachConfig at the top level or under ``[config]`` (as
        a run's ``config.toml`` writes them, beside ``[run]`` and ``[versions]``).
    base : ApproachConfig, optional
        The values of the keys the file leaves out (default: the defaults).

    Returns
    -------
    ApproachConfig
        The configuration, validated.

    Raises
    ------
    ConfigError
        Naming the file and every problem (an unknown key, a wrong type, a value out of
        bounds or choices, the cross-field rules of ``ApproachConfig.problems``).
    """
    path = Path(path)
    try:
        data = tomllib.loads(read_input_file(path).decode("utf-8"))
    except FileNotFoundError:
        raise ConfigError(path, [f"{path} does not exist"]) from None
    except IsADirectoryError:
        raise ConfigError(path, [f"{path} is a folder; expected a TOML file"]) from None
    except OSError as e:
        raise ConfigError(path, [f"cannot read {path}: {e.strerror}"]) from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as e:
        raise ConfigError(path, [f"not TOML: {e}"]) from None
    except RecursionError:
        raise ConfigError(path, ["not TOML we read: nested too deeply"]) from None
    except ValueError as e:  # a NUL in the path, an integer of too many digits
        raise ConfigError(path, [f"cannot read {path}: {e}"]) from None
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
    base = base or ApproachConfig()
    schema = {k: dataclasses.replace(f, default=getattr(base, k)) for k, f in SCHEMA.items()}
    problems = []
    values = read_table(schema, data, problems)
    # a key with a problem keeps base's value: the cross-field rules see the others
    cfg = dataclasses.replace(base, **values)
    problems += cfg.problems()
    if problems:
        raise ConfigError(path, problems)
    return cfg
