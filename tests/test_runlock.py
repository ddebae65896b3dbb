"""One writer per output folder (fullformer.runlock): a second writer is refused naming the first, the lock
is released on exit (also by an exception) and stale after a crash (SIGKILL)."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

from fullformer.runlock import LOCK_NAME, RunLockedError, is_locked, read_holder, run_lock

REPO = Path(__file__).resolve().parents[1]
HOLD = ("import sys, time\nfrom fullformer.runlock import run_lock\n"
        "with run_lock(sys.argv[1], 'fullformer train vqudf'):\n    print('held', flush=True)\n    time.sleep(60)\n")


@pytest.fixture
def holder(tmp_path):
    """A process holding tmp_path/run's lock (started, lock taken), killed afterwards."""
    proc = subprocess.Popen([sys.executable, "-c", HOLD, str(tmp_path / "run")], cwd=REPO, stdout=subprocess.PIPE,
                            text=True, env={**os.environ, "PYTHONPATH": str(REPO)})
    assert proc.stdout.readline().strip() == "held"
    yield proc
    proc.kill()
    proc.wait()


def test_a_second_writer_is_refused_naming_the_first(holder, tmp_path):
    folder = tmp_path / "run"
    assert is_locked(folder)
    with pytest.raises(RunLockedError) as info:
        with run_lock(folder, "fullformer encode"):
            pytest.fail("entered a folder another process holds")
    message = str(info.value)
    assert str(folder) in message and f"pid {holder.pid}" in message and "fullformer train vqudf" in message
    assert isinstance(info.value, RuntimeError) and info.value.holder["pid"] == holder.pid
    assert read_holder(folder)["command"] == "fullformer train vqudf"  # the refused writer changed nothing


def test_the_lock_is_released_on_exit_and_on_an_exception(tmp_path):
    folder = tmp_path / "run"
    with run_lock(folder, "first") as info:
        assert is_locked(folder) and info["pid"] == os.getpid()
        assert json.loads((folder / LOCK_NAME).read_text())["command"] == "first"
    assert not is_locked(folder) and not (folder / LOCK_NAME).exists()
    with pytest.raises(ZeroDivisionError):
        with run_lock(folder, "second"):
            1 / 0
    assert not is_locked(folder)
    with run_lock(folder, "third"):  # and the next writer takes it
        pass


def test_a_lock_left_by_a_killed_process_is_stale(tmp_path):
    folder = tmp_path / "run"
    proc = subprocess.Popen([sys.executable, "-c", HOLD, str(folder)], cwd=REPO, stdout=subprocess.PIPE, text=True,
                            env={**os.environ, "PYTHONPATH": str(REPO)})
    assert proc.stdout.readline().strip() == "held"
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    assert (folder / LOCK_NAME).exists() and read_holder(folder)["pid"] == proc.pid  # the file stays behind
    assert not is_locked(folder)
    with run_lock(folder, "after the crash") as info:
        assert read_holder(folder) == info and info["pid"] == os.getpid()


def test_disabled_lock_and_reentry(holder, tmp_path):
    with run_lock(tmp_path / "run", "rank 1", enabled=False) as info:  # torchrun's other ranks: no lock
        assert info is None
    with run_lock(tmp_path / "own", "outer"):
        with run_lock(tmp_path / "own", "inner"):  # one job's nested calls are one writer
            assert is_locked(tmp_path / "own")
        assert is_locked(tmp_path / "own")
    assert not is_locked(tmp_path / "own")


def test_run_training_refuses_a_folder_another_run_writes(holder, tmp_path):
    from fullformer.train.loop import TrainConfig, TrainTask, run_training

    class Tiny(TrainTask):
        kind = "toy"

        def __init__(self):
            self.model = torch.nn.Linear(2, 1)

        def train_dataset(self):
            return torch.utils.data.TensorDataset(torch.randn(4, 2), torch.randn(4, 1))

        def loss(self, model, batch):
            return torch.nn.functional.mse_loss(model(batch[0]), batch[1]), {}

    t0 = time.time()
    with pytest.raises(RunLockedError, match=f"pid {holder.pid}"):
        run_training(Tiny(), TrainConfig(max_steps=2, progress=False, device="cpu"), tmp_path / "run")
    assert time.time() - t0 < 30
    assert not (tmp_path / "run" / "log.csv").exists() and not (tmp_path / "run" / "checkpoints").exists()
