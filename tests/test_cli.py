"""The three console scripts: `--help` lists every subcommand with a one-line description, and the
installed entry points run."""
from __future__ import annotations

import shutil
import subprocess
import sys

import pytest
from click.testing import CliRunner

from curation.cli import curate, prep
from fullformer.cli import main

EXPECTED = {
    main: ["train", "encode", "sample", "reconstruct", "evaluate", "demo"],
    curate: ["synth", "filter", "split", "publish", "verify"],
    prep: ["sample-udf"],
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


def test_train_group_registers_both_models():
    """The subcommands are registered on the group (not merely named in its docstring) and run --help."""
    train = main.commands["train"]
    for name in ("vqudf", "transformer"):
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
    from fullformer.sample import SampleConfig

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
