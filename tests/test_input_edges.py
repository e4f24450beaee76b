"""The edges of every reader (docs/validation.md, "Files, sizes and nesting"): paths that
name no regular file or one over its bound, reflector counts that grow the work as a cube,
and nesting deeper than a parser recurses, each refused at once by the reader's own error,
naming the input; resumes that name what changed."""

import json
import os
import threading

import numpy as np
import pytest

from avgsim.validation import (
    MAX_DATA_FILE_BYTES,
    MAX_TEXT_FILE_BYTES,
    InputFileError,
    check_input_file,
    read_input_file,
)


def _in_time(fn, timeout_s=20.0):
    """``fn()``'s exception (or None), failing the test if it does not return in time (a
    reader blocked on a FIFO)."""
    out = {}

    def run():
        try:
            fn()
            out["error"] = None
        except BaseException as e:  # handed to the test
            out["error"] = e

    t = threading.Thread(target=run, daemon=True)
    t.start()
    t.join(timeout_s)
    assert not t.is_alive(), "the reader blocked"
    return out["error"]


@pytest.fixture
def bad_files(tmp_path):
    """Paths that are not regular files within the bound: a character device, a FIFO
    nobody writes, a folder, and sparse files (no disk used) over MAX_TEXT_FILE_BYTES and
    over MAX_DATA_FILE_BYTES (for the readers of frames and layer files)."""
    fifo = tmp_path / "pipe"
    os.mkfifo(fifo)
    big, huge = tmp_path / "big", tmp_path / "huge"
    for path, size in ((big, MAX_TEXT_FILE_BYTES), (huge, MAX_DATA_FILE_BYTES)):
        with open(path, "wb") as f:
            f.truncate(size + 1)
    folder = tmp_path / "folder"
    folder.mkdir()
    return {
        "/dev/zero": ("/dev/zero", "character device"),
        "fifo": (fifo, "FIFO"),
        "folder": (folder, "folder"),
        "big": (big, "bytes"),
        "huge": (huge, "bytes"),
    }


def test_the_shared_helper_refuses_without_opening(bad_files, tmp_path):
    for key, (path, words) in bad_files.items():
        if key == "huge":
            continue
        for fn in (check_input_file, read_input_file):
            e = _in_time(lambda fn=fn, path=path: fn(path))
            assert isinstance(e, OSError) and words in e.strerror, (path, e)
            assert e.filename == os.fspath(path)
    e = _in_time(lambda: read_input_file(tmp_path / "none"))
    assert isinstance(e, FileNotFoundError)
    ok = tmp_path / "ok.toml"
    ok.write_bytes(b"a = 1\n")
    assert read_input_file(ok) == b"a = 1\n"
    with pytest.raises(InputFileError, match="expected a file of at most 3 bytes"):
        read_input_file(ok, max_bytes=3)


def _readers(tmp_path):
    """Every reader of a file a user names, with the error it must raise."""
    from avgsim.pipeline.frames import FrameError, read_frame
    from avgsim.pipeline.iload import Iload, IloadError
    from avgsim.render.exr import LayerFileError, read_layer_header, read_layers
    from avgsim.scenes.description import SceneError, load_scene
    from avgsim.sim.config import ConfigError, load_config
    from avgsim.sim.description import SensorDescriptionError, load_sensor
    from avgsim.sim.trajectory import TrajectoryError, load_trajectory

    return {
        "load_config": (load_config, ConfigError),
        "load_sensor": (load_sensor, SensorDescriptionError),
        "load_scene": (load_scene, SceneError),
        "Iload.from_toml": (lambda p: Iload.from_toml(os.fspath(p)), IloadError),
        "load_trajectory": (load_trajectory, TrajectoryError),
        "read_layers": (read_layers, LayerFileError),
        "read_layer_header": (read_layer_header, LayerFileError),
        "read_frame": (read_frame, FrameError),  # given a link named .npy (below)
    }


def _linked(tmp_path, target, suffix):
    """A link with the suffix a reader wants, to ``target``."""
    link = tmp_path / f"link{abs(hash(str(target)))}{suffix}"
    if not link.is_symlink():
        link.symlink_to(target)
    return link


DATA_READERS = ("read_layers", "read_layer_header", "read_frame")


def test_every_reader_refuses_a_path_that_is_not_a_regular_file(bad_files, tmp_path):
    for name, (read, error) in _readers(tmp_path).items():
        for key, (path, words) in bad_files.items():
            if key == ("big" if name in DATA_READERS else "huge"):
                continue  # within this reader's bound
            if name == "read_frame":  # the suffix it reads by, on a link to the path
                path = _linked(tmp_path, path, ".npy")
            e = _in_time(lambda read=read, path=path: read(path))
            assert isinstance(e, error), (name, path, e)
            assert str(path) in str(e) and words in str(e), (name, path, str(e))


def test_a_description_naming_a_device_or_a_fifo_is_refused(bad_files, tmp_path):
    """The files a sensor description names (an ILOAD, a Target Matrix, a camera model)
    are read through the same helper: each such path gives a problem naming it."""
    from avgsim.sim.description import SensorDescriptionError, load_sensor

    for what, table in (
        ("flight.iload", '[flight]\niload = "{p}"\n'),
        ("targets.srt.matrix", '[targets.srt]\nmatrix = "{p}"\n'),
        ("camera.cameramodel", '[camera]\ncameramodel = "{p}"\n'),
    ):
        for key, (path, words) in bad_files.items():
            if key == "huge":
                continue
            if what == "targets.srt.matrix":  # a matrix file is named .toml
                path = _linked(tmp_path, path, ".toml")
            f = tmp_path / "sensor.toml"
            f.write_text(table.format(p=path))
            e = _in_time(lambda f=f: load_sensor(f))
            assert isinstance(e, SensorDescriptionError), (what, path, e)
            assert str(path) in str(e) and words in str(e), (what, path, str(e))


def test_the_command_line_refuses_a_fifo_with_exit_2(tmp_path):
    """`avgsim sensor show` and `avgsim approach --config` on a FIFO: exit 2 at once."""
    import subprocess
    import sys

    fifo = tmp_path / "pipe"
    os.mkfifo(fifo)
    for args in (["sensor", "show", str(fifo)], ["approach", "--config", str(fifo),
                                                "--out", str(tmp_path / "o")]):  # fmt: skip
        r = subprocess.run(
            [sys.executable, "-m", "avgsim", *args], capture_output=True, text=True, timeout=60
        )
        assert r.returncode == 2, (args, r.stderr)
        assert "FIFO" in r.stderr and "Traceback" not in r.stderr


@pytest.mark.parametrize("n", [17, 40, 200, 400])
def test_a_target_matrix_beyond_the_reflector_bound_is_refused_at_once(n):
    from avgsim.pipeline.targets import MAX_REFLECTORS, Target

    rng = np.random.default_rng(n)
    p = np.c_[np.zeros(n), rng.uniform(-1, 1, (n, 2))]
    with pytest.raises(ValueError, match=f"3 <= n <= {MAX_REFLECTORS} reflectors"):
        Target("big", p)
    # the bound itself is taken, and its default triples are all of them
    t = Target("most", p[:MAX_REFLECTORS])
    assert len(t.triples) == 560 == MAX_REFLECTORS * 15 * 14 // 6


def test_triples_beyond_the_distinct_ones_are_refused():
    from avgsim.pipeline.targets import Target

    p = [[0, 0, 0], [0, 1, 0], [0, 0, 1], [0, 1, 1]]
    with pytest.raises(ValueError, match="at most 4, the distinct triples"):
        Target("t", p, triples=[(0, 1, 2)] * 5)
    with pytest.raises(ValueError, match="listed twice"):
        Target("t", p, triples=[(0, 1, 2), (2, 1, 0)])


def _nested(depth, kind):
    return ("[" * depth + "]" * depth) if kind == "array" else ("{a = " * depth + "1" + "}" * depth)


@pytest.mark.parametrize("depth", [40, 400, 4000, 100_000])
def test_nesting_at_any_depth_is_a_malformed_file_not_a_recursion_error(tmp_path, depth):
    """Arrays and inline tables nested to any depth, at a key each reader reads: its own
    error, never RecursionError; the same for JSON (a command, a serve header, a stage
    record)."""
    from avgsim.calibration.calibrate import CalibrationError, _done
    from avgsim.pipeline import messages as msg
    from avgsim.pipeline.iload import Iload, IloadError
    from avgsim.scenes.description import SceneError, load_scene
    from avgsim.sim.config import ConfigError, load_config
    from avgsim.sim.description import SensorDescriptionError, load_sensor

    for kind in ("array", "table"):
        value = _nested(depth, kind)
        for read, error, text in (
            (load_config, ConfigError, f"seed = {value}\n"),
            (load_sensor, SensorDescriptionError, f"[camera]\nintrinsics = {value}\n"),
            (load_scene, SceneError, f"[cube]\nkind = {value}\n"),
            (lambda p: Iload.from_toml(os.fspath(p)), IloadError, f"name = {value}\n"),
        ):
            f = tmp_path / "in.toml"
            f.write_text(text)
            e = _in_time(lambda read=read, f=f: read(f))
            assert isinstance(e, error), (read, kind, type(e), e)
    deep = "[" * depth + "]" * depth
    with pytest.raises(msg.MessageError):
        msg.from_json('{"type": "AcquisitionCommand", "range_estimate": ' + deep + "}")
    stage = tmp_path / "stage"
    stage.mkdir()
    (stage / "stage.json").write_text('{"done": true, "settings": ' + deep + "}")
    e = _in_time(lambda: _done(stage, stage / "x", "{}", "oct"))
    assert isinstance(e, CalibrationError), e  # not a record, or one of other settings


def _tiny_sweep(**settings):
    """One Acquisition on drawn spots: a sweep that runs in a moment."""
    from avgsim.calibration.sweep import Sweep

    return Sweep(
        name="acquire-spots",
        task="avgsim.calibration.tasks:acquire",
        coords={"range_m": [12.0], "tilt_deg": [0.0], "tilt_azimuth_deg": [30.0]},
        outputs=("success",),
        settings={"source": "spots", **settings},
        seed=3,
    )


def test_a_resume_with_other_settings_names_the_keys_that_differ(tmp_path):
    from avgsim.calibration.sweep import Sweep, SweepError, run_sweep

    sweep = _tiny_sweep

    out = tmp_path / "s.nc"
    run_sweep(sweep(), out, workers=0)
    with pytest.raises(SweepError, match=r"other settings \(settings\.max_tilt_deg differs\)"):
        run_sweep(sweep(max_tilt_deg=20.0), out, workers=0)
    renamed = Sweep(**{**json.loads(sweep().definition()), "name": "other"})
    with pytest.raises(SweepError, match="holds another sweep \\('acquire-spots', not 'other'"):
        run_sweep(renamed, out, workers=0)


def test_process_refuses_layer_files_that_do_not_compose_before_any_work(tmp_path):
    """A layer file without the background laser (laser.808; it would be composed as a
    laser that is off) or with a layer at a band the camera has no transmittance for is
    refused, exit 2, naming the file and the layer, before the first file is processed
    (here the bad file is the second) and without writing the responses."""
    from typer.testing import CliRunner

    from avgsim.cli import app
    from avgsim.optics.camera import CameraModel
    from avgsim.render.exr import render_metadata, write_layers

    camera = CameraModel("LENSMODEL_PINHOLE", [20.0, 20.0, 7.5, 7.5], imagersize=(16, 16))
    meta = render_metadata(camera=camera, R_world_sensor=np.eye(3), t_world_sensor=np.zeros(3),
                           spp=1, seed=0)  # fmt: skip
    ones = np.ones((16, 16), np.float32)
    good = {"laser.850": ones, "laser.808": ones, "sun.850": ones, "sun.808": ones}
    for bad, words in (
        ({"laser.850": ones, "sun.850": ones}, "no laser.808 layer"),
        ({**good, "sun.900": ones}, "layer sun.900 is at 900 nm, where the camera has no"),
    ):
        folder = tmp_path / f"f{len(bad)}"
        folder.mkdir()
        write_layers(folder / "a.exr", good, metadata=meta)
        write_layers(folder / "b.exr", bad, metadata=meta)
        out = tmp_path / f"r{len(bad)}.jsonl"
        r = CliRunner().invoke(app, ["process", str(folder), "--range-estimate", "10",
                                     "--out", str(out)])  # fmt: skip
        assert r.exit_code == 2, r.output
        assert str(folder / "b.exr") in r.output and words in r.output, r.output
        assert not out.exists()


def test_a_sweep_output_that_is_a_fifo_is_refused_not_read(tmp_path):
    from avgsim.calibration.sweep import SweepError, run_sweep

    fifo = tmp_path / "s.nc"
    os.mkfifo(fifo)
    sweep = _tiny_sweep()
    e = _in_time(lambda: run_sweep(sweep, fifo, workers=0))
    assert isinstance(e, SweepError) and "FIFO" in str(e) and str(fifo) in str(e), e


def test_a_layer_file_whose_header_camera_is_not_one_is_refused(tmp_path):
    """A header value the camera cannot take (an f-number that is not a number, an axes
    matrix of four values, an unknown lens) is a LayerFileError naming the file, and
    `avgsim process` exits 2 on it."""
    from typer.testing import CliRunner

    from avgsim.cli import app
    from avgsim.optics.camera import CameraModel
    from avgsim.render.exr import LayerFileError, render_metadata, write_layers
    from avgsim.sim.source import RecordedLayers

    camera = CameraModel("LENSMODEL_PINHOLE", [20.0, 20.0, 7.5, 7.5], imagersize=(16, 16))
    good = render_metadata(camera=camera, R_world_sensor=np.eye(3), t_world_sensor=np.zeros(3),
                           spp=1, seed=0)  # fmt: skip
    ones = np.ones((16, 16), np.float32)
    layers = {"laser.850": ones, "laser.808": ones}
    for k, change in enumerate(
        (
            {"f_number": "abc"},
            {"R_camera_sensor": [1.0, 0.0, 0.0, 1.0]},
            {"lensmodel": "LENSMODEL_NONE"},
        )
    ):
        folder = tmp_path / f"f{k}"
        folder.mkdir()
        write_layers(folder / "a.exr", layers, metadata={**good, **change})
        with pytest.raises(LayerFileError, match=r"a\.exr"):
            RecordedLayers(folder).check()
        r = CliRunner().invoke(app, ["process", str(folder), "--range-estimate", "10"])
        assert r.exit_code == 2 and "a.exr" in r.output and "Traceback" not in r.output


def test_serve_reads_its_trajectory_when_it_starts(tmp_path):
    """A configuration's trajectory that cannot be read refuses the service at once (the
    command exits 2), not each request later as if it were the client's."""
    from avgsim.interfaces.serve import SensorService, ServeError
    from avgsim.pipeline.iload import spot_iload
    from avgsim.sim.config import ApproachConfig
    from avgsim.sim.description import default_sensor

    fifo = tmp_path / "t.csv"
    os.mkfifo(fifo)
    desc = default_sensor().replace(iload=spot_iload())
    for path in (fifo, tmp_path / "none.csv"):
        e = _in_time(
            lambda path=path: SensorService(
                desc, ApproachConfig(trajectory=str(path)), frames="drawn"
            )
        )
        assert isinstance(e, ServeError) and str(path) in str(e), e


def test_a_resume_file_with_odd_contents_is_a_sweep_error(tmp_path):
    """A NetCDF in a sweep's place whose attributes or variables are not a sweep's (a
    'sweep' that is not text, an 'errors' that is not a table, no 'done'): SweepError, not
    a traceback; a definition equal but for how a number is written is named as such."""
    import xarray as xr

    from avgsim.calibration.sweep import SweepError, differences_text, run_sweep

    sweep = _tiny_sweep()
    out = tmp_path / "s.nc"
    ds = run_sweep(sweep, out, workers=0)
    for k, bad in enumerate(
        (ds.assign_attrs(sweep=7), ds.assign_attrs(errors="[1, 2]"), ds.drop_vars("done"))
    ):
        path = tmp_path / f"bad{k}.nc"
        bad.to_netcdf(path, engine="h5netcdf")
        with pytest.raises(SweepError, match=rf"bad{k}\.nc"):
            run_sweep(sweep, path, workers=0)
    assert differences_text({"k": 1.0}, {"k": 1}) == "the definition differs (as written)"
    assert isinstance(xr.open_dataset(out, engine="h5netcdf").load(), xr.Dataset)


def test_a_layer_file_is_refused_by_its_decoded_size_before_its_pixels(tmp_path, monkeypatch):
    """A compressed layer file can be a thousand times smaller than its pixels: its data
    window and layer count are checked against the bounds before anything is decoded (a
    side over MAX_LAYER_SIDE; the decoded bytes over MAX_DATA_FILE_BYTES, lowered here so
    that a small file shows it)."""

    from avgsim.render import exr
    from avgsim.render.exr import MAX_LAYER_SIDE, LayerFileError, read_layers, write_layers

    wide = np.zeros((1, MAX_LAYER_SIDE + 1), np.float32)
    write_layers(tmp_path / "wide.exr", {"laser.850": wide})
    with pytest.raises(LayerFileError, match=f"1 pixel|{MAX_LAYER_SIDE + 1} x 1"):
        read_layers(tmp_path / "wide.exr")
    small = {"laser.850": np.ones((16, 16), np.float32), "laser.808": np.ones((16, 16), np.float32)}
    write_layers(tmp_path / "small.exr", small)
    assert read_layers(tmp_path / "small.exr")[0].keys() == small.keys()
    monkeypatch.setattr(exr, "MAX_DATA_FILE_BYTES", 2047)
    with pytest.raises(LayerFileError, match="would decode to 2048 bytes"):
        read_layers(tmp_path / "small.exr")
