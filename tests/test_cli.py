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
