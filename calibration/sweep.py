"""Sweeps: grids of independent tasks on local worker processes or Dask, results in NetCDF.

A :class:`Sweep` names a task function (``"package.module:function"``), the grid's axes
(``coords``: ranges x attitudes x seeds x settings) and fixed keywords. ``run_sweep`` calls
the task once per grid point, ``task(**point, **settings, seed=...)``, which returns a dict
of scalar outputs, and gathers them into an xarray Dataset with the grid as dimensions:

- executors: local worker processes (spawn start method, each worker process recycled
  after ``tasks_per_worker`` tasks to bound memory growth, one Dr.Jit thread each by
  default), in-process (``workers=0``), or Dask distributed (``scheduler="tcp://HOST:PORT"``
  or a ``distributed.Client``). Every worker process sets up its own Dr.Jit thread count;
  the render functions select their Mitsuba variant on first use in each process.
- determinism: a task's seed is its ``seed`` coordinate when the grid has one, else drawn
  from ``(sweep.seed, flat index)`` by numpy's SeedSequence; results are placed by index,
  so every executor gives the same Dataset.
- output: NetCDF (h5netcdf), rewritten through a ``.part`` rename every
  ``checkpoint_every`` results and at the end, with provenance attributes (the sweep's
  definition, versions, creation time). Resumable: rerun with the same file and the tasks
  already done are skipped; a file of another sweep is refused.
- failures: a task that raises is recorded (its message in the ``errors`` attribute) and
  the others go on; ``run_sweep`` then raises SweepError naming them, the partial results
  saved, so a rerun retries only those.
"""

import dataclasses
import importlib
import json
import multiprocessing as mp
import os
import signal
import socket
import time
from dataclasses import dataclass, field
from pathlib import Path
from urllib.parse import urlsplit

import numpy as np

from avgsim.provenance import versions
from avgsim.validation import MAX_DATA_FILE_BYTES, check_input_file

__all__ = ["Sweep", "SweepError", "run_sweep"]

#: Seconds to wait for a Dask scheduler before the sweep gives up.
CONNECT_TIMEOUT_S = 10


class SweepError(RuntimeError):
    """A sweep that could not run, or whose tasks failed (``failures``: point -> message)."""

    def __init__(self, message, failures=None):
        self.failures = dict(failures or {})
        super().__init__(message)


@dataclass(frozen=True)
class Sweep:
    """A grid of independent tasks.

    Parameters
    ----------
    name : str
    task : str
        ``"package.module:function"``; called as ``function(**point, **settings, seed=s)``
        and returning a dict of scalar outputs (float, int or bool).
    coords : dict of str -> sequence
        The grid's axes, in order; numbers or strings.
    outputs : tuple of str
        The output names the Dataset holds (float64, NaN where not done).
    settings : dict
        Fixed keywords (JSON-serialisable).
    seed : int
        Seeds the tasks when the grid has no ``seed`` axis.
    """

    name: str
    task: str
    coords: dict
    outputs: tuple
    settings: dict = field(default_factory=dict)
    seed: int = 0

    def __post_init__(self):
        problems = []
        if ":" not in self.task:
            problems.append(f"task is {self.task!r}; expected 'package.module:function'")
        coords = {}
        for k, v in self.coords.items():
            values = list(np.asarray(v).ravel().tolist()) if not isinstance(v, list) else list(v)
            if not values:
                problems.append(f"coordinate {k!r} is empty")
            if len(set(values)) != len(values):
                problems.append(f"coordinate {k!r} repeats values")
            coords[k] = values
        clash = set(self.outputs) & set(coords)
        if clash:
            problems.append(f"outputs {sorted(clash)} are also coordinates")
        if not self.outputs:
            problems.append("outputs is empty")
        try:
            json.dumps(self.settings)
        except TypeError as e:
            problems.append(f"settings are not JSON-serialisable: {e}")
        if problems:
            raise SweepError(f"Sweep({self.name!r}): " + "; ".join(problems))
        object.__setattr__(self, "coords", coords)
        object.__setattr__(self, "outputs", tuple(self.outputs))

    @property
    def shape(self):
        return tuple(len(v) for v in self.coords.values())

    def points(self):
        """(flat index, point dict) of every grid point, in C order."""
        names = list(self.coords)
        for flat, idx in enumerate(np.ndindex(*self.shape)):
            yield flat, {n: self.coords[n][i] for n, i in zip(names, idx, strict=True)}

    def task_seed(self, flat, point):
        if "seed" in point:
            return int(point["seed"])
        return int(np.random.SeedSequence([int(self.seed), int(flat)]).generate_state(1)[0])

    def definition(self):
        """The sweep as JSON: its identity for provenance and resuming."""
        return json.dumps(dataclasses.asdict(self), sort_keys=True)


_SETUP = {"done": False}


def _setup_process(threads):
    """Once per worker process: Dr.Jit's thread count (the variant is chosen by the render
    functions on first use)."""
    if _SETUP["done"]:
        return
    _SETUP["done"] = True
    if threads:
        os.environ.setdefault("OMP_NUM_THREADS", str(threads))

        try:
            import drjit as dr

            dr.set_thread_count(int(threads))
        except Exception:  # no usable Dr.Jit: tasks that render will say so themselves
            pass


def _resolve(task):
    module, _, name = task.partition(":")
    try:
        return getattr(importlib.import_module(module), name)
    except (ImportError, AttributeError) as e:
        raise SweepError(f"run_sweep(): cannot import task {task!r}: {e}") from None


def _run_task(task, flat, point, settings, seed, threads):
    """One task in a worker: (flat index, outputs dict or None, error message or None)."""
    _setup_process(threads)
    try:
        result = _resolve(task)(**point, **settings, seed=seed)
        return flat, {k: _scalar(v) for k, v in dict(result).items()}, None
    except Exception as e:  # recorded, the sweep goes on
        return flat, None, f"{type(e).__name__}: {e}"


def _scalar(v):
    v = np.asarray(v)
    if v.ndim != 0:
        raise TypeError(f"task output of shape {v.shape}; expected a scalar")
    return float(v)


def _empty_dataset(sweep):
    import xarray as xr

    dims = list(sweep.coords)
    data = {k: (dims, np.full(sweep.shape, np.nan)) for k in sweep.outputs}
    data["done"] = (dims, np.zeros(sweep.shape, np.int8))
    return xr.Dataset(
        data,
        coords={k: np.asarray(v) for k, v in sweep.coords.items()},
        attrs={
            "sweep": sweep.definition(),
            "versions": json.dumps(versions(), sort_keys=True),
            "created": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
            "errors": "{}",
        },
    )


def _load(sweep, out):
    import xarray as xr

    try:
        check_input_file(out, MAX_DATA_FILE_BYTES)  # a FIFO or a device in its place
    except (OSError, ValueError) as e:
        reason = getattr(e, "strerror", None) or e
        raise SweepError(
            f"run_sweep(): cannot read {out}: {reason}; choose another output or remove it"
        ) from None
    try:
        with xr.open_dataset(out, engine="h5netcdf") as f:
            ds = f.load()
    except Exception as e:
        raise SweepError(
            f"run_sweep(): {out} exists but is not a readable sweep file ({e}); "
            "choose another output or remove it"
        ) from None
    if ds.attrs.get("sweep") != sweep.definition():
        try:
            recorded = json.loads(ds.attrs.get("sweep", "{}"))
        except (ValueError, TypeError, RecursionError):
            recorded = None
        if not isinstance(recorded, dict) or recorded.get("name") != sweep.name:
            other = recorded.get("name", "?") if isinstance(recorded, dict) else "?"
            raise SweepError(
                f"run_sweep(): {out} holds another sweep ({other!r}, not {sweep.name!r}); "
                "choose another output file to keep it"
            )
        changed = differences_text(recorded, json.loads(sweep.definition()))
        raise SweepError(
            f"run_sweep(): {out} was made with other settings ({changed}); choose "
            "another output file to keep it, or remove it to start again"
        )
    try:  # what run_sweep reads back besides the outputs
        errors = json.loads(ds.attrs.get("errors", "{}"))
        if not isinstance(errors, dict):
            raise TypeError("errors is not a table")
        ds["done"].values.reshape(sweep.shape)
    except (ValueError, TypeError, KeyError, RecursionError) as e:
        raise SweepError(
            f"run_sweep(): {out} is not a readable sweep file ({type(e).__name__}: {e}); "
            "choose another output or remove it"
        ) from None
    return ds


def differences(a, b, where=""):
    """Dotted paths at which two JSON values differ.

    Examples
    --------
    >>> differences({"seed": 1, "settings": {"draws": 4, "ranges": [1, 2]}},
    ...             {"seed": 1, "settings": {"draws": 8, "ranges": [1, 3]}, "x": 0})
    ['settings.draws', 'settings.ranges', 'x']
    """
    if isinstance(a, dict) and isinstance(b, dict):
        out = []
        for k in sorted(set(a) | set(b)):
            out += differences(a.get(k), b.get(k), f"{where}.{k}" if where else k)
        return out
    return [] if a == b else [where or "the settings"]


def differences_text(a, b, limit=6):
    """``differences(a, b)`` as a phrase: the first ``limit`` paths, then how many more,
    and the verb (``"seed differs"``, ``"seed, settings.draws differ"``); where the values
    are equal but written otherwise (``1`` and ``1.0``), ``"the definition differs"``.

    Examples
    --------
    >>> differences_text({"seed": 1, "k": 2}, {"seed": 2, "k": 3})
    'k, seed differ'
    >>> differences_text({"k": 1.0}, {"k": 1})
    'the definition differs (as written)'
    """
    changed = differences(a, b)
    if not changed:
        return "the definition differs (as written)"
    more = f" and {len(changed) - limit} more" if len(changed) > limit else ""
    verb = "differs" if len(changed) == 1 else "differ"
    return ", ".join(changed[:limit]) + more + " " + verb


def _save(ds, out):
    tmp = Path(out).with_name(Path(out).name + ".part")
    ds.to_netcdf(tmp, engine="h5netcdf")
    tmp.replace(out)


def run_sweep(
    sweep,
    out=None,
    *,
    scheduler=None,
    workers=None,
    tasks_per_worker=20,
    threads_per_worker=1,
    checkpoint_every=10,
    progress=None,
):
    """Run every task of ``sweep`` not already done in ``out``; returns the xarray Dataset.

    Parameters
    ----------
    sweep : Sweep
    out : path, optional
        NetCDF file: resumed if it exists (same sweep only), checkpointed as results come.
    scheduler : str or distributed.Client, optional
        Dask scheduler address (``"tcp://HOST:PORT"``) or client; None: local processes.
    workers : int, optional
        Local worker processes (default: the CPU count; 0: run in this process).
    tasks_per_worker : int
        A local worker process is replaced after this many tasks.
    threads_per_worker : int
        Dr.Jit threads per worker process (0: Dr.Jit's default).
    progress : callable, optional
        ``progress(done, total)`` after each result.
    """
    out = None if out is None else Path(out)
    ds = _load(sweep, out) if out is not None and out.exists() else _empty_dataset(sweep)
    errors = json.loads(ds.attrs.get("errors", "{}"))
    done = ds["done"].values.reshape(-1)
    todo = [(f, p) for f, p in sweep.points() if not done[f]]
    total = int(np.prod(sweep.shape))
    values = {k: ds[k].values.reshape(-1) for k in sweep.outputs}
    n_done = total - len(todo)
    if progress is not None:
        progress(n_done, total)
    since_save = 0

    def record(flat, result, error):
        nonlocal n_done, since_save
        if error is None:
            missing = [k for k in sweep.outputs if k not in result]
            if missing:
                error = f"the task returned no {', '.join(missing)}"
        if error is not None:
            errors[str(flat)] = error
        else:
            for k in sweep.outputs:
                values[k][flat] = result[k]
            done[flat] = 1
            errors.pop(str(flat), None)
        n_done += 1
        since_save += 1
        if progress is not None:
            progress(n_done, total)
        if out is not None and since_save >= checkpoint_every:
            _write_back(ds, sweep, values, done, errors)
            _save(ds, out)
            since_save = 0

    args = [
        (sweep.task, f, p, sweep.settings, sweep.task_seed(f, p), threads_per_worker)
        for f, p in todo
    ]
    if todo:
        _resolve(sweep.task)  # a task that cannot be imported fails here, not in every worker
    try:
        if scheduler is not None:
            _run_dask(scheduler, args, record)
        elif workers == 0:
            for a in args:
                record(*_run_task(*a))
        else:
            _run_local(args, record, workers or os.cpu_count() or 1, tasks_per_worker)
    finally:
        _write_back(ds, sweep, values, done, errors)
        if out is not None:
            _save(ds, out)
    if errors:
        points = dict(sweep.points())
        failures = {json.dumps(points[int(f)]): msg for f, msg in errors.items()}
        listing = "\n".join(f"  - {p}: {m}" for p, m in list(failures.items())[:10])
        more = f"\n  ... and {len(failures) - 10} more" if len(failures) > 10 else ""
        saved = f"; the other results are in {out}, rerun to retry" if out is not None else ""
        raise SweepError(
            f"run_sweep(): {len(failures)} of {total} tasks of {sweep.name!r} failed{saved}:\n"
            + listing
            + more,
            failures,
        )
    return ds


def _write_back(ds, sweep, values, done, errors):
    for k in sweep.outputs:
        ds[k].values[...] = values[k].reshape(sweep.shape)
    ds["done"].values[...] = done.reshape(sweep.shape)
    ds.attrs["errors"] = json.dumps(errors, sort_keys=True)


def _run_task_packed(a):
    return _run_task(*a)


def _run_local(args, record, workers, tasks_per_worker):
    # multiprocessing.Pool, not ProcessPoolExecutor: the executor's max_tasks_per_child
    # deadlocks once a worker retires with tasks still queued (CPython gh-115634, 3.11-3.14)

    ctx = mp.get_context("spawn")
    pool = ctx.Pool(
        processes=min(workers, len(args)) or 1,
        maxtasksperchild=max(int(tasks_per_worker), 1),
        initializer=_ignore_sigint,
    )
    try:
        for result in pool.imap_unordered(_run_task_packed, args):
            record(*result)
        pool.close()
    except BaseException:
        pool.terminate()
        raise
    finally:
        pool.join()


def _ignore_sigint():
    # Ctrl-C reaches the whole process group: the parent stops the pool and saves what is
    # done; the workers must not die first with tracebacks of their own

    signal.signal(signal.SIGINT, signal.SIG_IGN)


def _check_scheduler(address):
    """Raise SweepError unless a TCP scheduler answers at ``address`` (checked with a plain
    socket first: a distributed.Client that fails to connect lingers and blocks on exit)."""

    where = f"run_sweep(): the Dask scheduler {address!r}"
    parts = urlsplit(address if "://" in str(address) else f"tcp://{address}")
    if parts.scheme != "tcp":
        return  # tls://, inproc:// ...: left to distributed
    try:
        host, port = parts.hostname, parts.port
    except ValueError:
        host = port = None
    if not host or port is None:
        raise SweepError(f"{where} is not an address; expected tcp://HOST:PORT")
    try:
        socket.create_connection((host, port), timeout=CONNECT_TIMEOUT_S).close()
    except OSError as e:
        raise SweepError(
            f"{where} cannot be reached within {CONNECT_TIMEOUT_S} s ({e.strerror or e}); "
            "expected a running scheduler"
        ) from None


def _run_dask(scheduler, args, record):
    try:
        from distributed import Client, as_completed
    except ImportError:
        raise SweepError("run_sweep(): scheduler= needs Dask distributed installed") from None
    own = not isinstance(scheduler, Client)
    if own:
        _check_scheduler(scheduler)
        client = Client(scheduler, timeout=CONNECT_TIMEOUT_S, set_as_default=False)
    else:
        client = scheduler
    try:
        futures = [client.submit(_run_task, *a, pure=False) for a in args]
        for fut in as_completed(futures):
            record(*fut.result())
    finally:
        if own:
            client.close()
