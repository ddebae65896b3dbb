"""Configs are data: dataclasses filled from YAML files, with presets shipped in ``fullformer/configs/``.

``load_config(VQUDFConfig, "cpu-small", overrides=["train.lr=1e-4"])`` reads
``fullformer/configs/<cls.preset_dir>/cpu-small.yaml`` (or any YAML path), checks every key against the
dataclass (an unknown key is an error that names the file, the key and close matches), applies dotted
``key=value`` overrides, and returns the dataclass. ``config_to_dict`` gives the plain dict stored in
checkpoints and outputs.

Range checks live in each dataclass's ``__post_init__`` (helpers: :mod:`fullformer.models.ranges`), so a
bad value from a YAML file, a dict or a ``--set`` override is refused here, before any work starts or any
folder is made; the :class:`ConfigError` names the origin, the dotted key, the value and the allowed range.
A float key never takes NaN or infinity (``train.lr=inf`` would pass ``> 0`` and turn the weights to NaN).

A preset may start from another one with ``extends: <preset name>`` (same folder): the named preset is
loaded first and this file's keys are merged over it, so a variant states only what differs.

Preset names use hyphens (``cpu-small``); the old underscore spelling is accepted with a warning.
"""
from __future__ import annotations

import dataclasses
import difflib
import logging
import math
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional

import yaml

from .models.ranges import RangeError, check

logger = logging.getLogger(__name__)

PRESET_ROOT = Path(__file__).resolve().parent / "configs"
AMP_MODES = ("auto", "off", "bf16", "fp16")
LR_SCHEDULES = ("constant", "cosine")


@dataclass
class TrainConfig:
    """The ``train:`` section shared by every model config (nest it as ``train: TrainConfig``).

    Used by :func:`fullformer.train.loop.run_training`; it lives here (not in ``train/``) so that the model
    configs can nest it without ``models/`` importing the trainer.
    """

    lr: float = 1e-4
    lr_schedule: str = "constant"     # constant | cosine: lr decays from lr to lr * lr_final over max_steps
    lr_final: float = 0.1             # cosine: the last step's lr as a fraction of lr
    betas: list[float] = field(default_factory=lambda: [0.9, 0.999])
    weight_decay: float = 0.0
    batch_size: int = 4
    grad_clip: float = 1.0            # max global grad norm; 0 disables clipping
    max_steps: int = 1000             # optimizer steps (the CLI's --max-steps overrides)
    max_minutes: Optional[float] = None  # wall-clock budget; a checkpoint is written when it runs out
    val_every: int = 200              # steps between validations (0: only at the end)
    val_max_batches: int = 0          # 0: the whole val split
    checkpoint_every: int = 200       # steps between writes of checkpoints/last.pt (and at the end)
    keep_checkpoint_every: int = 0    # also keep checkpoints/step-N.pt every N steps (0: never)
    log_every: int = 10               # steps per log.csv row (metrics averaged over those steps)
    seed: int = 0
    num_workers: int = 0
    amp: str = "auto"                 # auto | off | bf16 | fp16 (CUDA only; CPU always runs fp32)
    device: str = "auto"              # auto | cpu | cuda | cuda:N
    progress: bool = True             # tqdm progress bar

    def __post_init__(self):
        for key in ("lr", "lr_final", "weight_decay", "grad_clip", "max_minutes"):  # NaN / inf pass the bounds below
            value = getattr(self, key)
            if isinstance(value, float) and not math.isfinite(value):
                raise RangeError(key, value, "a finite number")
        check("lr", self.lr, gt=0.0, allowed="a finite number > 0")
        check("lr_schedule", self.lr_schedule, choices=LR_SCHEDULES)
        check("lr_final", self.lr_final, ge=0.0, le=1.0)
        if len(self.betas) != 2:
            raise RangeError("betas", self.betas, "two numbers in [0, 1)")
        for i, b in enumerate(self.betas):
            check(f"betas[{i}]", b, ge=0.0, lt=1.0)
        check("weight_decay", self.weight_decay, ge=0.0)
        check("batch_size", self.batch_size, ge=1, allowed="an integer >= 1")
        check("grad_clip", self.grad_clip, ge=0.0, allowed=">= 0 (0 disables clipping)")
        check("max_steps", self.max_steps, ge=1, allowed="an integer >= 1")
        check("max_minutes", self.max_minutes, gt=0.0, allowed="> 0 minutes, or null for no limit")
        for key in ("val_every", "val_max_batches", "checkpoint_every", "keep_checkpoint_every", "num_workers"):
            check(key, getattr(self, key), ge=0, allowed="an integer >= 0")
        check("log_every", self.log_every, ge=1, allowed="an integer >= 1")
        check("seed", self.seed, ge=0, lt=2**63, allowed="an integer in [0, 2^63)")
        check("amp", self.amp, choices=AMP_MODES)
        if not (self.device in ("auto", "cpu", "cuda") or (self.device.startswith("cuda:")
                                                             and self.device[5:].isdigit())):
            raise RangeError("device", self.device, "auto, cpu, cuda or cuda:N")

    def check_device(self, prefix: str = "train.") -> None:
        """Raise :class:`ConfigError` when the device asks for a GPU this machine lacks.

        Not part of ``__post_init__``: a config saved on a GPU machine (``device: cuda``) must still load
        on a CPU machine (to inspect or sample from the run); training on it must not."""
        if self.device.startswith("cuda"):
            import torch

            if not torch.cuda.is_available():
                raise ConfigError(f"{prefix}device={self.device!r}: CUDA is not available on this machine "
                                  "(allowed here: auto, cpu)")
            index = int(self.device[5:]) if ":" in self.device else 0
            if index >= torch.cuda.device_count():
                raise ConfigError(f"{prefix}device={self.device!r}: only {torch.cuda.device_count()} GPU(s) "
                                  f"(allowed: cuda:0 .. cuda:{torch.cuda.device_count() - 1})")


def check_run_budget(max_steps=None, max_minutes=None) -> None:
    """Range-check the CLI's --max-steps / --max-minutes (they override train.max_steps / max_minutes)."""
    try:
        check("--max-steps", max_steps, ge=1, allowed="an integer >= 1")
        check("--max-minutes", max_minutes, gt=0.0, allowed="> 0 minutes")
        if isinstance(max_minutes, float) and not math.isfinite(max_minutes):
            raise RangeError("--max-minutes", max_minutes, "a finite number of minutes > 0 (omit it for no limit)")
    except RangeError as exc:
        raise ConfigError(str(exc)) from None


class ConfigError(ValueError):
    """A config file or override is wrong; the message names the source and the key."""


def preset_path(preset_dir: str, name: str) -> Path:
    return PRESET_ROOT / preset_dir / f"{name}.yaml"


def find_preset(preset_dir: str, name: str) -> Path:
    """The YAML of preset ``name``; the other spelling (``cpu_small`` for ``cpu-small``) is accepted with a
    warning, for old command lines. Raises :class:`ConfigError` listing the available presets."""
    path = preset_path(preset_dir, name)
    if path.exists():
        return path
    alias = name.replace("_", "-")
    if alias != name and preset_path(preset_dir, alias).exists():
        logger.warning("preset name %r is deprecated; use %r (preset names use hyphens)", name, alias)
        return preset_path(preset_dir, alias)
    raise ConfigError(f"unknown preset {name!r} in {preset_dir}/ (available: {', '.join(list_presets(preset_dir))})")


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
            try:
                path = find_preset(cls.preset_dir, str(source))
            except ConfigError as exc:
                raise ConfigError(f"{exc} for {cls.__name__}") from None
        data = _read_yaml(path, getattr(cls, "preset_dir", None))
        origin = str(path)
    data = _deep_copy(data)
    overrides = _normalize_overrides(overrides)
    for key, value in overrides:
        _set_dotted(data, key, value)
    if overrides:
        origin += " with overrides " + ", ".join(f"{k}={v!r}" for k, v in overrides)
    return _build(cls, data, origin, prefix="")


def _read_yaml(path: Path, preset_dir: str | None, seen: tuple = ()) -> dict:
    """A YAML mapping, with ``extends: <preset>`` resolved (the base first, this file's keys merged over)."""
    if not path.is_file():
        raise ConfigError(f"{path}: config file not found")
    try:
        data = yaml.safe_load(path.read_text()) or {}
    except yaml.YAMLError as exc:
        raise ConfigError(f"{path}: not valid YAML ({exc})") from exc
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: expected a mapping at the top level")
    base_name = data.pop("extends", None)
    if base_name is None:
        return data
    if preset_dir is None:
        raise ConfigError(f"{path}: 'extends' needs a config class with a preset folder")
    base_path = find_preset(preset_dir, str(base_name))
    if base_path.resolve() in seen or base_path.resolve() == path.resolve():
        raise ConfigError(f"{path}: 'extends: {base_name}' forms a cycle")
    base = _read_yaml(base_path, preset_dir, seen + (path.resolve(),))
    return _merge(base, data)


def _merge(base: dict, over: dict) -> dict:
    out = _deep_copy(base)
    for k, v in over.items():
        out[k] = _merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else _deep_copy(v)
    return out


def config_to_dict(cfg) -> dict:
    """A config dataclass as a plain dict (a dict passes through unchanged)."""
    return dataclasses.asdict(cfg) if dataclasses.is_dataclass(cfg) else dict(cfg)


def save_config(cfg, path) -> None:
    """Write a config (dataclass or plain dict) as YAML, atomically."""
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
    try:
        return cls(**kwargs)
    except RangeError as exc:  # __post_init__ range checks: add the section and where the value came from
        raise ConfigError(f"{origin}: {exc.with_prefix(prefix)}") from None
    except (ValueError, TypeError) as exc:
        raise ConfigError(f"{origin}: {prefix.rstrip('.') or cls.__name__}: {exc}") from None


def _coerce(value, hint, origin, key):
    origin_type = typing.get_origin(hint)
    takes_float = hint is float or (origin_type is typing.Union and float in typing.get_args(hint))
    if takes_float and isinstance(value, (float, str)) and not isinstance(value, bool):
        try:
            number = float(value)
        except ValueError:
            number = None
        if number is not None and not math.isfinite(number):  # inf / nan pass "> 0" checks, then wreck step 1
            raise ConfigError(f"{origin}: config key {key!r} must be a finite number, got {value!r}")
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


def settings_changes(before: dict, now: dict, ignore=()) -> list[str]:
    """The one "did the settings change?" diff: ``["key: old -> new", ...]`` over dotted keys of two nested
    settings dicts, sorted, skipping keys in ``ignore`` (dotted names, or top-level names covering a section).
    Used to refuse resuming a job (training run, demo, filter, sampling) with other settings."""
    a, b = _flatten_dotted(before or {}), _flatten_dotted(now or {})
    ignored = set(ignore)

    def skip(key: str) -> bool:
        parts = key.split(".")
        return any(".".join(parts[:i]) in ignored for i in range(1, len(parts) + 1))

    return [f"{k}: {a.get(k)!r} -> {b.get(k)!r}" for k in sorted(set(a) | set(b))
            if not skip(k) and a.get(k) != b.get(k)]


def _flatten_dotted(d: dict, prefix: str = "") -> dict:
    out = {}
    for k, v in d.items():
        if isinstance(v, dict):
            out.update(_flatten_dotted(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out
