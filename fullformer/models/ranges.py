"""Range checks for config dataclasses (pure Python: ``models/`` and :mod:`fullformer.config` both use it).

A dataclass's ``__post_init__`` calls :func:`check` on its own fields; the error carries the field's local
name, and :func:`fullformer.config.load_config` adds the section prefix and the config's origin, so the
user reads e.g. ``cpu-small.yaml + --set: train.batch_size=0 is out of range (allowed: an integer >= 1)``.
Lives here (not in ``config.py``) because ``models/`` may import only torch, ``frame`` and its own files.
"""
from __future__ import annotations


class RangeError(ValueError):
    """A config value outside its allowed range: ``key`` (local field name), ``value``, ``allowed`` (words)."""

    def __init__(self, key: str, value, allowed: str):
        self.key, self.value, self.allowed = key, value, allowed
        super().__init__(f"{key}={value!r} is out of range (allowed: {allowed})")

    def with_prefix(self, prefix: str) -> "RangeError":
        return RangeError(f"{prefix}{self.key}", self.value, self.allowed)


def check(key: str, value, *, ge=None, gt=None, le=None, lt=None, choices=None, allowed: str | None = None):
    """Raise :class:`RangeError` unless ``value`` satisfies every bound given (``None`` values are skipped:
    optional fields mean "not set"). ``allowed`` overrides the generated wording."""
    if value is None:
        return
    if choices is not None:
        if value not in choices:
            raise RangeError(key, value, allowed or f"one of {', '.join(map(str, choices))}")
        return
    words = []
    ok = True
    for bound, op, text in ((ge, lambda a, b: a >= b, ">="), (gt, lambda a, b: a > b, ">"),
                            (le, lambda a, b: a <= b, "<="), (lt, lambda a, b: a < b, "<")):
        if bound is not None:
            words.append(f"{text} {bound}")
            if not (isinstance(value, (int, float)) and not isinstance(value, bool) and op(value, bound)):
                ok = False
    if not ok:
        raise RangeError(key, value, allowed or " and ".join(words))


def check_each(key: str, values, **bounds):
    """:func:`check` on every item of a list field (the key names the index)."""
    if values is None:
        return
    for i, v in enumerate(values):
        check(f"{key}[{i}]", v, **bounds)
