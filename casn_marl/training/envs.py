"""The training env of a run: its curriculum, its CASNEnv, and a check that its crowds fit."""

from __future__ import annotations

import torch

from ..checks import ConfigError
from ..curriculum import DensityCurriculum
from ..shipped import shipped_file
from .base import TrainConfig, episode_seed_base, world_settings

__all__ = ["ROBOT_KEYS", "load_curriculum", "make_env", "actor_critic_for", "check_crowds_fit"]

#: The robot group's keys of TorchRL's losses (log-probs are per group in TorchRL 0.15).
ROBOT_KEYS = dict(
    action=("robot", "action"),
    sample_log_prob=("robot", "action_log_prob"),
    value=("robot", "state_value"),
    reward=("robot", "reward"),
    done=("robot", "done"),
    terminated=("robot", "terminated"),
    advantage=("robot", "advantage"),
    value_target=("robot", "value_target"),
)


def load_curriculum(cfg: TrainConfig):
    """The run's :class:`~casn_marl.curriculum.DensityCurriculum` (``env.curriculum``), or
    None without one."""
    e = cfg.env
    if e.curriculum is None:
        return None
    path = shipped_file(e.curriculum)
    if not path.is_file():
        raise ValueError(f"env.curriculum: {e.curriculum}: not a curriculum file")
    return DensityCurriculum.from_file(path, max_humans=e.max_humans)


def make_env(
    cfg: TrainConfig,
    num_envs: int | None = None,
    seed: int | None = None,
    curriculum=None,
    **kwargs,
):
    """The training :class:`~casn_marl.torchrl.CASNEnv` of a run (curriculum included).

    Args:
        curriculum: a curriculum already read (a worker's copy, which needs no file on
            the worker's machine); None reads ``env.curriculum``.
    """
    from ..torchrl import CASNEnv

    e = cfg.env
    if curriculum is None:
        curriculum = load_curriculum(cfg)
    world = world_settings(cfg)
    world.update(**kwargs)
    return CASNEnv(
        num_envs or cfg.collector.num_envs,
        n_humans=e.n_humans,
        max_humans=e.max_humans,
        device=cfg.collector.device,
        seed=episode_seed_base(cfg.seed) if seed is None else seed,
        human_policy=e.human_policy,
        curriculum=curriculum,
        **world,
    )


def actor_critic_for(env):
    """The policy learners' categorical actor and critic
    (:func:`~casn_marl.models.make_actor_critic`) for ``env``'s action spec and worker rows,
    on its device."""
    from ..models import make_actor_critic
    from ..world import worker_row_dim

    actor, critic = make_actor_critic(
        env.full_action_spec_unbatched,
        worker_dim=worker_row_dim(env.config.observe_worker_type),
        action_mask=env.config.robot_action_mask,
    )
    return actor.to(env.device), critic.to(env.device)


def check_crowds_fit(env, samples: int = 1024, eval_counts=(), stages: bool = True) -> None:
    """Sample ``samples`` crowds of every curriculum stage at its largest count (or the
    env's crowd without a curriculum; unless ``stages`` is False), and of every count in
    ``eval_counts`` (the evaluation's, in the same world), so that a density its scenario
    cannot hold fails now, naming the stage, not when a run first reaches it (a density
    that fails on fewer than about one draw in ``samples`` can still pass).

    Raises:
        ConfigError: ``env.curriculum: stage i ('name'): ...``, ``env: ...`` or
            ``eval.n_humans: n: ...``.
    """
    from ..scenarios import sample_crowd

    seeds = torch.arange(samples, dtype=torch.int64)
    if not stages:
        checks = []
    elif env.curriculum is None:
        checks = [("env", env.config, None)]
    else:
        checks = [
            (
                f"env.curriculum: stage {i} ({s.name!r})",
                env.config.replace(**s.config_overrides),
                max(s.counts),
            )
            for i, s in enumerate(env.curriculum.stages)
        ]
    slots = env.config.max_humans or 0
    checks += [
        (f"eval.n_humans: {n}", env.config.replace(n_humans=n, max_humans=max(n, slots)), n)
        for n in eval_counts
    ]
    seen = set()
    for where, config, count in checks:
        if (repr(config), count) in seen:  # stages that differ only in their rule
            continue
        seen.add((repr(config), count))
        try:
            sample_crowd(config, seeds, None if count is None else torch.full_like(seeds, count))
        except ValueError as exc:
            raise ConfigError(f"{where}: {exc}") from None
