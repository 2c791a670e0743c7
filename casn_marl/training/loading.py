"""Reading trainer files: TOML tables into a learner's validated configuration.

:func:`load_config` reads a file (a shipped one by its ``trainers/...`` name from any
directory) and applies dotted ``--set`` overrides (:func:`parse_overrides`);
:func:`config_from_dict` builds the learner's dataclass (:data:`LEARNERS`) from nested
tables, refusing unknown keys, and validates it. Errors name the file and the dotted
field (``trainers/ppo.toml: optim.lr: ...``).
"""

from __future__ import annotations

import dataclasses
import importlib
import tomllib
from collections.abc import Iterator, Mapping
from dataclasses import fields
from pathlib import Path
from typing import get_type_hints

from ..checks import ConfigError
from ..shipped import shipped_file
from .base import ALGORITHMS, TrainConfig

__all__ = [
    "LEARNERS",
    "LEARNER_MODULES",
    "config_class",
    "learner_module",
    "config_from_dict",
    "load_config",
    "parse_overrides",
]


class _Learners(Mapping):
    """``learner -> config class``, importing a learner's module (torchrl and all) only
    when its class is asked for."""

    def __getitem__(self, learner: str) -> type[TrainConfig]:
        return config_class(learner)

    def __iter__(self) -> Iterator[str]:
        return iter(LEARNER_MODULES)

    def __len__(self) -> int:
        return len(LEARNER_MODULES)


#: Each learner's configuration class.
LEARNERS: Mapping[str, type[TrainConfig]] = _Learners()


def learner_module(learner: str):
    """The module of ``learner`` (:data:`LEARNER_MODULES`).

    Raises:
        ConfigError: an unknown learner.
    """
    if learner not in LEARNER_MODULES:
        raise ConfigError(f"learner: unknown {learner!r}; choose one of {sorted(LEARNERS)}")
    return importlib.import_module(LEARNER_MODULES[learner][0])


def config_class(learner: str) -> type[TrainConfig]:
    """The configuration dataclass of ``learner``."""
    return getattr(learner_module(learner), LEARNER_MODULES[learner][1])


#: The module of each learner (``learner = "..."`` in a trainer file), with its
#: ``train(cfg, run, state, progress)`` loop, and the name of its configuration class.
LEARNER_MODULES = {
    "ppo": ("casn_marl.training.ppo", "PPOConfig"),
    "trpo": ("casn_marl.training.trpo", "TRPOConfig"),
    "value": ("casn_marl.training.v_learning", "ValueConfig"),
    "dqn": ("casn_marl.training.q_learning", "DQNConfig"),
}


def config_from_dict(data: dict, source: str = "<config>") -> TrainConfig:
    """Build and validate a learner's config from nested tables (a parsed TOML file).

    Raises:
        ConfigError: naming ``source`` and the dotted field, for an unknown key, a value of
            the wrong type, or one out of range.
    """
    data = dict(data)
    learner = data.get("learner", "ppo")
    if not isinstance(learner, str) or learner not in LEARNER_MODULES:
        raise ConfigError(
            f"{source}: learner: unknown {learner!r}; choose one of {sorted(LEARNER_MODULES)}"
        )
    if "algo" in data and data["algo"]:
        algo = data["algo"]
        if not isinstance(algo, str) or algo not in ALGORITHMS:
            raise ConfigError(
                f"{source}: algo: unknown {algo!r}; choose one of {sorted(ALGORITHMS)}"
            )
        learner, reward = ALGORITHMS[algo]
        data.update(learner=learner, reward=reward)
    cls = config_class(learner)
    cfg = _build(cls, data, f"{source}: ")
    try:
        cfg.check()
    except ConfigError as exc:
        raise ConfigError(f"{source}: {exc}") from None
    return cfg


def load_config(path: str | Path | None, overrides: dict | None = None) -> TrainConfig:
    """Read a trainer TOML file, apply dotted ``overrides`` (``{"optim.lr": 1e-4}``).

    ``path`` may name a shipped file (``trainers/trpo.toml``) from any directory; see
    :func:`~casn_marl.shipped.shipped_file`.

    Raises:
        ConfigError: a missing or unreadable file, invalid TOML, or a bad field.
    """
    data: dict = {}
    source = "<defaults>"
    if path is not None:
        path = shipped_file(path)
        source = str(path)
        if not path.is_file():
            raise ConfigError(f"{source}: not a file")
        try:
            with open(path, "rb") as fh:
                data = tomllib.load(fh)
        except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
            raise ConfigError(f"{source}: invalid TOML: {exc}") from None
    overrides = dict(overrides or {})
    wanted = overrides.get("learner")
    if wanted is not None and "learner" in data and data["learner"] != wanted:
        raise ConfigError(
            f"{source}: configures the {data['learner']!r} learner, not {wanted!r}; "
            f"pass trainers/{wanted}.toml (or your own file) with --config"
        )
    for key, value in overrides.items():
        _set_dotted(data, key, value)
    return config_from_dict(data, source)


def parse_overrides(items: list[str]) -> dict:
    """``KEY=VALUE`` strings, each value read as TOML (``0.05``, ``true``, ``"orca"``),
    a bare word as a string."""
    out = {}
    for item in items:
        key, sep, raw = item.partition("=")
        if not sep or not key.strip():
            raise ConfigError(f"--set: expected KEY=VALUE, got {item!r}")
        try:
            out[key.strip()] = tomllib.loads(f"v = {raw}")["v"]
        except tomllib.TOMLDecodeError:
            out[key.strip()] = raw
    return out


def _set_dotted(data: dict, key: str, value) -> None:
    *parents, leaf = key.split(".")
    node = data
    for p in parents:
        node = node.setdefault(p, {})
        if not isinstance(node, dict):
            raise ConfigError(f"{key}: {p} is not a table")
    node[leaf] = value


def _build(cls, data, where: str):
    """``cls`` from a dict, recursing into dataclass fields; unknown keys raise."""
    if not isinstance(data, dict):
        raise ConfigError(f"{where.rstrip('.: ')}: expected a table, got {data!r}")
    hints = get_type_hints(cls)
    names = {f.name for f in fields(cls)}
    unknown = sorted(set(data) - names)
    if unknown:
        raise ConfigError(f"{where}{unknown[0]}: unknown key; expected one of {sorted(names)}")
    kwargs = {}
    for f in fields(cls):
        if f.name not in data:
            continue
        value = data[f.name]
        if dataclasses.is_dataclass(hints[f.name]):
            value = _build(hints[f.name], value, f"{where}{f.name}.")
        kwargs[f.name] = value
    return cls(**kwargs)
