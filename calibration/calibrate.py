"""The calibration campaign (``avgsim calibrate``): OCT generation, lens calibration and the
corner-cube corrections of both targets for one sensor description, into one ILOAD the
sensor flies (docs/calibrate.md).

The stages run in order, each on the ILOAD the ones before it made, each in a folder of its
own under the campaign's:

1. ``lens/``: ``lens_study`` on the description's lens (rendered or drawn board); the
   fitted imager calibration (FL, centre, roll and eq 4, the boresight aligned) replaces
   the ILOAD's.
2. ``oct/``: ``generate_oct`` renders the signal, sizes and validation sweeps; the
   tabulated OCT replaces the ILOAD's.
3. ``cornercube-srt/``, ``cornercube-lrt/``: ``distortion_study`` per target; the fitted
   apparent depth and glass index go on the target.
4. ``centroid/``: ``centroid_study`` against the apparent points of the ILOAD so far; the
   fitted centroid bias correction of each target goes into the ILOAD
   (``Iload.centroid``).

A stage is done when its folder holds its product (``iload_lens.toml``, ``iload_oct.toml``,
``iload_cornercube.toml``, ``iload_centroid.toml``) and the settings it was run with
(``stage.json``) are the campaign's: then it is read back, not run again. An interrupted
stage resumes where its sweep stopped (the sweep engine's NetCDF checkpoints), on local
workers or a Dask scheduler. A folder made with other settings is refused, not overwritten.

The product is ``iload_calibrated.toml`` and its binary image ``iload_calibrated.bin``
(with its CRC), both checked to read back to the same ILOAD, with a header saying what
made each part, and ``summary.md``.
"""

import dataclasses
import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from avgsim.calibration.centroid_bias import (
    CENTROID_RANGES_M,
    STUDY_SPOT_REL_ERROR,
    centroid_study,
)
from avgsim.calibration.cube_distortion import distortion_study
from avgsim.calibration.lens import lens_study
from avgsim.calibration.oct_table import OCT_RANGES, OctCriteria, generate_oct
from avgsim.calibration.sweep import differences_text
from avgsim.files import atomic_path, write_text
from avgsim.pipeline.iload import Iload, IloadError
from avgsim.provenance import versions
from avgsim.render import use_variant
from avgsim.sim.config import ApproachConfig
from avgsim.sim.description import default_sensor
from avgsim.validation import (
    MAX_DATA_FILE_BYTES,
    Field,
    check_input_file,
    dataclass_schema,
    read_input_file,
    value_problems,
)

__all__ = ["STAGES", "CalibrationError", "CalibrationPlan", "CalibrationResult", "calibrate"]

#: The stages, in the order they run.
STAGES = ("lens", "oct", "cornercube-srt", "cornercube-lrt", "centroid")


class CalibrationError(ValueError):
    """A campaign that cannot run or resume as asked (the message says why)."""


@dataclass(frozen=True)
class CalibrationPlan:
    """What each stage of the campaign does (the defaults are the studies' own).

    Attributes
    ----------
    lens_board : str
        ``"rendered"`` (the board rendered through the lens, its pupil and focus) or
        ``"drawn"``.
    lens_frames : int
        Board poses.
    oct_ranges : tuple of float
        Table ranges, m.
    oct_validation_poses : int
        Acquisitions between the table's ranges.
    oct_max_tilt_deg : float
        Tilt envelope of the table's sizes and validation.
    oct_size_tilt_azimuths_deg : tuple of float
        Tilt azimuths of its size sweep.
    oct_sun_phases_deg : tuple of float
        The sun phases its cap, threshold and validation take besides the scene's
        (``OctCriteria.sun_phases_deg``; () for the scene's alone).
    oct_signal_rel_error : float
        Its signal sweep's render noise on each spot's total
        (``OctCriteria.signal_rel_error``).
    srt_ranges, lrt_ranges : tuple of float
        Ranges of each target's corner-cube study, m.
    cube_tilts_deg, cube_tilt_azimuths_deg : tuple of float
        Its tilts and tilt azimuths.
    centroid_ranges : tuple of float
        Ranges of the centroid bias study, m (``centroid_bias.CENTROID_RANGES_M``).
    centroid_draws : int
        Its frame-noise draws per sub-pixel phase.
    centroid_renders : int
        Its renders pooled per target and range.
    centroid_spot_rel_error : float
        Its renders' noise on each spot's total (``centroid_bias.STUDY_SPOT_REL_ERROR``).
    seed : int
        Every stage's seed.
    """

    # the scalar keys are Fields (avgsim.validation): __post_init__ checks them; the grids
    # are code
    lens_board: str = Field(str, "rendered", choices=("rendered", "drawn")).dataclass_field()
    lens_frames: int = Field(int, 24, low=4).dataclass_field()
    oct_ranges: tuple = None
    oct_validation_poses: int = Field(int, 160, low=1).dataclass_field()
    oct_max_tilt_deg: float = Field(float, 15.0, low=0.0, high=60.0, unit="deg").dataclass_field()
    oct_size_tilt_azimuths_deg: tuple = (0.0, 90.0, 225.0)
    oct_sun_phases_deg: tuple = OctCriteria().sun_phases_deg
    oct_signal_rel_error: float = Field(
        float, OctCriteria().signal_rel_error, low=1e-4, high=0.2
    ).dataclass_field()
    srt_ranges: tuple = (3.0, 6.0)
    lrt_ranges: tuple = (10.0, 30.0)
    cube_tilts_deg: tuple = (0.0, 10.0, 20.0, 30.0)
    cube_tilt_azimuths_deg: tuple = (0.0, 90.0)
    centroid_ranges: tuple = CENTROID_RANGES_M
    centroid_draws: int = Field(int, 32, low=2, high=4096).dataclass_field()
    centroid_renders: int = Field(int, 4, low=1, high=64).dataclass_field()
    centroid_spot_rel_error: float = Field(
        float, STUDY_SPOT_REL_ERROR, low=1e-4, high=0.1
    ).dataclass_field()
    seed: int = Field(int, 1, low=0).dataclass_field()

    def __post_init__(self):

        if self.oct_ranges is None:
            object.__setattr__(self, "oct_ranges", tuple(float(r) for r in OCT_RANGES))
        schema = dataclass_schema(CalibrationPlan)
        problems = value_problems(schema, self)
        grids = {}
        for name, low, high, what in (
            ("oct_ranges", 0.0, 1e4, "ranges > 0 m"),
            ("srt_ranges", 0.0, 1e4, "ranges > 0 m"),
            ("lrt_ranges", 0.0, 1e4, "ranges > 0 m"),
            ("centroid_ranges", 0.0, 1e4, "ranges > 0 m"),
            ("cube_tilts_deg", -1e-9, 90.0, "tilts from 0 to below 90 deg"),
            ("cube_tilt_azimuths_deg", -360.0, 360.0, "azimuths inside +-360 deg"),
            ("oct_size_tilt_azimuths_deg", -360.0, 360.0, "azimuths inside +-360 deg"),
        ):
            try:
                v = tuple(float(r) for r in getattr(self, name))
            except (TypeError, ValueError):
                v = ()
            if not v or not all(low < r < high for r in v) or len(set(v)) != len(v):
                problems.append(f"{name} is {getattr(self, name)!r}; expected distinct {what}")
            grids[name] = tuple(sorted(v))
        if len(grids["oct_ranges"]) < 3:
            problems.append(f"oct_ranges has {len(grids['oct_ranges'])}; expected at least three")
        if problems:
            raise CalibrationError("CalibrationPlan(): " + "; ".join(problems))
        for name, v in grids.items():  # sorted: the same grid in any order is the same stage
            object.__setattr__(self, name, v)
        for name, spec in schema.items():  # a numpy integer as int, an integer as float...
            object.__setattr__(self, name, spec.load(getattr(self, name)))

    def stage_settings(self, stage):
        """The settings a stage runs with (what ``stage.json`` records)."""
        common = {"seed": self.seed}
        if stage == "lens":
            return common | {"board": self.lens_board, "frames": self.lens_frames}
        if stage == "oct":
            return common | {
                "ranges": list(self.oct_ranges),
                "validation_poses": self.oct_validation_poses,
                "max_tilt_deg": self.oct_max_tilt_deg,
                "size_tilt_azimuths_deg": list(self.oct_size_tilt_azimuths_deg),
                "signal_rel_error": self.oct_signal_rel_error,
            }
        if stage == "centroid":
            return common | {
                "ranges": list(self.centroid_ranges),
                "draws": self.centroid_draws,
                "renders": self.centroid_renders,
                "spot_rel_error": self.centroid_spot_rel_error,
            }
        role = stage.removeprefix("cornercube-")
        return common | {
            "ranges": list(getattr(self, f"{role}_ranges")),
            "tilts_deg": list(self.cube_tilts_deg),
            "tilt_azimuths_deg": list(self.cube_tilt_azimuths_deg),
        }


@dataclass
class CalibrationResult:
    """The calibrated ILOAD, what each stage found, and which stages were read back."""

    iload: object
    figures: dict = field(default_factory=dict)  # stage -> {figure: value}
    resumed: tuple = ()  # stages read back from their folders
    out: Path | None = None


def calibrate(
    out,
    *,
    sensor=None,
    config=None,
    plan=None,
    workers=None,
    scheduler=None,
    progress=None,
):
    """Run (or resume) the calibration campaign of ``sensor`` into the folder ``out``.

    Parameters
    ----------
    out : path
        The campaign's folder: a stage folder each, then ``iload_calibrated.toml``,
        ``iload_calibrated.bin``, ``summary.md`` and ``sensor.toml``.
    sensor : SensorDescription, optional
        Default: the shipped default.
    config : ApproachConfig, optional
        The scene the OCT and corner-cube stages render (cube kind, face, sun); default
        the demo's.
    plan : CalibrationPlan, optional
    workers, scheduler
        The sweep engine's (local processes, or a Dask scheduler address).
    progress : callable, optional
        ``progress(stage, message)`` as each stage starts, resumes or ends.

    Returns
    -------
    CalibrationResult
    """

    sensor = sensor or default_sensor()
    config = config or ApproachConfig()
    plan = plan or CalibrationPlan()
    if config.cube == "hollow":
        raise CalibrationError(
            "calibrate(): the scene's cubes are hollow, with no refraction to correct; expected "
            "a solid cube kind (the corner-cube stages fit the glass's apparent depth)"
        )
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    say = progress or (lambda stage, message: None)
    scene = config.scene_settings()
    iload = sensor.iload
    figures, resumed, made_by = {}, [], {}
    for stage in STAGES:
        folder = out / stage
        settings = plan.stage_settings(stage) | {"scene": scene, "sensor": sensor.to_dict()}
        settings["iload"] = iload.to_dict()  # what the stage starts from
        product = folder / _STAGES[stage][0]
        text = _settings_text(settings, stage)
        if _done(folder, product, text, stage):
            say(stage, f"read back from {folder}")
            resumed.append(stage)
        else:
            say(stage, "running")
            folder.mkdir(parents=True, exist_ok=True)
            # the settings first (so a rerun knows the folder), "done" once it has finished
            write_text(folder / "stage.json", _record(text, done=False))
            so_far = sensor.replace(iload=iload, iload_origin="the campaign's stages so far")
            _STAGES[stage][1](folder, so_far, config, plan, workers, scheduler)
            if not product.is_file():
                raise CalibrationError(
                    f"calibrate(): the {stage} stage wrote no {product.name} in {folder}; see "
                    f"its summary.md"
                )
            write_text(folder / "stage.json", _record(text, done=True))
            say(stage, "done")
        made = _load_iload(product, stage)
        iload, figures[stage] = _STAGES[stage][2](iload, made, folder)
        made_by[stage] = made.name
        if figures[stage].get("warning"):
            say(stage, figures[stage]["warning"])
    name = f"{sensor.name} calibrated (lens, OCT, SRT and LRT corner cubes)"
    iload = iload.replace(name=name)
    _write_products(out, iload, sensor, plan, figures, made_by)
    return CalibrationResult(iload, figures, tuple(resumed), out)


def _settings_text(settings, stage):
    """The settings as canonical JSON (sorted keys, no NaN): what ``stage.json`` holds and
    a rerun compares."""
    try:
        return json.dumps(settings, sort_keys=True, allow_nan=False)
    except (TypeError, ValueError) as e:
        raise CalibrationError(
            f"calibrate(): the {stage} stage's settings are not plain finite data ({e}); "
            f"expected numbers, strings, lists and tables"
        ) from None


def _record(text, *, done):
    record = {"done": done, "settings": json.loads(text)}
    return json.dumps(record, sort_keys=True, indent=1) + "\n"


def _done(folder, product, text, stage):
    """Whether a stage's folder holds its finished product made with these settings;
    CalibrationError when it holds another's."""
    record = folder / "stage.json"
    if not record.is_file():
        if folder.is_dir() and any(folder.iterdir()):
            raise CalibrationError(
                f"calibrate(): {folder} holds files but no stage.json: not a {stage} stage of "
                f"a campaign; choose a new output folder"
            )
        return False
    try:
        recorded = json.loads(read_input_file(record).decode("utf-8"))
        done, settings = recorded["done"], recorded["settings"]
    except (OSError, ValueError, KeyError, TypeError, RecursionError) as e:
        raise CalibrationError(
            f"calibrate(): {record} is not a stage record ({type(e).__name__}: {e}); expected "
            f'{{"done": ..., "settings": ...}} as calibrate() writes it; remove the folder to '
            f"run the stage again"
        ) from None
    wanted = json.loads(text)
    if settings != wanted:
        changed = differences_text(settings, wanted)
        raise CalibrationError(
            f"calibrate(): {folder} was made with other settings ({changed}: "
            f"another sensor, scene, plan or an earlier stage's result); choose a new "
            f"output folder, or remove this one and the stages after it"
        )
    return done is True and product.is_file()


def _load_iload(path, stage):

    try:
        return Iload.from_toml(path)
    except IloadError as e:
        raise CalibrationError(f"calibrate(): the {stage} stage's {path}: {e}") from None


# -- the stages -----------------------------------------------------------------------------


def _run_lens(folder, sensor, config, plan, workers, scheduler):

    if plan.lens_board == "rendered":
        use_variant()
    sensor.write(folder, ["avgsim calibrate: the sensor description of the lens stage"])
    lens_study(
        sensor.camera,
        iload=sensor.iload,
        n_frames=plan.lens_frames,
        seed=plan.seed,
        out=folder,
        board=plan.lens_board,
        notes=[sensor.provenance()],
    )


def _run_oct(folder, sensor, config, plan, workers, scheduler):

    generate_oct(
        folder,
        config=config,
        sensor=sensor,
        ranges=plan.oct_ranges,
        criteria=dataclasses.replace(
            OctCriteria(),
            max_tilt_deg=plan.oct_max_tilt_deg,
            size_tilt_azimuths_deg=plan.oct_size_tilt_azimuths_deg,
            sun_phases_deg=tuple(float(p) for p in plan.oct_sun_phases_deg),
            signal_rel_error=plan.oct_signal_rel_error,
        ),
        validation_poses=plan.oct_validation_poses,
        seed=plan.seed,
        workers=workers,
        scheduler=scheduler,
    )


def _run_cube(role):
    def run(folder, sensor, config, plan, workers, scheduler):

        distortion_study(
            folder,
            role=role,
            ranges=getattr(plan, f"{role}_ranges"),
            tilts_deg=plan.cube_tilts_deg,
            tilt_azimuths_deg=plan.cube_tilt_azimuths_deg,
            config=config,
            sensor=sensor,
            seed=plan.seed,
            workers=workers,
            scheduler=scheduler,
        )

    return run


def _run_centroid(folder, sensor, config, plan, workers, scheduler):
    centroid_study(
        folder,
        ranges=plan.centroid_ranges,
        config=config,
        sensor=sensor,
        draws=plan.centroid_draws,
        renders=plan.centroid_renders,
        spot_rel_error=plan.centroid_spot_rel_error,
        seed=plan.seed,
        workers=workers,
        scheduler=scheduler,
    )


def _merge_centroid(iload, made, folder):
    """The fitted corrections, and the study's RMS bias before and after them."""
    import xarray as xr

    figures = {
        f"{role}_rows": made.centroid[role].range_m.size if role in made.centroid else 0
        for role in ("srt", "lrt")
    }
    try:
        check_input_file(folder / "centroid.nc", MAX_DATA_FILE_BYTES)
        with xr.open_dataset(folder / "centroid.nc", engine="h5netcdf") as ds:
            for key in ("rms_before_px", "rms_after_px"):
                v = ds[key].values
                figures[key] = float(np.sqrt(np.nanmean(v**2))) if np.isfinite(v).any() else 0.0
    except (OSError, KeyError, ValueError):
        figures["warning"] = f"no centroid study in {folder / 'centroid.nc'}"
    if not made.centroid:
        figures["warning"] = "the centroid study measured no target: no correction"
    return iload.replace(centroid=made.centroid), figures


def _merge_lens(iload, made, folder):
    im = made.imager
    figures = {"fl_px": im.fl, "x0_px": im.x0, "y0_px": im.y0, "theta_rad": im.theta}
    return iload.replace(imager=im, rows=made.rows, cols=made.cols), figures


def _merge_oct(iload, made, folder):
    figures = {"ranges": len(made.oct.range_m), "range_max_m": float(made.oct.range_m[-1])}
    figures |= _oct_validation(folder / "validation.nc")
    return iload.replace(oct=made.oct), figures


def _oct_validation(path):
    """The OCT stage's validation: Acquisitions tried and succeeded inside its envelope,
    and a warning when they miss the share the table is held to."""
    import xarray as xr

    try:
        check_input_file(path, MAX_DATA_FILE_BYTES)
        with xr.open_dataset(path, engine="h5netcdf") as ds:
            ok = ds["success"].values.ravel()
    except (OSError, KeyError, ValueError):
        return {"validated": 0, "succeeded": 0, "warning": f"no OCT validation in {path}"}
    ok = ok[np.isfinite(ok)].astype(bool)
    n, k = int(ok.size), int(ok.sum())
    out = {"validated": n, "succeeded": k}
    required = OctCriteria().required_success
    if n and k / n < required:
        out["warning"] = (
            f"the OCT's validation: {k}/{n} Acquisitions ({100 * k / n:.1f}%) miss the "
            f"{100 * required:.0f}% it is held to (oct/summary.md lists the failures); the "
            f"table goes into the ILOAD as generated"
        )
    return out


def _merge_cube(role):
    def merge(iload, made, folder):
        t = getattr(made, role)
        target = dataclasses.replace(
            getattr(iload, role),
            apparent_depth_m=t.apparent_depth_m,
            refractive_index=t.refractive_index,
        )
        figures = {"apparent_depth_m": t.apparent_depth_m, "refractive_index": t.refractive_index}
        return iload.replace(**{role: target}), figures

    return merge


#: Per stage: its product file, how it runs, and how its product goes into the ILOAD.
_STAGES = {
    "lens": ("iload_lens.toml", _run_lens, _merge_lens),
    "oct": ("iload_oct.toml", _run_oct, _merge_oct),
    "cornercube-srt": ("iload_cornercube.toml", _run_cube("srt"), _merge_cube("srt")),
    "cornercube-lrt": ("iload_cornercube.toml", _run_cube("lrt"), _merge_cube("lrt")),
    "centroid": ("iload_centroid.toml", _run_centroid, _merge_centroid),
}


def _write_products(out, iload, sensor, plan, figures, made_by):
    """The calibrated ILOAD as TOML and binary, each read back and compared first."""

    image = iload.to_bytes()
    if Iload.from_bytes(image) != iload or Iload.from_toml(iload.to_toml()) != iload:
        raise CalibrationError(
            "calibrate(): the calibrated ILOAD does not read back to itself (TOML or binary)"
        )
    lens, oct_, srt, lrt, centroid = (figures[s] for s in STAGES)
    lines = [
        "avgsim calibrate: the calibrated ILOAD",
        sensor.provenance(),
        f"lens/ ({plan.lens_board} board, {plan.lens_frames} poses): imager calibration FL "
        f"{lens['fl_px']:.3f} px, X_0 {lens['x0_px']:.3f}, Y_0 {lens['y0_px']:.3f} px, theta "
        f"{1e6 * lens['theta_rad']:.1f} urad and eq 4 ({made_by['lens']})",
        f"oct/ ({oct_['ranges']} ranges to {oct_['range_max_m']:g} m; validation "
        f"{oct_['succeeded']}/{oct_['validated']} Acquisitions): the OCT ({made_by['oct']})",
        f"cornercube-srt/: SRT apparent depth {1e3 * srt['apparent_depth_m']:.2f} mm, index "
        f"{srt['refractive_index']:.4f}",
        f"cornercube-lrt/: LRT apparent depth {1e3 * lrt['apparent_depth_m']:.2f} mm, index "
        f"{lrt['refractive_index']:.4f}",
        f"centroid/: centroid bias correction, {centroid['srt_rows']} SRT and "
        f"{centroid['lrt_rows']} LRT ranges; RMS bias over the study "
        f"{centroid.get('rms_before_px', float('nan')):.4f} px, "
        f"{centroid.get('rms_after_px', float('nan')):.4f} px after it",
        "versions: " + ", ".join(f"{k} {v}" for k, v in versions().items()),
    ]
    header = "".join(f"# {line}\n" for line in lines)
    write_text(out / "iload_calibrated.toml", header + iload.to_toml())

    with atomic_path(out / "iload_calibrated.bin") as tmp:
        Path(tmp).write_bytes(image)
    flown = sensor.replace(iload=iload, iload_origin="avgsim calibrate (iload_calibrated.toml)")
    flown.write(
        out,
        [
            "avgsim calibrate: the sensor description flying the calibrated ILOAD",
            "(--sensor THIS_FILE flies it; everything else is the description calibrated)",
        ],
    )
    summary = [
        "# avgsim calibrate",
        "",
        f"The calibrated ILOAD {iload.name!r}: iload_calibrated.toml and iload_calibrated.bin "
        f"({len(image)} bytes with its CRC; both read back to the same ILOAD). Each stage's "
        "folder has its own summary.md.",
        "",
        *[f"- {line}" for line in lines[2:7]],
        "",
        *[f"**Warning** ({st}): {f['warning']}." for st, f in figures.items() if "warning" in f],
        "",
        lines[1],
        "",
        "To fly it: `--sensor OUT/sensor.toml` (the description with the calibrated ILOAD "
        "inline), e.g. `avgsim demo --sensor OUT/sensor.toml`.",
    ]
    write_text(out / "summary.md", "\n".join(summary) + "\n")
