"""Batched evaluation on CrowdNav's test cases (seeds 1000-1499) into the paper's row."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import torch

from .config import CrowdConfig
from .core import CrowdWorld
from .metrics import EPISODE_KEYS, summarize

__all__ = [
    "TEST_SEED_OFFSET",
    "VALIDATION_SEED_OFFSET",
    "TRAIN_SEED_OFFSET",
    "EvalResult",
    "evaluate",
    "evaluate_policy",
]

#: CrowdNav's seed offsets: test cases are seeds 1000-1499, validation 0-99, training 2000+.
TEST_SEED_OFFSET = 1000
VALIDATION_SEED_OFFSET = 0
TRAIN_SEED_OFFSET = 2000


@dataclass
class EvalResult:
    """Attributes:
    summary: :func:`~casn_marl.metrics.summarize` of the episodes.
    episodes: per-episode tensors ``[E]`` / ``[E, 3]`` keyed by ``EPISODE_KEYS``,
        plus ``seed`` ``[E]``.
    """

    summary: dict
    episodes: dict


@torch.no_grad()
def evaluate(
    act: Callable[[CrowdWorld], torch.Tensor],
    *,
    n_humans: int = 5,
    episodes: int = 500,
    first_seed: int = TEST_SEED_OFFSET,
    batch_size: int | None = None,
    device="cpu",
    human_policy="orca",
    config: CrowdConfig | None = None,
    **overrides,
) -> EvalResult:
    """Run ``episodes`` test cases, all in parallel, and summarise them.

    Args:
        act: maps the world (B live envs) to robot actions (``[B]`` indices or ``[B, 2]``),
            or to ``(actions, worker_velocities [B, N, 2])`` when it already ran the
            human policy (a lookahead does), so the step does not run it twice.
        n_humans: workers per episode.
        episodes: number of test cases; case ``i`` uses seed ``first_seed + i``.
        first_seed: 1000 for CrowdNav's test split, 0 for validation.
        batch_size: envs per batch (default: all episodes at once).
        device: torch device.
        human_policy: the workers' policy.
        config: a base config; ``overrides`` apply on top (``n_humans`` always wins).

    Returns:
        An :class:`EvalResult`.
    """
    base = config if config is not None else CrowdConfig()
    cfg = base.replace(
        **overrides,
        n_humans=n_humans,
        max_humans=max(n_humans, base.max_humans if config else n_humans),
    )
    batch_size = batch_size or episodes
    store: dict[str, list] = {k: [] for k in (*EPISODE_KEYS, "seed")}
    world = None
    for first in range(0, episodes, batch_size):
        b = min(batch_size, episodes - first)
        if world is None or world.batch_size != b:
            world = CrowdWorld(cfg, b, device=device, human_policy=human_policy)
        seeds = torch.arange(first_seed + first, first_seed + first + b, device=device)
        world.reset(seeds)
        result = {}
        while not bool(world.done.all()):
            action = act(world)
            if isinstance(action, tuple):  # (action, worker velocities already computed)
                step = world.step(action[0], worker_velocity=action[1])
            else:
                step = world.step(action)
            done = step.done
            for k, v in step.episode.items():
                result.setdefault(k, torch.zeros_like(v))
                result[k][done] = v[done]
        for k in EPISODE_KEYS:
            store[k].append(result[k].cpu())
        store["seed"].append(seeds.cpu())
    out = {k: torch.cat(v) for k, v in store.items()}
    return EvalResult(summarize(out), out)


def evaluate_policy(
    spec, n_humans: int, episodes: int, human_policy="orca", device="cpu", first_seed: int = 1000
):
    """Evaluate a policy spec (``"orca"``, a run directory, a ``policy.pt``,
    ``"pretrained:NAME"``, or a :class:`~casn_marl.policies.RobotPolicy`) in the world it
    needs; what ``casn evaluate``, ``casn train`` and ``casn compare`` run.

    Returns:
        ``(policy, summary, seconds)``.
    """
    import time

    from .policies import resolve_policy

    policy = resolve_policy(spec) if isinstance(spec, str) else spec
    t0 = time.time()
    res = evaluate(
        policy,
        n_humans=n_humans,
        episodes=episodes,
        first_seed=first_seed,
        human_policy=human_policy,
        device=device,
        **policy.world_config(),
    )
    return policy, res.summary, time.time() - t0
