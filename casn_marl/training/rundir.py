"""The run directory: a new run's files, and a stopped run's configuration and checkpoint.

A run directory holds ``config.json`` (the configuration, for people), ``episodes.csv``
(every finished training episode, :class:`~casn_marl.training.episode_log.EpisodeLog`),
TorchRL's CSV logs under ``logs/``, ``checkpoint.pt`` (the latest resumable state,
configuration included; see :mod:`casn_marl.checkpoint`) and ``policy.pt`` (the final
greedy policy).
"""

from __future__ import annotations

import json
from pathlib import Path

import torch

from ..checkpoint import CheckpointError, load_checkpoint, save_checkpoint
from .base import TrainConfig
from .loading import config_from_dict

__all__ = ["RunDir", "check_state"]

#: The entries a resume reads of every checkpoint, and of each learner's part.
STATE_ENTRIES = ("env", "log", "batches", "rng")
LEARNER_ENTRIES = {
    "trpo": ("actor", "critic", "optim"),
    "ppo": ("loss", "optim"),
    "value": ("loss", "optim", "replay", "memory", "eps", "update_carry", "copied_at"),
    "dqn": ("loss", "optim", "replay", "eps", "update_carry", "copied_at"),
}
#: The learner's modules (weights, optimiser moments): every float in them is finite.
_MODULES = ("actor", "critic", "loss", "optim")


class RunDir:
    """A run directory: ``config.json``, ``episodes.csv``, ``logs/``, ``checkpoint.pt``,
    ``policy.pt``.

    Use :meth:`create` for a new run (it refuses a directory that already holds one) and
    :meth:`open` to resume (it reads the configuration from the checkpoint).
    """

    CHECKPOINT = "checkpoint.pt"

    def __init__(self, path: Path):
        self.path = Path(path)

    @classmethod
    def create(cls, path: str | Path, cfg: TrainConfig) -> RunDir:
        path = Path(path)
        if path.exists() and not path.is_dir():
            raise ValueError(f"--out: {path} is a file, not a run directory")
        if path.exists() and any(path.iterdir()):
            if (path / cls.CHECKPOINT).exists() or (path / "config.json").exists():
                raise ValueError(
                    f"--out: {path} already holds a run; continue it with --resume {path} "
                    "or choose another --out"
                )
            raise ValueError(f"--out: {path} already holds other files; choose another --out")
        path.mkdir(parents=True, exist_ok=True)
        (path / "config.json").write_text(json.dumps(cfg.to_dict(), indent=2))
        return cls(path)

    @classmethod
    def open(cls, path: str | Path) -> tuple[RunDir, TrainConfig, dict | None]:
        """The run at ``path``, its configuration and its last checkpoint.

        A run stopped before its first checkpoint (killed, or failed) has only its
        ``config.json``: it is returned with the state None, and starts again from there.

        Raises:
            CheckpointError: no ``checkpoint.pt`` nor ``config.json``, or an unreadable
                one.
        """
        run = cls(Path(path))
        if not run.checkpoint.exists() and not run.checkpoint.is_symlink():
            config = run.path / "config.json"
            if config.is_file() and not config.is_symlink():
                return run, run._config_file(config), None
        state = load_checkpoint(run.path / cls.CHECKPOINT)
        try:
            cfg = config_from_dict(json.loads(state["config"]), f"{run.path / cls.CHECKPOINT}")
        except (KeyError, TypeError, json.JSONDecodeError):
            raise CheckpointError(f"{run.path / cls.CHECKPOINT}: no configuration inside") from None
        check_state(state, cfg.learner, run.checkpoint)
        return run, cfg, state

    def _config_file(self, config: Path) -> TrainConfig:
        """The configuration of ``config.json`` (at most 1 MiB), as one line of error."""
        if config.stat().st_size > 1 << 20:
            raise CheckpointError(f"{config}: over 1 MiB; not this run's configuration")
        try:
            data = json.loads(config.read_text(encoding="utf-8"))
        except (UnicodeDecodeError, json.JSONDecodeError, RecursionError):
            raise CheckpointError(f"{config}: not a run configuration (bad JSON)") from None
        if not isinstance(data, dict):
            raise CheckpointError(f"{config}: not a run configuration (not an object)")
        return config_from_dict(data, str(config))

    @property
    def checkpoint(self) -> Path:
        return self.path / self.CHECKPOINT

    def save(self, cfg: TrainConfig, state: dict) -> Path:
        """Write the checkpoint (config included, so ``--resume`` needs nothing else)."""
        return save_checkpoint(self.checkpoint, dict(state, config=json.dumps(cfg.to_dict())))


def check_state(state, learner: str, path: Path) -> None:
    """Check what a resume reads of a checkpoint before any of it is used.

    Raises:
        CheckpointError: one line naming the file and the entry: a missing entry, an RNG
            state that is not one, or a non-finite weight or optimiser value.
    """
    if not isinstance(state, dict):
        raise CheckpointError(f"{path}: not a checkpoint of a run")
    for key in (*STATE_ENTRIES, *LEARNER_ENTRIES.get(learner, ())):
        if key not in state:
            raise CheckpointError(f"{path}: no {key!r} entry; not a complete checkpoint")
    rng = state["rng"]
    torch_rng = rng.get("torch") if isinstance(rng, dict) else None
    if not isinstance(torch_rng, torch.Tensor) or torch_rng.dtype != torch.uint8:
        raise CheckpointError(f"{path}: rng holds no torch RNG state")
    if not all(isinstance(rng.get(k), dict) for k in ("numpy", "python")):
        raise CheckpointError(f"{path}: rng holds no NumPy and Python RNG states")
    for key in _MODULES:
        where = _non_finite(state.get(key), key)
        if where is not None:
            raise CheckpointError(f"{path}: {where} is not finite (NaN or inf weights)")


def _non_finite(value, where: str) -> str | None:
    """The dotted name of the first float tensor in ``value`` with a NaN or inf, or None."""
    if isinstance(value, torch.Tensor):
        bad = value.is_floating_point() and not bool(torch.isfinite(value).all())
        return where if bad else None
    if isinstance(value, list | tuple | dict):
        for k, v in value.items() if isinstance(value, dict) else enumerate(value):
            found = _non_finite(v, f"{where}.{k}")
            if found is not None:
                return found
    return None
