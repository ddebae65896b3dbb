"""Where a batch job's per-model tasks run: worker processes on this machine (joblib, the default) or a Dask
cluster (``--scheduler``). The batch jobs (:mod:`curation.filter`, :mod:`curation.prep`, the hull inputs) hand
their tasks to a :class:`BatchRunner` and write every result themselves.

``--scheduler`` on ``fullformer-curate filter``, ``fullformer-prep sample-udf`` and ``fullformer-prep hulls``::

    (not given)        joblib worker processes on this machine, ``--workers N``
    local:N            a ``distributed`` LocalCluster of N worker processes on this machine (one task each)
    tcp://host:8786    a running Dask scheduler and its workers (``dask scheduler`` / ``dask worker``,
                       dask-jobqueue's SLURMCluster, ...; docs/cluster.md); tls:// and other Dask addresses too

What a batch job on a cluster relies on, and what it does when that fails:

- **Only the client writes.** The process that runs the command discovers the models, decides what is
  already finished (resume), submits the rest and writes every result (entries, score rows) as it arrives.
  Workers read inputs only, at the same absolute path as the client (a shared file system); they never need
  the output folder.
- **Worker check before any task**: every connected worker must import this package, see the input folders
  and (Blender backend) find Blender; otherwise :class:`ClusterError` names the worker, its host and what it
  lacks, and nothing is written. (A worker without the package cannot even unpickle a task: Dask would wait
  forever.) Workers that join after the check are not checked.
- **A worker that dies**: Dask reruns its tasks on other workers, up to
  ``distributed.scheduler.allowed-failures`` worker deaths per task (default 3). A task out of tries comes
  back as :class:`TaskLost`; the job records its models as lost, goes on, and a re-run does them. Each result
  is written once, when it reaches the client; its future is then released, so a later worker death does
  not recompute finished work.
- **The scheduler going away**: :class:`ClusterError` ("lost the Dask scheduler ..."); everything received
  until then is written, and re-running the command resumes.

Per-task threads: a joblib worker gets an equal share of this machine's cores; a Dask task gets one thread
(Dask's own convention: its nanny sets ``OMP_NUM_THREADS=1``; start as many worker processes as cores).

``distributed`` is the optional ``dask`` extra (``pip install -e ".[dask]"``); it is imported only when a
``--scheduler`` asks for it, so the joblib path and the CLI start-up do not pay for it.
"""
from __future__ import annotations

import concurrent.futures
import contextlib
import dataclasses
import logging
import os
import re
import uuid
from pathlib import Path
from typing import Any, Callable, Iterable, Iterator

logger = logging.getLogger(__name__)

SCHEDULER_HELP = ("Where the tasks run: not given = joblib processes on this machine (--workers); local:N = a "
                  "Dask LocalCluster of N worker processes here; tcp://HOST:PORT = a running Dask scheduler "
                  "(workers need this package and the inputs at the same path; docs/cluster.md).")
WORKER_WAIT_S = 60.0     # how long a connected client waits for the first worker
CONNECT_TIMEOUT_S = 30.0  # reaching the scheduler
_ADDRESS = re.compile(r"^[a-z][a-z0-9+.-]*://\S+$")


class ClusterError(RuntimeError):
    """The scheduler cannot be reached or went away, or a worker cannot run the job (the message says which)."""


@dataclasses.dataclass(frozen=True)
class TaskLost:
    """The result of a task that did not come back: its workers died (``reason`` says how) or it raised there."""

    reason: str


@dataclasses.dataclass(frozen=True)
class SchedulerSpec:
    """A parsed ``--scheduler``: kind "joblib" (default), "local" (``n_workers``) or "address"."""

    kind: str
    address: str | None = None
    n_workers: int = 0

    def describe(self) -> str:
        return {"joblib": "joblib on this machine", "local": f"Dask LocalCluster local:{self.n_workers}",
                "address": f"Dask scheduler {self.address}"}[self.kind]


def parse_scheduler(value: str | None) -> SchedulerSpec:
    """``None`` / ``""`` / ``"joblib"`` -> joblib; ``"local:N"`` (N >= 1) -> a LocalCluster; a Dask address
    (``tcp://host:port``, ``tls://...``) -> that scheduler. Raises ValueError naming ``--scheduler`` otherwise."""
    if value is None or str(value).strip() in ("", "joblib"):
        return SchedulerSpec("joblib")
    text = str(value).strip()
    if text.startswith("local:"):
        count = text.split(":", 1)[1]
        if not count.isdigit() or int(count) < 1:
            raise ValueError(f"--scheduler {text!r}: local:N needs a worker count N >= 1, e.g. local:4")
        return SchedulerSpec("local", n_workers=int(count))
    if not _ADDRESS.match(text):
        raise ValueError(f"--scheduler {text!r}: expected local:N or a Dask scheduler address such as "
                         "tcp://host:8786")
    return SchedulerSpec("address", address=text)


def default_threads(n_workers: int) -> int:
    """Threads per joblib task: all cores for one worker (0 = all), else an equal share (no oversubscription)."""
    cores = os.cpu_count() or 1
    return 0 if n_workers == 1 else max(1, cores // n_workers)


def _indexed(index: int, fn: Callable, item, *args):
    """A joblib task: ``(index, fn(item, *args))`` so unordered results find their item."""
    return index, fn(item, *args)


class BatchRunner:
    """Runs ``fn(item, *args)`` for many items, results in completion order (see :meth:`map_unordered`).

    kind: "joblib" or "dask"; n_workers: tasks that run at once; remote: workers may be other machines (then
    paths must be absolute and shared, and the job writes no worker-side scratch into its output folder);
    threads_per_task: compute threads a task may use; owner_pid: the pid local workers stop with
    (:func:`fullformer.fileio.stop_with_parent`), None on Dask.
    """

    kind = "base"
    remote = False
    owner_pid: int | None = None

    def __init__(self, n_workers: int, threads_per_task: int, description: str):
        self.n_workers, self.threads_per_task, self.description = int(n_workers), int(threads_per_task), description

    def map_unordered(self, fn: Callable, items: Iterable, *args) -> Iterator[tuple[Any, Any]]:
        """Yield ``(item, result)`` per item as tasks finish; ``result`` is a :class:`TaskLost` for a task
        that did not come back. Raises ClusterError when the scheduler goes away."""
        raise NotImplementedError


class JoblibRunner(BatchRunner):
    """joblib processes on this machine (``workers`` >= 1, or -1 for one per core); a task's exception
    propagates (the batch jobs' tasks catch their own per-model failures)."""

    kind = "joblib"

    def __init__(self, workers: int):
        n = workers if workers > 0 else max(1, (os.cpu_count() or 1) + 1 + workers)  # joblib: -1 = all cores
        super().__init__(n, default_threads(n), f"joblib, {n} process(es)")
        self.workers = workers
        self.owner_pid = os.getpid()

    def map_unordered(self, fn, items, *args):
        from joblib import Parallel, delayed

        items = list(items)
        if not items:
            return
        results = Parallel(n_jobs=self.workers, return_as="generator_unordered")(
            delayed(_indexed)(i, fn, item, *args) for i, item in enumerate(items))
        for index, result in results:
            yield items[index], result


class DaskRunner(BatchRunner):
    """Tasks on a ``distributed.Client``'s workers (see the module docstring for faults)."""

    kind = "dask"
    remote = True

    def __init__(self, client, spec: SchedulerSpec):
        n = max(1, sum(client.nthreads().values()))
        super().__init__(n, 1, f"{spec.describe()} ({len(client.nthreads())} workers, {n} threads)")
        self.client, self.spec = client, spec

    def map_unordered(self, fn, items, *args):
        from distributed import as_completed
        from distributed.scheduler import KilledWorker

        items = list(items)
        if not items:
            return
        tag = uuid.uuid4().hex[:8]
        name = getattr(fn, "__name__", "task").strip("_")
        pending = {}
        for i, item in enumerate(items):
            future = self.client.submit(fn, item, *args, pure=False, key=f"{name}-{tag}-{i}")
            pending[future.key] = (future, i)
        try:
            # this client's loop: as_completed would take the default client's, another one in a process with two
            for future in as_completed([f for f, _ in pending.values()], loop=self.client.loop):
                _, index = pending.pop(future.key)
                try:
                    result = future.result()
                except KilledWorker as exc:
                    last = getattr(exc.last_worker, "address", exc.last_worker)
                    result = TaskLost(f"every Dask worker that ran it died ({exc.allowed_failures + 1} tries, last "
                                      f"{last}; distributed.scheduler.allowed-failures); a re-run does it")
                except concurrent.futures.CancelledError as exc:
                    # Nothing in the batch cancels its own tasks: the scheduler is gone (or restarted).
                    raise ClusterError(self._lost_scheduler(exc)) from None
                except Exception as exc:  # noqa: BLE001 -- raised on the worker: record it, go on
                    result = TaskLost(f"the task raised on its Dask worker: {type(exc).__name__}: {exc}")
                future.release()  # a later worker death must not recompute what is already here
                yield items[index], result
        finally:
            if pending and self.client.status == "running":
                self.client.cancel([f for f, _ in pending.values()])

    def _lost_scheduler(self, exc) -> str:
        where = self.spec.address or self.spec.describe()
        return (f"lost the Dask scheduler {where} ({exc}); the results received so far are saved: re-run the same "
                "command to resume")


@contextlib.contextmanager
def open_runner(scheduler: str | None = None, workers: int = 1, inputs: Iterable = (), blender: bool = False,
                connect_timeout: float = CONNECT_TIMEOUT_S):
    """Context manager -> a :class:`BatchRunner` for ``--scheduler`` (:func:`parse_scheduler`).

    joblib: ``workers`` processes. Dask: a LocalCluster it starts (and stops) or a client of the given
    scheduler; waits for a worker, then checks every worker (:func:`check_workers`: ``inputs``, folders or
    files the tasks read, and Blender when ``blender``). Raises ClusterError (scheduler unreachable within
    ``connect_timeout`` s, no worker, a worker that cannot run the job) and ValueError (a bad ``scheduler``)
    before any task.
    """
    spec = parse_scheduler(scheduler)
    if spec.kind == "joblib":
        yield JoblibRunner(workers)
        return
    distributed = _import_distributed(scheduler)
    # distributed logs every connection at INFO; the batch job logs what matters (lost workers are warnings)
    dask_log = logging.getLogger("distributed")
    dask_level = dask_log.level
    dask_log.setLevel(max(dask_level, logging.WARNING))
    cluster = None
    if spec.kind == "local":
        # one task per worker process, like the joblib path; the scheduler's HTTP server on a free port (its
        # default 8787 may belong to another cluster on this machine)
        cluster = distributed.LocalCluster(n_workers=spec.n_workers, threads_per_worker=1, processes=True,
                                           dashboard_address=":0", worker_dashboard_address=None)
        client = distributed.Client(cluster)
    else:
        try:
            client = distributed.Client(spec.address, timeout=connect_timeout)
        except (OSError, TimeoutError) as exc:
            raise ClusterError(f"--scheduler {spec.address}: cannot reach the Dask scheduler ({exc}); is it "
                               "running, and is the address right?") from None
    try:
        try:
            client.wait_for_workers(1, timeout=WORKER_WAIT_S)
        except TimeoutError:
            raise ClusterError(f"--scheduler {spec.address or scheduler}: no worker connected within "
                               f"{WORKER_WAIT_S:g} s") from None
        check_workers(client, inputs, blender)
        runner = DaskRunner(client, spec)
        logger.info("running on %s", runner.description)
        yield runner
    finally:
        with contextlib.suppress(Exception):  # a scheduler that died cannot be closed cleanly
            client.close(timeout=10)
        if cluster is not None:
            with contextlib.suppress(Exception):
                cluster.close(timeout=10)
        dask_log.setLevel(dask_level)


def _import_distributed(scheduler):
    try:
        import distributed
    except ImportError:
        raise ClusterError(f"--scheduler {scheduler}: Dask's `distributed` package is not installed; install the "
                           "optional extra: pip install -e \".[dask]\"") from None
    return distributed


def worker_report(inputs: list[str], blender: bool) -> dict:
    """Runs on each worker: what this worker lacks to run the job. (A worker without this package cannot
    unpickle this function: that shows as an error in place of the report.)"""
    import socket
    import sys

    from fullformer import __version__

    report = {"host": socket.gethostname(), "python": sys.executable, "version": __version__,
              "missing": [p for p in inputs if not os.path.exists(p)], "blender": None}
    if blender:
        from fullformer.render_blender import BlenderNotFound, find_blender

        try:
            find_blender()
        except BlenderNotFound as exc:
            report["blender"] = str(exc)
    return report


def check_workers(client, inputs: Iterable = (), blender: bool = False) -> dict:
    """Ask every connected worker for :func:`worker_report`; raise ClusterError naming each worker that cannot
    import this package, see an input or find Blender. Returns {worker address: report}."""
    from fullformer import __version__

    inputs = [str(Path(p)) for p in inputs]
    reports = client.run(worker_report, inputs, blender, on_error="return")
    problems = []
    for address, report in sorted(reports.items()):
        if isinstance(report, BaseException):
            text = str(report)
            if "ModuleNotFoundError" in text or "ImportError" in text or "No module named" in text:
                problems.append(f"worker {address} cannot import the toolkit ({text}): install this package "
                                "(pip install -e \".[dask]\") in every worker's environment")
            else:
                problems.append(f"worker {address} failed the check: {text}")
            continue
        where = f"worker {address} on {report['host']}"
        for path in report["missing"]:
            problems.append(f"{where} cannot see {path}: every worker needs the inputs at the same path as the "
                            "client (a shared file system)")
        if report["blender"]:
            problems.append(f"{where} has no Blender ({report['blender']}): install bpy there, or use "
                            "--backend open3d")
        if report["version"] != __version__:
            logger.warning("%s runs toolkit %s, this client %s", where, report["version"], __version__)
    if problems:
        raise ClusterError("; ".join(problems))
    return reports
