"""Configs as data: presets, YAML files, overrides, and clear errors for unknown keys."""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import ClassVar

import pytest

from fullformer.config import ConfigError, config_to_dict, load_config, save_config


@dataclass
class _Train:
    lr: float = 1e-4
    steps: int = 10


@dataclass
class _Cfg:
    preset_dir: ClassVar[str] = "does-not-exist"
    name: str = "x"
    sizes: tuple[int, ...] = (1, 2)
    train: _Train = field(default_factory=_Train)


def test_yaml_file_overrides_and_round_trip(tmp_path):
    path = tmp_path / "c.yaml"
    path.write_text("name: y\ntrain:\n  lr: 0.001\n")
    cfg = load_config(_Cfg, path, overrides=["train.steps=5", "sizes=[3, 4]"])
    assert cfg.name == "y" and cfg.train.lr == 1e-3 and cfg.train.steps == 5 and cfg.sizes == (3, 4)
    save_config(cfg, tmp_path / "saved.yaml")
    assert config_to_dict(load_config(_Cfg, tmp_path / "saved.yaml")) == config_to_dict(cfg)


def test_unknown_key_names_file_key_and_suggestion(tmp_path):
    path = tmp_path / "c.yaml"
    path.write_text("train:\n  lrr: 0.1\n")
    with pytest.raises(ConfigError) as info:
        load_config(_Cfg, path)
    msg = str(info.value)
    assert str(path) in msg and "train.lrr" in msg and "lr" in msg


def test_wrong_type_and_missing_preset(tmp_path):
    with pytest.raises(ConfigError, match="expects int"):
        load_config(_Cfg, {"train": {"steps": "many"}})
    with pytest.raises(ConfigError, match="unknown preset"):
        load_config(_Cfg, "nope")
    with pytest.raises(ConfigError, match="key=value"):
        load_config(_Cfg, None, overrides=["train.lr"])


# --- range checks: one place (the dataclasses), before any work or folder ------------------------------------

@pytest.mark.parametrize("override, key, allowed", [
    ("train.batch_size=0", "train.batch_size=0", ">= 1"),
    ("model.quantizer.codebook_size=0", "model.quantizer.codebook_size=0", ">= 1"),
    ("data.n_points=0", "data.n_points=0", ">= 1"),
    ("train.lr=-1", "train.lr=-1.0", "> 0"),
    ("train.max_steps=-5", "train.max_steps=-5", ">= 1"),
    ("train.seed=-1", "train.seed=-1", "[0, 2^63)"),
    ("train.amp=fp8", "train.amp='fp8'", "auto, off, bf16, fp16"),
    ("model.grid_size=1", "model.grid_size=1", ">= 2"),
    ("model.encoder.scales=[0, 9]", "model.encoder.scales[1]=9", "one of 0, 1, 2, 3, 4, 5, 6"),
    ("loss.kind=l3", "loss.kind='l3'", "l2, l1"),
    ("train.betas=[0.9, 1.5]", "train.betas[1]=1.5", "< 1.0"),
])
def test_vqudf_values_out_of_range_name_key_value_and_range(override, key, allowed):
    from fullformer.runs import VQUDFConfig

    with pytest.raises(ConfigError) as info:
        load_config(VQUDFConfig, "cpu-small", overrides=[override])
    msg = str(info.value)
    assert key in msg and allowed in msg and "cpu-small.yaml" in msg, msg


def test_gpt_values_out_of_range_and_cross_field_checks():
    from fullformer.runs import GPTConfig

    for override, needle in [("model.n_head=3", "model.n_embd=128"), ("model.keep=0", "model.keep=0.0"),
                             ("model.grid_size=4", None), ("model.dropout=1.0", "model.dropout=1.0")]:
        if needle is None:  # a consistent value is accepted
            assert load_config(GPTConfig, "cpu-small", overrides=[override]).model.grid_size == 4
            continue
        with pytest.raises(ConfigError, match=needle.replace(".", r"\.")):
            load_config(GPTConfig, "cpu-small", overrides=[override])
    with pytest.raises(ConfigError, match=r"model\.block_size=64 .*>= K\^3 \+ 1 = 65"):
        load_config(GPTConfig, "cpu-small", overrides=["model.grid_size=4", "model.block_size=64"])


def test_every_shipped_preset_passes_its_own_range_checks():
    from fullformer.config import list_presets
    from fullformer.data.preprocess import PrepConfig
    from fullformer.runs import GPTConfig, VQUDFConfig

    for cls in (VQUDFConfig, GPTConfig, PrepConfig):
        names = list_presets(cls.preset_dir)
        assert names, cls
        for name in names:
            load_config(cls, name)


def test_device_cuda_without_a_gpu_is_refused_but_a_saved_config_still_loads():
    import torch

    from fullformer.runs import VQUDFConfig

    cfg = load_config(VQUDFConfig, "cpu-small", overrides=["train.device=cuda"])  # loading is fine anywhere
    if torch.cuda.is_available():
        cfg.train.check_device()
        with pytest.raises(ConfigError, match="GPU"):
            load_config(VQUDFConfig, "cpu-small", overrides=[f"train.device=cuda:{torch.cuda.device_count()}"]
                        ).train.check_device()
    else:
        with pytest.raises(ConfigError, match=r"train\.device='cuda'.*CUDA is not available"):
            cfg.train.check_device()
    with pytest.raises(ConfigError, match=r"train\.device='tpu'"):
        load_config(VQUDFConfig, "cpu-small", overrides=["train.device=tpu"])


def test_cli_bad_values_give_a_message_no_traceback_and_no_run_folder(tmp_path):
    """CLI level: `fullformer train vqudf|transformer --set ...` with a bad value exits 1 with one line naming
    the key, before the cache / token set is even read and before any folder is made."""
    import torch
    from click.testing import CliRunner

    from fullformer.cli import main

    (tmp_path / "tokens").mkdir()
    cases = [("vqudf", "train.batch_size=0", "train.batch_size=0"),
             ("vqudf", "model.quantizer.codebook_size=0", "model.quantizer.codebook_size=0"),
             ("vqudf", "data.n_points=0", "data.n_points=0"), ("vqudf", "train.lr=-1", "train.lr=-1.0"),
             ("vqudf", "train.seed=-1", "train.seed=-1"), ("transformer", "train.max_steps=-5", "train.max_steps"),
             ("transformer", "model.n_layer=0", "model.n_layer=0")]
    if not torch.cuda.is_available():
        cases += [("vqudf", "train.device=cuda", "CUDA is not available"),
                  ("transformer", "train.device=cuda", "CUDA is not available")]
    for command, override, needle in cases:
        out = tmp_path / f"run-{command}"
        data = ["--cache", str(tmp_path / "cache")] if command == "vqudf" else ["--tokens", str(tmp_path / "tokens")]
        res = CliRunner().invoke(main, ["train", command, *data, "--config", "cpu-small", "--out", str(out),
                                        "--set", override])
        assert res.exit_code == 1, (override, res.output)
        assert needle in res.output and "Traceback" not in res.output, (override, res.output)
        assert not isinstance(res.exception, Exception) or isinstance(res.exception, SystemExit)
        assert not out.exists(), override


def test_extends_merges_over_the_base_and_rejects_cycles(tmp_path, monkeypatch):
    import fullformer.config as config

    (tmp_path / "x").mkdir()
    (tmp_path / "x" / "base.yaml").write_text("name: base\ntrain:\n  lr: 0.5\n  steps: 3\n")
    (tmp_path / "x" / "child.yaml").write_text("extends: base\ntrain:\n  steps: 7\n")
    (tmp_path / "x" / "loop-a.yaml").write_text("extends: loop-b\n")
    (tmp_path / "x" / "loop-b.yaml").write_text("extends: loop-a\n")
    monkeypatch.setattr(config, "PRESET_ROOT", tmp_path)

    @dataclass
    class _X(_Cfg):
        preset_dir: ClassVar[str] = "x"

    cfg = load_config(_X, "child")
    assert (cfg.name, cfg.train.lr, cfg.train.steps) == ("base", 0.5, 7)
    with pytest.raises(ConfigError, match="cycle"):
        load_config(_X, "loop-a")


def test_underscore_preset_spelling_is_accepted_with_a_warning(caplog):
    from fullformer.data.preprocess import load_prep_config

    with caplog.at_level("WARNING", logger="fullformer.config"):
        old = load_prep_config("cpu_small")
    assert old == load_prep_config("cpu-small") and old.name == "cpu-small"
    assert any("deprecated" in r.message and "cpu-small" in r.message for r in caplog.records)
    with pytest.raises(ConfigError, match="available: .*cpu-small"):
        load_prep_config("cpu_smal")
    assert load_prep_config("full_cars").name == "full-cars"  # the old name of the paper's preprocessing


def test_every_preset_name_uses_hyphens():
    from fullformer.config import PRESET_ROOT, list_presets

    for group in sorted(p.name for p in PRESET_ROOT.iterdir() if p.is_dir()):
        for name in list_presets(group):
            assert "_" not in name, f"{group}/{name}.yaml: preset names use hyphens"
