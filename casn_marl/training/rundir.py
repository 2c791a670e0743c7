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
