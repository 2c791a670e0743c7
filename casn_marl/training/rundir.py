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

from ..checkpoint import CheckpointError, load_checkpoint, save_checkpoint
from .base import TrainConfig
from .loading import config_from_dict

__all__ = ["RunDir"]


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
            raise ValueError(
                f"--out: {path} already holds files; continue it with --resume {path} "
                "or choose another --out"
            )
        path.mkdir(parents=True, exist_ok=True)
        (path / "config.json").write_text(json.dumps(cfg.to_dict(), indent=2))
        return cls(path)

    @classmethod
    def open(cls, path: str | Path) -> tuple[RunDir, TrainConfig, dict]:
        """The run at ``path``, its configuration and its last checkpoint.

        Raises:
            CheckpointError: no, or an unreadable, ``checkpoint.pt``.
        """
        run = cls(Path(path))
        state = load_checkpoint(run.path / cls.CHECKPOINT)
        try:
            cfg = config_from_dict(json.loads(state["config"]), f"{run.path / cls.CHECKPOINT}")
        except (KeyError, TypeError, json.JSONDecodeError):
            raise CheckpointError(f"{run.path / cls.CHECKPOINT}: no configuration inside") from None
        return run, cfg, state

    @property
    def checkpoint(self) -> Path:
        return self.path / self.CHECKPOINT

    def save(self, cfg: TrainConfig, state: dict) -> Path:
        """Write the checkpoint (config included, so ``--resume`` needs nothing else)."""
        return save_checkpoint(self.checkpoint, dict(state, config=json.dumps(cfg.to_dict())))
