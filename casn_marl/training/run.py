"""One training run: build the learner, warm-start it, train with checkpoints, resume.

A run directory holds ``config.json`` (the :class:`RunConfig`), ``episodes.csv`` (every
finished training episode), TorchRL's CSV logs under ``logs/``, ``checkpoint/`` (the
latest resumable state, see :mod:`casn_marl.checkpoint`) and ``policy.pt`` (the final
greedy policy's weights and what is needed to rebuild it).
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import torch

from ..checkpoint import load_checkpoint, rng_state, save_checkpoint, set_rng_state
from .common import step_gamma
from .config import RunConfig

__all__ = ["train", "BUILDERS", "save_policy", "load_policy", "Checkpointer"]


def _builders():
    from .dqn import build_dqn

    builders = {"dqn": build_dqn}
    try:  # the other learners live beside DQN as they land
        from .trpo import build_trpo

        builders["trpo"] = build_trpo
    except ImportError:
        pass
    try:
        from .ppo import build_ppo

        builders["ppo"] = build_ppo
    except ImportError:
        pass
    try:
        from .sarl import build_sarl

        builders["sarl"] = build_sarl
    except ImportError:
        pass
    return builders


BUILDERS = None


class Checkpointer:
    """A ``"post_steps"`` trainer hook that saves the run every ``every`` batches.

    Everything that decides the next update is saved: the loss module (networks and
    target networks), the optimiser, the trainer's counters, every registered hook
    (episode log, schedules, curriculum), the env's state, the RNG states and, for
    off-policy learners, the replay buffer.
    """

    def __init__(self, parts: dict, run: RunConfig, out: Path):
        self.parts, self.run, self.out = parts, run, Path(out)
        self.batches = 0

    def state(self) -> dict:
        p, trainer = self.parts, self.parts["trainer"]
        hooks = {
            name: m.state_dict()
            for name, m in trainer._modules.items()
            if hasattr(m, "state_dict") and name not in ("optimizer",)
        }
        return {
            "loss": p["loss"].state_dict(),
            "optimizer": p["optimizer"].state_dict() if p.get("optimizer") else {},
            "policy": p["policy"].state_dict(),
            "trainer": {
                "collected_frames": trainer.collected_frames,
                "optim_count": trainer._optim_count,
                "batches": self.batches,
            },
            "hooks": hooks,
            "env": p["env"].state_dict(),
            "rng": rng_state(),
        }

    def save(self) -> Path:
        return save_checkpoint(
            self.out / "checkpoint",
            self.state(),
            self.run.to_dict(),
            replay_buffer=self.parts.get("replay_buffer"),
        )

    def restore(self) -> None:
        p, trainer = self.parts, self.parts["trainer"]
        state, _ = load_checkpoint(self.out / "checkpoint", replay_buffer=p.get("replay_buffer"))
        p["loss"].load_state_dict(state["loss"])
        if p.get("optimizer") and state["optimizer"]:
            p["optimizer"].load_state_dict(state["optimizer"])
        p["policy"].load_state_dict(state["policy"])
        trainer.collected_frames = state["trainer"]["collected_frames"]
        trainer._optim_count = state["trainer"]["optim_count"]
        self.batches = state["trainer"]["batches"]
        for name, sd in state["hooks"].items():
            if name in trainer._modules:
                trainer._modules[name].load_state_dict(sd)
        p["env"].load_state_dict(state["env"])
        p["collector"].reset()  # refresh its carried observation from the restored env
        set_rng_state(state["rng"])

    def __call__(self) -> None:
        self.batches += 1
        if self.batches % self.run.checkpoint_every == 0:
            self.save()

    def register(self, trainer) -> None:
        trainer.register_op("post_steps", self)


def save_policy(parts: dict, run: RunConfig, path: Path) -> Path:
    """The greedy policy's weights plus how to rebuild it (``weights_only`` safe)."""
    env = parts["env"]
    torch.save(
        {
            "algo": run.algo,
            "learner": run.learner,
            "observe_worker_type": bool(env.config.observe_worker_type),
            "action_frame": env.config.action_frame,
            "state_dict": parts["actor"].state_dict(),
            "run": json.dumps(run.to_dict()),
        },
        path,
    )
    return path


def load_policy(path: str | Path):
    """Rebuild a saved greedy policy; returns ``(actor, meta)``.

    The actor maps a TensorDict with ``("robot", "observation", ...)`` to
    ``("robot", "action")``.
    """
    from torchrl.data import Categorical, Composite

    from ..core import worker_row_dim
    from ..models import make_categorical_actor, make_qvalue_actor, make_value_module

    blob = torch.load(path, map_location="cpu", weights_only=True)
    spec = Composite(robot=Composite(action=Categorical(81, shape=(1,)), shape=(1,)))
    k = worker_row_dim(blob["observe_worker_type"])
    if blob["learner"] == "dqn":
        actor = make_qvalue_actor(spec, worker_dim=k)
    elif blob["learner"] == "sarl":
        actor = make_value_module(worker_dim=k)
    else:
        actor = make_categorical_actor(spec, worker_dim=k)
    actor.load_state_dict(blob["state_dict"])
    return actor, blob


def train(
    run: RunConfig | None, out: str | Path, *, resume: bool = False, progress: bool = True, **extend
) -> dict:
    """Train ``run`` into ``out``; with ``resume``, continue from ``out/checkpoint``.

    On resume the saved configuration is used; ``extend`` may raise its budget
    (``episodes=`` or ``frames=``).

    Returns:
        The parts of the run (trainer, env, actor, ...) plus ``wall_s``.
    """
    global BUILDERS
    BUILDERS = BUILDERS or _builders()
    out = Path(out)
    if resume:
        meta = out / "checkpoint" / "meta.json"
        if not meta.exists():
            raise FileNotFoundError(f"--resume: no checkpoint in {out}")
        saved = json.loads(meta.read_text())
        saved.update({k: v for k, v in extend.items() if v is not None})
        run = RunConfig(**saved)
    if run.learner not in BUILDERS:
        raise ValueError(f"algo: {run.algo!r} needs the {run.learner!r} learner, not available")
    out.mkdir(parents=True, exist_ok=True)
    (out / "config.json").write_text(json.dumps(run.to_dict(), indent=2))
    parts = BUILDERS[run.learner](run, out, progress_bar=progress)
    checkpointer = Checkpointer(parts, run, out)
    t0 = time.time()
    if resume:
        checkpointer.restore()
    elif run.imitation_episodes > 0 and "warm_start" in parts:
        parts["warm_start"](run, step_gamma(run))
    checkpointer.register(parts["trainer"])
    parts["trainer"].train()
    checkpointer.save()
    save_policy(parts, run, out / "policy.pt")
    parts["wall_s"] = time.time() - t0
    parts["checkpointer"] = checkpointer
    return parts
