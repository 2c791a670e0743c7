"""How :class:`~casn_marl.torchrl.CASNEnv` sets up its world: the config from its
arguments, each curriculum stage's config, the world sized for every stage's layout, and
a reset drawn from the curriculum."""

from __future__ import annotations

import torch

from ..config import CrowdConfig
from ..curriculum import DensityCurriculum
from ..world import HostCrowdWorld
from . import checks

__all__ = ["default_slots", "world_config", "make_world", "reset_from_curriculum"]


def default_slots(max_humans, n_humans, curriculum, workers_as_agents: bool):
    """The worker slots N when ``max_humans`` is None: the largest count asked for (the
    curriculum's, else ``n_humans``'), at least 10 for the robot alone (its default)."""
    if max_humans is not None:
        return max_humans
    if curriculum is not None:
        largest = curriculum.max_count
    else:
        counts = n_humans if isinstance(n_humans, tuple | list) else (n_humans,)
        # A bad count is named by the config's own checks.
        largest = max((n for n in counts if isinstance(n, int)), default=0)
    return largest if workers_as_agents else max(10, largest)


def world_config(num_envs, workers_as_agents, robot_policy, curriculum, max_steps, world):
    """The world's :class:`~casn_marl.config.CrowdConfig` from :class:`CASNEnv`'s arguments,
    with the curriculum loaded, the scripted robot resolved and each curriculum stage's
    config: ``(config, curriculum, robot_policy, stage configs or None)``. ``world`` holds
    the config's fields (``n_humans``, ``max_humans``, ``reward`` and the rest); the
    multi-agent mode defaults ``episode_end`` and ``worker_reward``."""
    n_humans, max_humans = world.pop("n_humans"), world.pop("max_humans")
    if isinstance(n_humans, list):
        n_humans = tuple(n_humans)
    if max_steps is not None:
        max_steps = checks.check_int("max_steps", max_steps, low=2)
    if curriculum is not None and not isinstance(curriculum, DensityCurriculum):
        curriculum = DensityCurriculum.from_file(curriculum, max_humans=max_humans)
    max_humans = default_slots(max_humans, n_humans, curriculum, workers_as_agents)
    if workers_as_agents:
        world = {"episode_end": "workers", "worker_reward": "progress", **world}
    cfg = CrowdConfig.from_kwargs(n_humans=n_humans, max_humans=max_humans, **world)
    if max_steps is not None and max_steps < cfg.max_steps:
        # A timeout at step max_steps: time (k - 1) * time_step reaches the limit at
        # k = max_steps, half a step from either side of float rounding.
        cfg = cfg.replace(time_limit=cfg.timeout_margin + (max_steps - 1.5) * cfg.time_step)
    robot_policy, cfg = checks.scripted_robot(robot_policy, cfg, workers_as_agents)
    if curriculum is not None and curriculum.max_count > cfg.max_humans:
        raise ValueError(
            f"curriculum: a stage needs {curriculum.max_count} workers, "
            f"above max_humans={cfg.max_humans}"
        )
    cfg.check_batch("num_envs", num_envs)
    # Worker counts come from the curriculum's stage, with its scenario and type mix.
    stages = None
    if curriculum is not None:
        stages = [cfg.replace(**stage.config_overrides) for stage in curriculum.stages]
    return cfg, curriculum, robot_policy, stages


def reset_from_curriculum(env, seeds: torch.Tensor, env_ids: torch.Tensor):
    """Reset ``env_ids`` ``[E]`` with ``seeds`` ``[E]`` at ``env.curriculum``'s stage: each
    env's count (and, where stages change it, its config: scenario, type mix, layout) from
    the stage it draws from. Returns ``(stage, source, replay)`` ``[E]``."""
    cur = env.curriculum
    counts, source, replay = cur.draw(seeds)
    stage = torch.full_like(env_ids, cur.stage)
    if not cur.has_config_overrides:
        env.world.reset(seeds, env_ids, n_humans=counts)
        return stage, source, replay
    # One world reset per source stage, each starting from that stage's config (a loop
    # over at most the number of stages, never over envs).
    for s in source.unique().tolist():
        pick = source == s
        env.world.reset(
            seeds[pick], env_ids[pick], n_humans=counts[pick], config=env._stage_configs[s]
        )
    return stage, source, replay


def make_world(cfg, curriculum, num_envs: int, device, dtype, human_policy) -> HostCrowdWorld:
    """The env's world. It knows every curriculum stage's layout from the start
    (``layouts=``), so that its per-layout slots (the equipment's Q, the obstacle
    segments), and with them the env's fixed specs, fit the largest stage: a later stage
    on a site (more vehicles or obstacles than the config's layout) fills slots that
    exist, never grows them. A batch steps on torch; one CPU env on the host
    (:mod:`casn_marl.world.host`), the same bits."""
    layouts = curriculum.layouts(cfg.layout) if curriculum is not None else ()
    return HostCrowdWorld(
        cfg, num_envs, device=device, dtype=dtype, human_policy=human_policy, layouts=layouts
    )
