"""The three console scripts: `--help` lists every subcommand with a one-line description, the installed
entry points run, and a bad value is an error naming the option (or the file) and the problem. The end-to-end
runs of `train completion` and `complete` on tiny real data live in tests/test_completion.py (they need a
trained VQUDF and token pairs that fixture builds)."""
from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import trimesh
from click.testing import CliRunner

from curation.cli import curate, prep
from fullformer.cli import main

EXPECTED = {
    main: ["train", "encode", "sample", "complete", "reconstruct", "evaluate", "render", "demo"],
    curate: ["synth", "filter", "split", "publish", "verify"],
    prep: ["sample-udf", "hulls", "export"],
}


@pytest.mark.parametrize("group", list(EXPECTED), ids=lambda g: g.name)
def test_help_lists_subcommands_with_descriptions(group):
    result = CliRunner().invoke(group, ["--help"])
    assert result.exit_code == 0, result.output
    assert set(EXPECTED[group]) <= set(group.commands), sorted(group.commands)
    for name in EXPECTED[group]:
        line = next((ln for ln in result.output.splitlines() if ln.strip().startswith(name + " ")), None)
        assert line is not None, f"{name} missing from --help"
        assert len(line.split(None, 1)) == 2 and "not yet implemented" not in line, line
    for name in EXPECTED[group]:
        sub = CliRunner().invoke(group, [name, "--help"])
        assert sub.exit_code == 0, sub.output


def test_train_group_registers_every_model():
    """The subcommands are registered on the group (not merely named in its docstring) and run --help."""
    train = main.commands["train"]
    for name in ("vqudf", "transformer", "completion"):
        assert name in train.commands, f"train {name} is not registered"
        assert CliRunner().invoke(main, ["train", name, "--help"]).exit_code == 0


@pytest.mark.parametrize("script", ["fullformer", "fullformer-curate", "fullformer-prep"])
def test_console_scripts_are_installed(script):
    exe = shutil.which(script) or str(__import__("pathlib").Path(sys.executable).parent / script)
    out = subprocess.run([exe, "--help"], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert "Usage:" in out.stdout


def test_synth_command_writes_shapenet_layout(tmp_path):
    result = CliRunner().invoke(curate, ["synth", "--out", str(tmp_path), "--cars", "2", "--planes", "1",
                                         "--chairs", "1", "--seed", "3"])
    assert result.exit_code == 0, result.output
    for synset, n in (("02958343", 2), ("02691156", 1), ("03001627", 1)):
        models = sorted((tmp_path / synset).glob("*/models/model_normalized.obj"))
        assert len(models) == n
        for obj in models:
            assert len(obj.parent.parent.name) == 32
            assert (obj.parent / "model_normalized.mtl").exists() and (obj.parent / "model_normalized.json").exists()
    assert (tmp_path / "synth_labels.csv").exists()


def test_options_read_their_defaults_and_choices_from_the_library():
    """`sample`, `complete` and `evaluate` restate no library default: change the dataclass, the CLI follows."""
    from fullformer.extract import METHODS
    from fullformer.mesh import MESH_METHODS
    from fullformer.metrics.evaluate import EvaluateConfig
    from fullformer.metrics.frames import FRAMES
    from fullformer.sample_config import SampleConfig

    def params(name):
        return {p.name: p for p in main.commands[name].params}

    sample, evaluate = params("sample"), params("evaluate")
    for key in ("seed", "n_points", "temperature", "top_k", "top_p", "batch_size", "device", "extraction", "mesh",
                "mesh_resolution", "preview_engine"):
        assert sample[key].default == getattr(SampleConfig, key), key
    for key in ("seed", "n_points", "temperature", "top_k", "top_p", "device", "extraction", "mesh", "mesh_resolution",
                "preview_engine"):
        assert params("complete")[key].default == getattr(SampleConfig, key), key
    for key in ("n_points", "seeds", "split", "device", "seed"):
        assert evaluate[key].default == getattr(EvaluateConfig, key), key
    assert tuple(evaluate["frame"].type.choices) == FRAMES
    from fullformer.render_blender import DEFAULT_ENGINE, PREVIEW_ENGINES, RENDER_ENGINES

    assert tuple(sample["preview_engine"].type.choices) == PREVIEW_ENGINES
    assert tuple(params("complete")["preview_engine"].type.choices) == PREVIEW_ENGINES
    assert tuple(params("complete")["mesh"].type.choices) == MESH_METHODS
    render = params("render")
    assert tuple(render["engine"].type.choices) == RENDER_ENGINES and render["engine"].default == DEFAULT_ENGINE
    # the two lists that live in torch modules (the CLI must not import torch to start) are checked here
    assert tuple(sample["extraction"].type.choices) == METHODS and tuple(sample["mesh"].type.choices) == MESH_METHODS


def test_the_cli_starts_without_importing_torch():
    code = "import sys, fullformer.cli; print(sorted(m for m in ('torch', 'scipy') if m in sys.modules))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0 and out.stdout.strip() == "[]", (out.stdout, out.stderr)


def _car_cloud(path: Path) -> Path:
    """A box body with a small box seat inside (made here with trimesh), 3000 surface points, as a .ply."""
    from fullformer.meshio import write_ply_points

    body, seat = trimesh.creation.box(extents=(0.9, 0.4, 0.35)), trimesh.creation.box(extents=(0.15, 0.15, 0.1))
    write_ply_points(path, np.concatenate([body.sample(2500, seed=0), seat.sample(500, seed=1)]).astype(np.float32))
    return path


def _invoke(args):
    return CliRunner().invoke(main, [str(a) for a in args])


def test_render_writes_a_figure_and_names_bad_values(tmp_path):
    """A real matplotlib render of a cloud (iso + cut-away); a bad view, a missing input and a file that is
    not a mesh are errors naming the option or the file."""
    cloud = _car_cloud(tmp_path / "car.ply")
    res = _invoke(["render", "--input", cloud, "--out", tmp_path / "car.png", "--engine", "matplotlib", "--cutaway"])
    assert res.exit_code == 0, res.output
    record = json.loads(res.output[res.output.index("{"):])
    assert record["renderer"] == "matplotlib" and (tmp_path / "car.png").stat().st_size > 5000
    res = _invoke(["render", "--input", cloud, "--out", tmp_path / "x.png", "--views", "iso,bogus"])
    assert res.exit_code == 2 and "--views" in res.output and "bogus" in res.output
    res = _invoke(["render", "--input", tmp_path / "missing.ply", "--out", tmp_path / "x.png"])
    assert res.exit_code == 2 and "'--input'" in res.output and "missing.ply" in res.output
    bad = tmp_path / "broken.obj"
    bad.write_text("not a mesh\n")
    res = _invoke(["render", "--input", bad, "--out", tmp_path / "x.png", "--engine", "matplotlib"])
    assert res.exit_code == 1 and "broken.obj" in res.output and "Traceback" not in res.output
    assert not (tmp_path / "x.png").exists()


def test_complete_names_bad_values_before_any_work(tmp_path):
    """`complete`: a bad option value, a missing hull and a folder that is no run are clear errors that name
    the option or the file; nothing is written."""
    run, hull, out = tmp_path / "not_a_run", _car_cloud(tmp_path / "hull.ply"), tmp_path / "out"
    run.mkdir()
    base = ["complete", "--vqudf", run, "--completion", run, "--hull", hull, "--out", out]
    res = _invoke(base + ["--points", "-5"])
    assert res.exit_code == 1 and "--points=-5" in res.output and "out of range" in res.output
    res = _invoke(base + ["--extraction", "bogus"])
    assert res.exit_code == 2 and "'--extraction'" in res.output and "even" in res.output
    res = _invoke(["complete", "--vqudf", run, "--completion", run, "--hull", tmp_path / "no.obj", "--out", out])
    assert res.exit_code == 2 and "'--hull'" in res.output and "no.obj" in res.output
    res = _invoke(base)
    assert res.exit_code == 1 and f"{run}/checkpoints/last.pt" in res.output and "checkpoint not found" in res.output
    assert "Traceback" not in res.output and not (out / "completion.json").exists()


def test_train_completion_names_bad_values_before_any_work(tmp_path):
    """`train completion`: an unknown preset, an out-of-range override, a bad step count and a token folder
    without tokens are clear errors naming what is wrong; no run folder is started."""
    empty, out = tmp_path / "empty", tmp_path / "run"
    empty.mkdir()
    base = ["train", "completion", "--vqudf", empty, "--tokens", empty, "--out", out]
    res = _invoke(base + ["--config", "nonexistent"])
    assert res.exit_code == 1 and "'nonexistent'" in res.output and "cpu-small" in res.output
    res = _invoke(base + ["--config", "cpu-small", "--set", "model.n_layer=0"])
    assert res.exit_code == 1 and "model.n_layer=0 is out of range" in res.output
    res = _invoke(base + ["--config", "cpu-small", "--max-steps", "0"])
    assert res.exit_code == 2 and "'--max-steps'" in res.output
    res = _invoke(base + ["--config", "cpu-small"])
    assert res.exit_code == 1 and f"{empty}/train.npz" in res.output and "fullformer encode" in res.output
    assert "Traceback" not in res.output and not (out / "checkpoints").exists()
