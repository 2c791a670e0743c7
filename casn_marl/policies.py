"""Robot policies for evaluation and rendering: ORCA, trained checkpoints, pretrained."""

from __future__ import annotations

from pathlib import Path

import torch
from tensordict import TensorDict

__all__ = ["PRETRAINED_DIR", "resolve_policy", "observation_td", "RobotPolicy"]

#: Where the shipped pretrained policies live (``pretrained:<algo>``).
PRETRAINED_DIR = Path(__file__).resolve().parent / "pretrained"


def observation_td(world) -> TensorDict:
    """The world's robot observation in the TorchRL layout (agent dim of 1)."""
    obs = world.robot_observation()
    return TensorDict(
        {"robot": {"observation": {k: v[:, None] for k, v in obs.items()}}},
        batch_size=[world.batch_size],
        device=world.device,
    )


class RobotPolicy:
    """A robot policy usable by :func:`~casn_marl.evaluation.evaluate`: ``act(world)``.

    Attributes:
        name: for tables.
        robot_action: the world's ``robot_action`` it needs ("discrete" or "continuous").
        observe_worker_type: whether it reads the worker type columns.
        action_frame: the world's ``action_frame`` its action indices mean.
    """

    def __init__(
        self, name, fn, robot_action="discrete", observe_worker_type=True, action_frame="world"
    ):
        self.name, self.fn = name, fn
        self.robot_action = robot_action
        self.observe_worker_type = observe_worker_type
        self.action_frame = action_frame

    @torch.no_grad()
    def __call__(self, world):
        return self.fn(world)

    def world_config(self) -> dict:
        """The config overrides a world must have for this policy."""
        return {
            "robot_action": self.robot_action,
            "observe_worker_type": self.observe_worker_type,
            "action_frame": self.action_frame,
        }


def resolve_policy(spec: str) -> RobotPolicy:
    """``"orca"``, a run directory, a ``policy.pt`` path, or ``"pretrained:<algo>"``."""
    if spec == "orca":
        from .baselines import ORCARobot

        return RobotPolicy("ORCA", ORCARobot(0.0), robot_action="continuous")
    if spec.startswith("pretrained:"):
        name = spec.split(":", 1)[1]
        path = PRETRAINED_DIR / f"{name}.pt"
        if not path.exists():
            available = sorted(p.stem for p in PRETRAINED_DIR.glob("*.pt"))
            raise ValueError(f"policy: no pretrained {name!r}; shipped: {available}")
    else:
        path = Path(spec)
        if path.is_dir():
            path = path / "policy.pt"
        if not path.exists():
            raise ValueError(
                f"policy: {spec!r} is not 'orca', 'pretrained:NAME', a run "
                "directory or a policy.pt file"
            )
    from .training.run import load_policy

    actor, meta = load_policy(path)
    actor.eval()
    if meta["learner"] == "sarl":
        from .algorithms.sarl import sarl_lookahead

        def act(world):
            r = sarl_lookahead(world, actor)
            return r.action, r.worker_velocity
    else:
        from torchrl.envs.utils import ExplorationType, set_exploration_type

        def act(world):
            with set_exploration_type(ExplorationType.DETERMINISTIC):  # greedy / mode
                return actor(observation_td(world)).get(("robot", "action"))[:, 0]

    # Checkpoints from before action_frame existed used CrowdNav's world frame.
    frame = meta.get("action_frame", "world")
    return RobotPolicy(meta["algo"].upper(), act, "discrete", meta["observe_worker_type"], frame)
