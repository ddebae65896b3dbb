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
