"""The sweep engine: local spawn workers, in-process and Dask give the same Dataset; resume;
failures recorded and retried; provenance."""

import json

import numpy as np
import pytest

from avgsim.calibration.sweep import Sweep, SweepError, run_sweep
from avgsim.sim.description import shipped_sensor

OUTPUTS = ("success", "n_spots", "range_error_rel", "attitude_error_deg", "lrt_size_max")


def spot_sweep(**kw):
    """Acquisition on drawn spots (no rendering): fast, seeded, pose-dependent."""
    return Sweep(
        name="acquire-spots",
        task="avgsim.calibration.tasks:acquire",
        coords={"range_m": [12.0, 40.0], "tilt_deg": [0.0, 8.0], "tilt_azimuth_deg": [30.0]},
        outputs=OUTPUTS,
        settings=kw.pop("settings", {"source": "spots"}),
        seed=kw.pop("seed", 3),
        **kw,
    )


@pytest.fixture(scope="module")
def serial():
    return run_sweep(spot_sweep(), workers=0)


@pytest.mark.xdist_group("sweep_serial")
def test_results_are_placed_on_the_grid(serial):
    from avgsim.calibration.tasks import acquire

    assert serial["success"].dims == ("range_m", "tilt_deg", "tilt_azimuth_deg")
    assert serial["done"].values.all()
    sw = spot_sweep()
    # each cell equals the task called directly with its point and seed
    for flat, point in sw.points():
        direct = acquire(**point, source="spots", seed=sw.task_seed(flat, point))
        cell = serial.sel(point)
        for k in OUTPUTS:
            np.testing.assert_equal(float(cell[k]), direct[k])
    assert float(serial["success"].sum()) == 4  # every drawn pose is acquired
    info = json.loads(serial.attrs["sweep"])
    assert info["name"] == "acquire-spots" and info["settings"] == {"source": "spots"}
    assert "numpy" in json.loads(serial.attrs["versions"])


def three_task_sweep():
    """spot_sweep's grid cut to three tasks (three ranges, one tilt): each spawned worker
    costs an interpreter and avgsim's imports, and three tasks on two workers that retire
    after one each leave a task queued."""
    import dataclasses

    sw = spot_sweep()
    return dataclasses.replace(
        sw, coords={**sw.coords, "range_m": [12.0, 25.0, 40.0], "tilt_deg": [8.0]}
    )


@pytest.mark.slow
def test_local_spawn_workers_give_the_same_dataset():
    serial = run_sweep(three_task_sweep(), workers=0)
    assert serial["done"].values.all() and serial["done"].size == 3
    # a new process per task, and workers retiring with a task still queued (what
    # deadlocks ProcessPoolExecutor's max_tasks_per_child, CPython gh-115634)
    local = run_sweep(three_task_sweep(), workers=2, tasks_per_worker=1)
    assert local.identical(serial.assign_attrs(local.attrs))


@pytest.mark.slow
@pytest.mark.xdist_group("sweep_serial")
def test_dask_local_cluster_gives_the_same_dataset(serial):
    distributed = pytest.importorskip("distributed")
    with (
        distributed.LocalCluster(
            n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None
        ) as cluster,
        distributed.Client(cluster) as client,
    ):
        on_dask = run_sweep(spot_sweep(), scheduler=client)
        by_address = run_sweep(spot_sweep(), scheduler=cluster.scheduler_address)
        # a sensor description travels in the settings, self-contained: the workers read
        # no file (here the DART example's generated ILOAD, 1280 x 1024, flies the spots)
        dart = spot_sweep(settings={"source": "spots", "sensor": shipped_sensor("dart").to_dict()})
        dart_on_dask = run_sweep(dart, scheduler=client)
    assert on_dask.identical(serial.assign_attrs(on_dask.attrs))
    assert by_address.identical(serial.assign_attrs(by_address.attrs))
    dart_serial = run_sweep(dart, workers=0)
    assert dart_on_dask.identical(dart_serial.assign_attrs(dart_on_dask.attrs))
    assert json.loads(dart_serial.attrs["sweep"])["settings"]["sensor"]["name"] == "dart-like"
    assert not dart_serial.identical(serial.assign_attrs(dart_serial.attrs))


@pytest.mark.xdist_group("sweep_serial")
def test_resume_skips_what_is_done_and_refuses_another_sweep(tmp_path, serial):
    out = tmp_path / "s.nc"
    calls = []
    ds = run_sweep(spot_sweep(), out, workers=0, progress=lambda d, n: calls.append((d, n)))
    assert calls[0] == (0, 4) and calls[-1] == (4, 4)
    assert ds.identical(serial.assign_attrs(ds.attrs))
    calls.clear()
    again = run_sweep(spot_sweep(), out, workers=0, progress=lambda d, n: calls.append((d, n)))
    assert calls == [(4, 4)]  # nothing left to run
    assert again.identical(ds)
    with pytest.raises(SweepError, match=r"made with other settings \(seed differs\)"):
        run_sweep(spot_sweep(seed=4), out, workers=0)
    assert run_sweep(spot_sweep(), out, workers=0).identical(ds)  # the file survived


def test_a_failing_task_is_recorded_and_retried(tmp_path):
    out = tmp_path / "f.nc"
    sw = Sweep(
        name="bad-source",
        task="avgsim.calibration.tasks:acquire",
        coords={"range_m": [12.0, 40.0], "source": ["spots", "nonsense"]},
        outputs=("success",),
    )
    with pytest.raises(SweepError) as e:
        run_sweep(sw, out, workers=0)
    assert "2 of 4 tasks" in str(e.value) and "source is 'nonsense'" in str(e.value)
    assert len(e.value.failures) == 2
    import xarray as xr

    with xr.open_dataset(out, engine="h5netcdf") as f:
        ds = f.load()
    assert ds["done"].sel(source="spots").values.all()
    assert not ds["done"].sel(source="nonsense").values.any()
    assert len(json.loads(ds.attrs["errors"])) == 2


def test_bad_sweeps_are_refused():
    with pytest.raises(SweepError, match=r"expected 'package\.module:function'"):
        Sweep("x", "no_colon", {"a": [1]}, ("y",))
    with pytest.raises(SweepError, match="repeats values"):
        Sweep("x", "m:f", {"a": [1, 1]}, ("y",))
    with pytest.raises(SweepError, match="also coordinates"):
        Sweep("x", "m:f", {"a": [1]}, ("a",))
    with pytest.raises(SweepError, match="cannot import task"):
        run_sweep(Sweep("x", "avgsim.nothing:here", {"a": [1]}, ("y",)), workers=0)
