"""Batch jobs on a Dask cluster (curation.cluster): real scheduler and worker processes, real faults.

A worker killed mid-batch (its tasks rescheduled, or -- with no retries allowed -- its models recorded as lost
and done by a re-run), the scheduler killed mid-batch, workers that lack the package or cannot see the inputs,
the Blender backend on workers; every output compared with a run on this machine (joblib).
"""
from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import distributed  # the `dask` extra (scripts/setup.sh installs it)
import numpy as np
import pytest
import trimesh
from click.testing import CliRunner

from curation.cli import curate, prep
from curation.cluster import ClusterError, open_runner, parse_scheduler
from curation.filter import run_filter
from curation.prep import run_hulls, run_sample_udf
from fullformer.data.cache import entry_path, list_entries, read_splits
from fullformer.data.hulls import HULL_KEY, add_hull_inputs, interior_faces_fn
from fullformer.fileio import read_jsonl
from fullformer.geometry.interior import InteriorParams

from inode_watch import InodeWatch

pytestmark = pytest.mark.slow  # real processes: a few seconds each on idle cores

CAR = "02958343"
N_CARS = 6
SMALL = ["n_input_points=1000", "voxel_resolution=16", "n_boundary_per_sigma=1500", "n_uniform=2000",
         "n_surface_points=3000", "n_fps=128"]
FAST = InteriorParams(resolution=64)
DASK_BIN = Path(sys.executable).parent / "dask"
VOLATILE_META = ("seconds", "cpu_seconds", "provenance")  # timings and creation time differ run to run


# ----------------------------------------------------------------------------- fixtures and helpers
@pytest.fixture(scope="module")
def cars(synth_root, tmp_path_factory) -> Path:
    """A ShapeNet-style folder with the first N_CARS synthetic cars (absolute path)."""
    root = tmp_path_factory.mktemp("cluster_cars")
    for model in sorted((synth_root / CAR).iterdir())[:N_CARS]:
        shutil.copytree(model, root / CAR / model.name)
    return root


@pytest.fixture(scope="module")
def reference(cars, tmp_path_factory) -> Path:
    """The cache a run on this machine makes (joblib, one process)."""
    out = tmp_path_factory.mktemp("cluster_reference")
    summary = run_sample_udf(cars, out, preset="cpu-small", overrides=SMALL, progress=False)
    assert summary["done"] == N_CARS
    return out


def _local_cluster(**scheduler_kwargs):
    return distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=":0",
                                    worker_dashboard_address=None, scheduler_kwargs=scheduler_kwargs)


@pytest.fixture(scope="module")
def cluster():
    """A running LocalCluster of 2 worker processes; jobs reach it by its tcp:// address. A killed worker is
    restarted by its nanny, so the next test finds 2 again."""
    with _local_cluster() as lc, distributed.Client(lc) as client:
        client.wait_for_workers(2, timeout=60)
        yield lc, client


@pytest.fixture(scope="module")
def fragile():
    """The same with no retries (allowed_failures 0): the tasks of a killed worker are lost, not rescheduled."""
    with _local_cluster(allowed_failures=0) as lc, distributed.Client(lc) as client:
        client.wait_for_workers(2, timeout=60)
        yield lc, client


def _entry_arrays(path: Path) -> dict:
    with np.load(path, allow_pickle=False) as data:
        out = {k: data[k] for k in data.files if k != "meta_json"}
        meta = json.loads(str(data["meta_json"]))
    out["meta"] = {k: v for k, v in meta.items() if k not in VOLATILE_META}
    return out


def _assert_same_entries(out: Path, reference: Path, ids=None) -> None:
    names = sorted(p.name for p in list_entries(reference)) if ids is None else [f"{i}.npz" for i in ids]
    assert sorted(p.name for p in list_entries(out)) == names
    for name in names:
        a, b = _entry_arrays(out / name), _entry_arrays(reference / name)
        assert a.keys() == b.keys(), name
        for key in a:
            if key == "meta":
                assert a[key] == b[key], name
            else:
                np.testing.assert_array_equal(a[key], b[key], err_msg=f"{name}: {key}")


def _stamps(out: Path) -> dict:
    return {p.name: (p.stat().st_ino, p.stat().st_mtime_ns) for p in list_entries(out)}


def _kill_busy_worker_later(client, out: Path, min_entries: int, result: dict, timeout_s: float = 180):
    """Thread body: once ``out`` holds ``min_entries`` entries, SIGKILL a worker that has a task running."""
    pids = client.run(os.getpid)
    deadline = time.time() + timeout_s
    while time.time() < deadline:
        n = len(list_entries(out)) if out.exists() else 0
        if n >= min_entries:
            busy = [w for w, tasks in client.processing().items() if tasks and w in pids]
            if busy:
                os.kill(pids[busy[0]], signal.SIGKILL)
                result.update(worker=busy[0], pid=pids[busy[0]], entries_at_kill=n)
                return
        time.sleep(0.01)


def _start_killer(client, out: Path, min_entries: int = 1):
    result: dict = {}
    thread = threading.Thread(target=_kill_busy_worker_later, args=(client, out, min_entries, result), daemon=True)
    thread.start()
    return thread, result


# ----------------------------------------------------------------------------- the option
def test_scheduler_values_and_usage_errors(tmp_path):
    assert parse_scheduler(None).kind == "joblib"
    assert parse_scheduler("local:3").n_workers == 3
    assert parse_scheduler("tcp://10.0.0.1:8786").address == "tcp://10.0.0.1:8786"
    for bad in ("local:0", "local:x", "host:8786", "tcp:/x"):
        with pytest.raises(ValueError, match="--scheduler"):
            parse_scheduler(bad)
    res = CliRunner().invoke(prep, ["sample-udf", "--input-dir", str(tmp_path), "--out", str(tmp_path / "o"),
                                    "--scheduler", "local:0"])
    assert res.exit_code == 2 and "--scheduler" in res.output and "N >= 1" in res.output
    # nothing listens on that port: a clear error, not a hang
    import socket

    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        port = sock.getsockname()[1]
    with pytest.raises(ClusterError, match="cannot reach the Dask scheduler"):
        with open_runner(f"tcp://127.0.0.1:{port}", connect_timeout=2):
            pass


# ----------------------------------------------------------------------------- sample-udf and faults
def test_sample_udf_on_dask_survives_a_killed_worker_and_matches_a_local_run(cars, reference, cluster, tmp_path):
    lc, client = cluster
    out = tmp_path / "cache"
    out.mkdir()
    watch = InodeWatch(out, "*.npz")
    watch.start()
    killer, killed = _start_killer(client, out)
    summary = run_sample_udf(cars, out, preset="cpu-small", overrides=SMALL, progress=False,
                             scheduler=lc.scheduler_address)
    killer.join(timeout=5)
    inodes = watch.finish()
    assert killed, "no worker was killed mid-batch"
    assert killed["entries_at_kill"] < N_CARS
    # the killed worker's tasks ran again elsewhere: nothing lost, each entry written once, as a local run
    assert summary["done"] == N_CARS and summary["failed"] == 0, summary
    assert all(len(v) == 1 for v in inodes.values()), inodes
    assert not (out / "errors.jsonl").exists()
    _assert_same_entries(out, reference)
    assert read_splits(out) == read_splits(reference)
    before = _stamps(out)
    again = run_sample_udf(cars, out, preset="cpu-small", overrides=SMALL, progress=False,
                           scheduler=lc.scheduler_address)
    assert again["skipped"] == N_CARS and again["done"] == 0
    assert _stamps(out) == before


def test_models_lost_with_their_worker_are_recorded_and_a_rerun_completes_them(cars, reference, fragile, tmp_path):
    lc, client = fragile
    out = tmp_path / "cache"
    out.mkdir()
    client.wait_for_workers(2, timeout=60)
    killer, killed = _start_killer(client, out)
    summary = run_sample_udf(cars, out, preset="cpu-small", overrides=SMALL, progress=False,
                             scheduler=lc.scheduler_address)
    killer.join(timeout=5)
    assert killed
    assert summary["failed"] >= 1 and summary["done"] + summary["failed"] == N_CARS, summary
    rows = read_jsonl(out / "errors.jsonl")
    assert len(rows) == summary["failed"]
    for row in rows:
        assert row["error"].startswith("TaskLost: ") and row["path"] in row["error"] and "re-run" in row["error"]
        assert not entry_path(out, row["model_id"]).exists()
    finished = _stamps(out)
    _assert_same_entries(out, reference, ids=sorted(Path(n).stem for n in finished))

    # the re-run, from the command line on a LocalCluster it starts itself, does only the lost models
    res = CliRunner().invoke(prep, ["sample-udf", "--shapenet-dir", str(cars), "--out", str(out),
                                    "--preset", "cpu-small", "--no-progress", "--scheduler", "local:2"]
                             + [a for item in SMALL for a in ("--set", item)])
    assert res.exit_code == 0, res.output
    assert f"{summary['failed']} done, {summary['done']} skipped, 0 failed" in res.output
    _assert_same_entries(out, reference)
    assert {k: v for k, v in _stamps(out).items() if k in finished} == finished
    assert not (out / "errors.jsonl").exists()


def _start_scheduler_and_workers(tmp_path: Path, n_workers: int = 2):
    """`dask scheduler` and `dask worker` as the command line starts them; returns (address, processes)."""
    sched_file = tmp_path / "scheduler.json"
    quiet = dict(stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    scheduler = subprocess.Popen([str(DASK_BIN), "scheduler", "--scheduler-file", str(sched_file), "--host",
                                  "127.0.0.1", "--port", "0", "--no-dashboard"], **quiet)
    deadline = time.time() + 60
    while not sched_file.exists() and time.time() < deadline:
        time.sleep(0.05)
    address = json.loads(sched_file.read_text())["address"]
    workers = subprocess.Popen([str(DASK_BIN), "worker", address, "--nworkers", str(n_workers), "--nthreads", "1",
                                "--no-dashboard"], **quiet)
    return address, [scheduler, workers]


def _stop(processes) -> None:
    for proc in processes:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()


def test_scheduler_going_away_is_a_clear_error_and_a_rerun_resumes(cars, reference, tmp_path):
    out = tmp_path / "cache"
    address, procs = _start_scheduler_and_workers(tmp_path)
    try:
        with distributed.Client(address, timeout=30) as client:
            client.wait_for_workers(2, timeout=60)
        scheduler = procs[0]

        def kill_scheduler():
            deadline = time.time() + 180
            while time.time() < deadline and not (out.exists() and len(list_entries(out)) >= 2):
                time.sleep(0.01)
            scheduler.send_signal(signal.SIGKILL)

        thread = threading.Thread(target=kill_scheduler, daemon=True)
        thread.start()
        with pytest.raises(ClusterError, match="lost the Dask scheduler") as err:
            run_sample_udf(cars, out, preset="cpu-small", overrides=SMALL, progress=False, scheduler=address)
        thread.join(timeout=5)
    finally:
        _stop(procs)
    assert address in str(err.value) and "re-run the same command to resume" in str(err.value)
    saved = _stamps(out)
    assert 2 <= len(saved) < N_CARS
    _assert_same_entries(out, reference, ids=sorted(Path(n).stem for n in saved))
    assert sorted(read_splits(out)["train"]) == sorted(Path(n).stem for n in saved)  # the finally-block merge
    again = run_sample_udf(cars, out, preset="cpu-small", overrides=SMALL, progress=False)  # here, joblib
    assert again["skipped"] == len(saved) and again["done"] == N_CARS - len(saved)
    assert {k: v for k, v in _stamps(out).items() if k in saved} == saved
    _assert_same_entries(out, reference)


def _can_unshare() -> bool:
    try:
        return subprocess.run(["unshare", "-m", "true"], capture_output=True, timeout=10).returncode == 0
    except (OSError, subprocess.TimeoutExpired):
        return False


@pytest.mark.skipif(not _can_unshare(), reason="needs `unshare -m` (a private mount namespace) to hide a folder")
def test_workers_without_the_package_or_the_inputs_are_refused_before_any_task(cars, tmp_path):
    data = tmp_path / "data"
    shutil.copytree(cars / CAR / sorted(os.listdir(cars / CAR))[0], data / CAR / "m0")
    blocker = tmp_path / "no_toolkit.py"  # a preload: this worker's Python cannot import the toolkit
    blocker.write_text(
        "import sys\n"
        "class _Hide:\n"
        "    def find_spec(self, name, path=None, target=None):\n"
        "        if name.split('.')[0] in ('fullformer', 'curation'):\n"
        "            raise ModuleNotFoundError(f'No module named {name!r}', name=name)\n"
        "sys.meta_path.insert(0, _Hide())\n")
    out = tmp_path / "cache"
    with distributed.LocalCluster(n_workers=0, processes=True, dashboard_address=":0") as lc, \
            distributed.Client(lc) as client:
        quiet = dict(stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
        worker = [str(DASK_BIN), "worker", lc.scheduler_address, "--nthreads", "1", "--no-dashboard"]
        no_package = subprocess.Popen(worker + ["--preload", str(blocker)], **quiet)
        # a worker whose machine does not have the data folder: an empty tmpfs in its own mount namespace
        no_data = subprocess.Popen(["unshare", "-m", "--propagation", "private", "sh", "-c",
                                    f"mount -t tmpfs none {data} && exec {' '.join(worker)}"], **quiet)
        try:
            client.wait_for_workers(2, timeout=60)
            with pytest.raises(ClusterError) as err:
                run_sample_udf(data, out, preset="cpu-small", overrides=SMALL, progress=False,
                               scheduler=lc.scheduler_address)
        finally:
            _stop([no_package, no_data])
    message = str(err.value)
    assert "cannot import the toolkit" in message and "No module named" in message and "pip install" in message
    assert f"cannot see {data}" in message and "shared file system" in message
    assert not list_entries(out) and not (out / "errors.jsonl").exists()  # refused before any task


# ----------------------------------------------------------------------------- filter (Blender) and hulls
def _box_model(root: Path, model_id: str, inner: bool) -> None:
    meshes = [trimesh.creation.box((2.0, 1.0, 1.0))]
    if inner:
        meshes.append(trimesh.creation.box((0.6, 0.3, 0.3)))
    path = root / CAR / model_id / "models" / "model_normalized.obj"
    path.parent.mkdir(parents=True, exist_ok=True)
    trimesh.util.concatenate(meshes).export(path)


def _blender_children_of(pid: int) -> list[int]:
    """Live Blender scoring children a worker with ``pid`` started (their job path carries its pid)."""
    found = []
    for proc in Path("/proc").iterdir():
        if not proc.name.isdigit():
            continue
        try:
            cmd = (proc / "cmdline").read_bytes().decode(errors="replace")
        except OSError:
            continue
        if "score_interior.py" in cmd and f"/{pid}-" in cmd:
            found.append(int(proc.name))
    return found


def _running(pid: int) -> bool:
    """A live process (not a zombie nobody has reaped yet)."""
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (OSError, IndexError):
        return False
    return state not in ("Z", "X")


def test_filter_with_blender_on_dask_workers_matches_a_local_run(cluster, tmp_path):
    lc, client = cluster
    root = tmp_path / "boxes"
    for i in range(4):
        _box_model(root, f"box{i}", inner=i % 2 == 0)
    run_filter(root, tmp_path / "local", backend="blender", n_points=600, interior=FAST, progress=False)
    killed: dict = {}

    def kill_a_worker_running_blender():
        pids = client.run(os.getpid)
        deadline = time.time() + 180
        while time.time() < deadline:
            for address, pid in pids.items():
                children = _blender_children_of(pid)
                if children:
                    os.kill(pid, signal.SIGKILL)
                    killed.update(worker=address, pid=pid, children=children)
                    return
            time.sleep(0.01)

    killer = threading.Thread(target=kill_a_worker_running_blender, daemon=True)
    killer.start()
    # two batches of two: one per worker, so one Blender child is running when its worker is killed
    summary = run_filter(root, tmp_path / "dask", backend="blender", n_points=600, interior=FAST, progress=False,
                         batch_size=2, scheduler=lc.scheduler_address)
    killer.join(timeout=5)
    assert killed and summary["n_scored"] == 4 and summary["n_errors"] == 0 and summary["n_lost"] == 0, summary
    rows = read_jsonl(tmp_path / "dask" / "scores.jsonl")
    assert sorted(r["id"] for r in rows) == [f"box{i}" for i in range(4)]  # one row each: nothing twice
    expected = {r["id"]: r for r in read_jsonl(tmp_path / "local" / "scores.jsonl")}
    for row in rows:
        assert row["backend"] == "blender" and row["blender_version"]
        for key in ("interior_ratio", "n_points", "n_interior", "faces"):
            assert row[key] == expected[row["id"]][key], (row["id"], key)
    assert (tmp_path / "dask" / "selected.txt").read_text() == (tmp_path / "local" / "selected.txt").read_text()
    assert not list((tmp_path / "dask" / ".work").iterdir())  # the workers' Blender scratch stays on the workers
    time.sleep(0.5)
    alive = [c for c in killed["children"] if _running(c)]
    assert not alive, "the killed worker's Blender child outlived it"


def test_filter_cli_reports_lost_models_and_a_rerun_scores_them(fragile, tmp_path):
    lc, client = fragile
    root = tmp_path / "boxes"
    for i in range(4):
        _box_model(root, f"box{i}", inner=i < 2)
    out = tmp_path / "out"
    client.wait_for_workers(2, timeout=60)
    killer, killed = _start_killer(client, tmp_path / "nothing", 0)
    summary = run_filter(root, out, backend="open3d", n_points=600, interior=FAST, progress=False,
                         batch_size=1, scheduler=lc.scheduler_address)
    killer.join(timeout=5)
    assert killed and summary["n_lost"] >= 1 and summary["n_scored"] + summary["n_lost"] == 4, summary
    assert {r["id"] for r in read_jsonl(out / "scores.jsonl")}.isdisjoint(summary["lost_ids"])
    args = ["filter", "--shapenet-dir", str(root), "--out", str(out), "--backend", "open3d", "--points", "600",
            "--resolution", "64", "--scheduler", lc.scheduler_address]
    res = CliRunner().invoke(curate, args)
    assert res.exit_code == 0, res.output
    text = res.stdout
    rerun = json.loads(text[text.index("{\n"):text.index("\n}") + 2])
    assert rerun["n_scored"] == summary["n_lost"] and rerun["n_lost"] == 0 and rerun["n_models"] == 4
    local = run_filter(root, tmp_path / "local", backend="open3d", n_points=600, interior=FAST, progress=False)
    assert local["n_selected"] == rerun["n_selected"] == 2
    by_id = {r["id"]: r["interior_ratio"] for r in read_jsonl(out / "scores.jsonl")}
    assert by_id == {r["id"]: r["interior_ratio"] for r in read_jsonl(tmp_path / "local" / "scores.jsonl")}


def test_hull_inputs_on_dask_match_the_sequential_ones(reference, cluster, tmp_path):
    lc, _ = cluster
    ids = sorted(p.stem for p in list_entries(reference))[:4]
    caches = {}
    for name in ("seq", "dask"):
        caches[name] = tmp_path / name
        caches[name].mkdir()
        for mid in ids:
            shutil.copy(entry_path(reference, mid), entry_path(caches[name], mid))
    seq = add_hull_inputs(caches["seq"], mask_fn=interior_faces_fn(FAST), progress=False)
    out = run_hulls(caches["dask"], FAST, scheduler=lc.scheduler_address, progress=False)
    assert out == seq and seq["added"] and not seq["failures"]
    for mid in ids:
        with np.load(entry_path(caches["seq"], mid)) as a, np.load(entry_path(caches["dask"], mid)) as b:
            assert (HULL_KEY in a.files) == (HULL_KEY in b.files) == (mid in seq["added"])
            if HULL_KEY in a.files:
                np.testing.assert_array_equal(a[HULL_KEY], b[HULL_KEY])
