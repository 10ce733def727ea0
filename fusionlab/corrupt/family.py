"""Corruption families: a seeded ``Sample -> Sample`` function, its parameter checks and a
three-level severity ladder read from ``conf/corruption/<family>.yaml``.

A family function is marked with :func:`family`, which says which sensors it touches and how
each parameter is checked, so a config is refused (one line naming the key) before any work.
The config names the function by its dotted path, so nothing outside ``corrupt/`` and the YAML
knows a family::

    effects:
      fog:
        fn: fusionlab.corrupt.weather.fog
        ladder: {alpha: [0.02, 0.03, 0.06]}     # one value per severity 1, 2, 3
        params: {noise_floor: 0.05}             # the same at every severity
"""

from __future__ import annotations

import importlib
import inspect
import math
import numbers
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from ..data.sample import Sample

SEVERITIES = (1, 2, 3)
SENSORS = ("lidar", "camera", "calibration")
EFFECT_KEYS = {"fn", "ladder", "params"}
Check = Callable[[Any], "str | None"]  # a value -> an error message, or None when fine


@dataclass(frozen=True)
class FamilyInfo:
    """What :func:`family` attaches to a function: the sensors it changes, the per-parameter
    checks, an optional check across parameters, and whether it needs the previous keyframe."""

    sensors: frozenset[str]
    checks: dict[str, Check]
    check_all: Callable[[dict], str | None] | None = None
    needs_previous: bool = False


def family(sensors: tuple[str, ...], check_all=None, needs_previous: bool = False, **checks: Check):
    """Mark ``fn(sample, **params) -> Sample`` as a corruption family (see the module docstring)."""
    bad = set(sensors) - set(SENSORS)
    if bad:
        raise ValueError(f"unknown sensors {sorted(bad)} (known: {SENSORS})")

    def mark(fn):
        fn.family = FamilyInfo(frozenset(sensors), dict(checks), check_all, needs_previous)
        return fn

    return mark


# --- parameter checks: a value -> an error message or None -------------------------------------


def _real(v) -> bool:
    return isinstance(v, numbers.Real) and not isinstance(v, bool) and math.isfinite(v)


def positive(v):
    return None if _real(v) and v > 0 else f"must be a finite number > 0, got {v!r}"


def nonnegative(v):
    return None if _real(v) and v >= 0 else f"must be a finite number >= 0, got {v!r}"


def probability(v):
    return None if _real(v) and 0 <= v <= 1 else f"must be a probability in [0, 1], got {v!r}"


def fraction(v):
    return None if _real(v) and 0 < v <= 1 else f"must be a fraction in (0, 1], got {v!r}"


def degrees_half_fov(v):
    return None if _real(v) and 0 < v <= 180 else f"must be a half-angle in (0, 180] degrees, got {v!r}"


# --- a family as configured ----------------------------------------------------------------------


@dataclass(frozen=True)
class Effect:
    """One configured family at one severity: ``effect(sample, previous)`` applies it."""

    name: str
    fn: Callable
    params: tuple[tuple[str, Any], ...]

    @property
    def info(self) -> FamilyInfo:
        return self.fn.family

    def __call__(self, sample: Sample, previous: Sample | None = None) -> Sample:
        kwargs = dict(self.params)
        if self.info.needs_previous:
            kwargs["previous"] = previous
        return self.fn(sample, **kwargs)

    def describe(self) -> dict:
        return {"fn": f"{self.fn.__module__}.{self.fn.__qualname__}", "params": dict(self.params)}


def _import(path: str, where: str) -> Callable:
    module, _, attr = str(path).rpartition(".")
    try:
        fn = getattr(importlib.import_module(module), attr)
    except (ImportError, AttributeError, ValueError):
        raise ValueError(f"{where}: cannot import {path!r} (a dotted path such as "
                         f"fusionlab.corrupt.weather.fog)") from None
    if not isinstance(getattr(fn, "family", None), FamilyInfo):
        raise ValueError(f"{where}: {path!r} is not a corruption family (mark it with "
                         f"fusionlab.corrupt.family.family)")
    return fn


def check_severity(value, where: str) -> int:
    if isinstance(value, bool) or value not in SEVERITIES:
        raise ValueError(f"{where}: must be 1, 2 or 3, got {value!r}")
    return int(value)


def build_effect(name: str, node: dict, severity: int, where: str) -> Effect:
    """Check one ``effects.<name>`` node (every severity of its ladder) and return its Effect."""
    unknown = sorted(set(node) - EFFECT_KEYS)
    if unknown:
        raise ValueError(f"{where}: unknown key(s) {', '.join(f'{where}.{u}' for u in unknown)} "
                         f"(allowed: {sorted(EFFECT_KEYS)})")
    if "fn" not in node:
        raise ValueError(f"{where}.fn is required (the family's function, a dotted path)")
    fn = _import(node["fn"], f"{where}.fn")
    info: FamilyInfo = fn.family
    ladder, params = dict(node.get("ladder") or {}), dict(node.get("params") or {})
    accepted = [p for p in inspect.signature(fn).parameters if p not in ("sample", "previous")]
    for key, sec in (("ladder", ladder), ("params", params)):
        for p in sec:
            if p not in accepted:
                raise ValueError(f"{where}.{key}.{p}: not a parameter of {node['fn']} "
                                 f"(parameters: {accepted})")
    required = [p for p, par in inspect.signature(fn).parameters.items()
                if p in accepted and par.default is inspect.Parameter.empty]
    missing = [p for p in required if p not in ladder and p not in params]
    if missing:
        raise ValueError(f"{where}.ladder.{missing[0]} is required: {node['fn']} has no default for "
                         f"{', '.join(missing)} (give one value per severity, or one in {where}.params)")
    for p, steps in ladder.items():
        if not isinstance(steps, (list, tuple)) or len(steps) != len(SEVERITIES):
            raise ValueError(f"{where}.ladder.{p}: expected one value per severity 1, 2, 3, got {steps!r}")
        if p in params:
            raise ValueError(f"{where}.params.{p}: also in {where}.ladder; give it in one place")
    chosen = {}
    for s in SEVERITIES:
        values = {**params, **{p: steps[s - 1] for p, steps in ladder.items()}}
        for p, v in values.items():
            msg = info.checks[p](v) if p in info.checks else None
            if msg:
                at = f"{where}.ladder.{p}[{s - 1}]" if p in ladder else f"{where}.params.{p}"
                raise ValueError(f"{at}: {msg}")
        if info.check_all is not None and (msg := info.check_all(values)):
            raise ValueError(f"{where} (severity {s}): {msg}")
        if s == severity:
            chosen = values
    return Effect(name, fn, tuple(sorted(chosen.items())))
