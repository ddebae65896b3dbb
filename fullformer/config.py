"""Configs are data: dataclasses filled from YAML files, with presets shipped in ``fullformer/configs/``.

``load_config(VQUDFConfig, "cpu-small", overrides=["train.lr=1e-4"])`` reads
``fullformer/configs/<cls.preset_dir>/cpu-small.yaml`` (or any YAML path), checks every key against the
dataclass (an unknown key is an error that names the file, the key and close matches), applies dotted
``key=value`` overrides, and returns the dataclass. ``config_to_dict`` gives the plain dict stored in
checkpoints and outputs.
"""
from __future__ import annotations

import dataclasses
import difflib
import typing
from pathlib import Path

import yaml

PRESET_ROOT = Path(__file__).resolve().parent / "configs"


class ConfigError(ValueError):
    """A config file or override is wrong; the message names the source and the key."""


def preset_path(preset_dir: str, name: str) -> Path:
    return PRESET_ROOT / preset_dir / f"{name}.yaml"


def list_presets(preset_dir: str) -> list[str]:
    return sorted(p.stem for p in (PRESET_ROOT / preset_dir).glob("*.yaml"))


def load_config(cls, source=None, overrides=None):
    """Build a ``cls`` dataclass from a preset name, a YAML path, a dict, or None (the dataclass defaults).

    overrides: a dict (nested or dotted keys) or a list of ``"a.b=value"`` strings (values parsed as YAML).
    """
    data: dict = {}
    origin = "defaults"
    if isinstance(source, dict):
        data, origin = source, "dict"
    elif source is not None:
        path = Path(source)
        if not path.suffix and getattr(cls, "preset_dir", None):
            candidate = preset_path(cls.preset_dir, str(source))
            if not candidate.exists():
                raise ConfigError(f"unknown preset {source!r} for {cls.__name__} "
                                  f"(available: {', '.join(list_presets(cls.preset_dir))})")
            path = candidate
        if not path.is_file():
            raise ConfigError(f"{path}: config file not found")
        try:
            data = yaml.safe_load(path.read_text()) or {}
        except yaml.YAMLError as exc:
            raise ConfigError(f"{path}: not valid YAML ({exc})") from exc
        if not isinstance(data, dict):
            raise ConfigError(f"{path}: expected a mapping at the top level")
        origin = str(path)
    data = _deep_copy(data)
    for key, value in _normalize_overrides(overrides):
        _set_dotted(data, key, value)
    return _build(cls, data, origin, prefix="")


def config_to_dict(cfg) -> dict:
    return dataclasses.asdict(cfg)


def save_config(cfg, path) -> None:
    from .fileio import write_text_atomic

    write_text_atomic(path, yaml.safe_dump(config_to_dict(cfg), sort_keys=False))


def _build(cls, data: dict, origin: str, prefix: str):
    if not isinstance(data, dict):
        raise ConfigError(f"{origin}: {prefix.rstrip('.') or 'config'} must be a mapping, got {data!r}")
    fields = {f.name: f for f in dataclasses.fields(cls)}
    hints = typing.get_type_hints(cls)
    unknown = [k for k in data if k not in fields]
    if unknown:
        key = unknown[0]
        close = difflib.get_close_matches(key, list(fields), n=3)
        hint = f"; did you mean {', '.join(close)}?" if close else f"; known keys: {', '.join(fields)}"
        raise ConfigError(f"{origin}: unknown config key '{prefix}{key}'{hint}")
    kwargs = {}
    for name, value in data.items():
        hint = hints[name]
        if dataclasses.is_dataclass(hint):
            kwargs[name] = _build(hint, value, origin, prefix=f"{prefix}{name}.")
        else:
            kwargs[name] = _coerce(value, hint, origin, f"{prefix}{name}")
    return cls(**kwargs)


def _coerce(value, hint, origin, key):
    origin_type = typing.get_origin(hint)
    try:
        if hint is float and isinstance(value, (int, float, str)) and not isinstance(value, bool):
            return float(value)
        if hint is int and isinstance(value, (int, float)) and not isinstance(value, bool) and float(value).is_integer():
            return int(value)
        if hint is bool and isinstance(value, bool):
            return value
        if hint is str and isinstance(value, str):
            return value
        if origin_type in (list, tuple) and isinstance(value, (list, tuple)):
            (item,) = typing.get_args(hint)[:1] or (None,)
            items = [_coerce(v, item, origin, key) if item else v for v in value]
            return tuple(items) if origin_type is tuple else items
        if origin_type is typing.Union:  # Optional[...]
            if value is None:
                return None
            for arg in typing.get_args(hint):
                if arg is type(None):
                    continue
                try:
                    return _coerce(value, arg, origin, key)
                except ConfigError:
                    pass
        if hint is typing.Any:
            return value
    except (TypeError, ValueError):
        pass
    raise ConfigError(f"{origin}: config key {key!r} expects {getattr(hint, '__name__', hint)}, got {value!r}")


def _normalize_overrides(overrides):
    if not overrides:
        return []
    if isinstance(overrides, dict):
        flat = []
        for k, v in overrides.items():
            flat.append((k, v))
        return flat
    out = []
    for item in overrides:
        if "=" not in item:
            raise ConfigError(f"override {item!r} must look like key=value")
        key, raw = item.split("=", 1)
        out.append((key.strip(), yaml.safe_load(raw)))
    return out


def _set_dotted(data: dict, key: str, value) -> None:
    parts = key.split(".")
    node = data
    for p in parts[:-1]:
        node = node.setdefault(p, {})
        if not isinstance(node, dict):
            raise ConfigError(f"override {key!r}: {p!r} is not a section")
    node[parts[-1]] = value


def _deep_copy(d):
    if isinstance(d, dict):
        return {k: _deep_copy(v) for k, v in d.items()}
    if isinstance(d, list):
        return [_deep_copy(v) for v in d]
    return d
