"""What every trainer shares: the env, logging, episode metrics, checkpoints, evaluation."""

from __future__ import annotations

import csv
import json
import time
from collections.abc import Mapping
from pathlib import Path

import torch
from torchrl.trainers import TrainerHookBase

from ..metrics import EPISODE_KEYS, summarize
from .config import RunConfig

__all__ = [
    "make_env",
    "make_collector",
    "make_trainer",
    "make_logger",
    "register_curriculum",
    "EpisodeLog",
    "step_gamma",
    "resolve_path",
]

_PACKAGE_ROOT = Path(__file__).resolve().parents[2]


def resolve_path(path: str | Path | None) -> Path | None:
    """A path as given, or relative to the repository (for ``curricula/...`` defaults)."""
    if path is None:
        return None
    p = Path(path)
    if p.exists() or p.is_absolute():
        return p
    alt = _PACKAGE_ROOT / p
    return alt if alt.exists() else p


def step_gamma(run: RunConfig, time_step: float = 0.25, v_pref: float = 1.0) -> float:
    """CrowdNav's per-step discount ``gamma ** (dt * v_pref)``."""
    return run.gamma ** (time_step * v_pref)


def make_env(run: RunConfig, num_envs: int | None = None, seed: int | None = None, **kwargs):
    """The training :class:`~casn_marl.torchrl.CASNEnv` of a run (curriculum included)."""
    from ..curriculum import DensityCurriculum
    from ..torchrl import CASNEnv

    curriculum = None
    if run.curriculum is not None:
        curriculum = DensityCurriculum.from_file(
            resolve_path(run.curriculum), max_humans=run.max_humans
        )
    return CASNEnv(
        num_envs or run.num_envs,
        n_humans=run.n_humans,
        max_humans=run.max_humans,
        device=run.device,
        seed=run.seed if seed is None else seed,
        human_policy=run.human_policy,
        reward=run.reward,
        curriculum=curriculum,
        **{"action_frame": run.action_frame, **run.world, **kwargs},
    )


def make_collector(run: RunConfig, env, policy):
    """TorchRL's ``Collector`` as every learner uses it: endless, ``frames_per_batch`` a batch.

    The policies handle their own exploration and keys, so TorchRL's automatic policy
    transforms (an ``InitTracker`` it would add) stay off.
    """
    from torchrl.collectors import Collector

    return Collector(
        env,
        policy,
        frames_per_batch=run.frames_per_batch,
        total_frames=-1,
        device=run.device,
        auto_register_policy_transforms=False,
    )


def make_trainer(run: RunConfig, out: Path, collector, loss, optimizer, **kwargs):
    """TorchRL's ``Trainer`` as every learner builds it; ``kwargs`` are the learner's own.

    The run ends by ``run.frames`` (or never: :class:`EpisodeLog` stops it by episodes),
    logs through :func:`make_logger`, draws no bar of its own (EpisodeLog draws one, in
    episodes) and never saves itself (the run's checkpoints do).
    """
    from torchrl.trainers import Trainer

    return Trainer(
        collector=collector,
        total_frames=run.frames if run.frames is not None else 2**62,
        frame_skip=1,
        loss_module=loss,
        optimizer=optimizer,
        logger=make_logger(run, out),
        progress_bar=False,
        log_interval=0,
        save_trainer_interval=2**62,
        **kwargs,
    )


def register_curriculum(trainer, env, collector):
    """Hook the env's curriculum (if any) into ``trainer``; returns it or None."""
    if env.curriculum is None:
        return None
    from ..curriculum import CurriculumHook

    CurriculumHook(env.curriculum, collector).register(trainer)
    return env.curriculum


def make_logger(run: RunConfig, out: Path):
    """TorchRL's CSVLogger by default; tensorboard or wandb when asked (and installed)."""
    from torchrl.record.loggers import CSVLogger

    if run.logger == "csv":
        return CSVLogger(exp_name="logs", log_dir=str(out))
    if run.logger == "tensorboard":
        from torchrl.record.loggers import TensorboardLogger

        return TensorboardLogger(exp_name="logs", log_dir=str(out))
    from torchrl.record.loggers import WandbLogger

    return WandbLogger(exp_name=out.name, save_dir=str(out))


class EpisodeLog(TrainerHookBase):
    """Read finished episodes from each collected batch; log the paper's metrics.

    Registered at ``"pre_steps_log"``. Every finished episode (``("next", "done")``) is
    appended to ``episodes.csv`` (its index, curriculum stage and worker count, and the
    per-episode entries from ``("next", "robot", "episode")``), which ``casn compare``
    reads for the learning curves. The returned dict (rolling :func:`summarize` over the
    last ``window`` episodes) goes to the logger and the progress bar.

    Args:
        out: the run directory.
        window: episodes in the rolling summary.
        stop_after: ask the trainer to stop once this many episodes have finished.
    """

    def __init__(
        self, out: Path, window: int = 500, stop_after: int | None = None, progress: bool = True
    ):
        self.out = Path(out)
        self.progress = progress
        self._bar = None
        self.window = window
        self.stop_after = stop_after
        self.episodes = 0
        self.frames = 0
        self._recent: dict[str, torch.Tensor] = {}
        self._trainer = None
        self._file = self.out / "episodes.csv"
        self._t0 = time.time()
        self.elapsed = 0.0

    def __call__(self, batch) -> dict:
        mask = batch.get(("collector", "mask"), None)
        self.frames += int(mask.sum()) if mask is not None else batch.numel()
        done = batch.get(("next", "done"))[..., 0]
        if mask is not None:
            done = done & mask
        finished = batch.get(("next", "robot", "episode"))[done]
        n = finished.shape[0]
        if n:
            stage = batch.get(("next", "curriculum", "stage"))[done]
            n_humans = batch.get(("curriculum", "n_humans"))[done]
            flat = {k: finished.get(k).reshape(n, -1).cpu() for k in EPISODE_KEYS}
            self._write(flat, stage.cpu(), n_humans.cpu())
            for k, v in flat.items():
                old = self._recent.get(k)
                self._recent[k] = (v if old is None else torch.cat([old, v]))[-self.window :]
            self.episodes += n
        if self.stop_after is not None and self.episodes >= self.stop_after and self._trainer:
            self._trainer.request_stop(f"{self.episodes} episodes")
        log = self.log_dict()
        self._show(n, batch, log)
        return log

    def _show(self, n: int, batch, log: dict) -> None:
        """A tqdm bar over episodes: curriculum stage, success and per-zone violations."""
        if not self.progress:
            return
        if self._bar is None:
            from tqdm.auto import tqdm

            self._bar = tqdm(total=self.stop_after, initial=self.episodes - n, unit="ep")
        self._bar.update(n)
        stage = batch.get(("next", "curriculum", "stage"), None)
        n_humans = batch.get(("curriculum", "n_humans"), None)
        post = {}
        if stage is not None:
            post["stage"] = int(stage.max())
            post["humans"] = f"{float(n_humans.double().mean()):.1f}"
        if "train/success_rate" in log:
            post["success"] = f"{log['train/success_rate']:.2f}"
            post["collision"] = f"{log['train/collision_rate']:.2f}"
            post["viol s/m/l"] = "/".join(
                f"{log.get(f'train/violation_freq_{z}', 0):.3f}"
                for z in ("small", "medium", "large")
            )
        self._bar.set_postfix(post, refresh=False)

    def summary(self) -> dict | None:
        if not self._recent:
            return None
        return summarize(
            {k: v.squeeze(-1) if v.shape[-1] == 1 else v for k, v in self._recent.items()}
        )

    def log_dict(self) -> dict:
        out = {"episodes": float(self.episodes), "frames_seen": float(self.frames)}
        s = self.summary()
        if s is not None:
            out.update(
                {f"train/{k}": float(v) for k, v in s.items() if v is not None and k != "episodes"}
            )
        return out

    COLUMNS = (
        "episode",
        "wall_s",
        "stage",
        "n_humans",
        "success",
        "collision",
        "timeout",
        "nav_time",
        "steps",
        "discounted_return",
        "violation_steps_small",
        "violation_steps_medium",
        "violation_steps_large",
        "violation_sep_small",
        "violation_sep_medium",
        "violation_sep_large",
    )

    def _write(self, flat: Mapping[str, torch.Tensor], stage, n_humans) -> None:
        self.elapsed = time.time() - self._t0
        with open(self._file, "a", newline="") as fh:
            w = csv.writer(fh)
            for i in range(stage.shape[0]):
                vs, vsep = flat["violation_steps"][i].tolist(), flat["violation_separation_sum"][i]
                w.writerow(
                    [
                        self.episodes + i,
                        f"{self.elapsed:.1f}",
                        int(stage[i]),
                        int(n_humans[i]),
                        int(flat["success"][i]),
                        int(flat["collision"][i]),
                        int(flat["timeout"][i]),
                        f"{float(flat['nav_time'][i]):.2f}",
                        int(flat["steps"][i]),
                        f"{float(flat['discounted_return'][i]):.5f}",
                        *vs,
                        *(f"{float(x):.5f}" for x in vsep.tolist()),
                    ]
                )

    def register(self, trainer, name: str = "episode_log") -> None:
        self._trainer = trainer
        if not self._file.exists():
            self.out.mkdir(parents=True, exist_ok=True)
            with open(self._file, "w", newline="") as fh:
                csv.writer(fh).writerow(self.COLUMNS)
        trainer.register_op("pre_steps_log", self)
        trainer.register_module(name, self)

    def state_dict(self) -> dict:
        return {
            "episodes": self.episodes,
            "frames": self.frames,
            "recent": {k: v.clone() for k, v in self._recent.items()},
            "elapsed": self.elapsed,
        }

    def load_state_dict(self, state: dict) -> None:
        self.episodes = int(state["episodes"])
        self.frames = int(state["frames"])
        self._recent = dict(state["recent"])
        self.elapsed = float(state.get("elapsed", 0.0))
        self._t0 = time.time() - self.elapsed


def write_json(path: Path, data) -> None:
    path.write_text(json.dumps(data, indent=2, sort_keys=True))
