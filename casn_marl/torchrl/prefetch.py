"""Crowd prefetching of :class:`~casn_marl.torchrl.CASNEnv`: the bank glue.

The env's automatic episode seeds are known ahead (:func:`~casn_marl.seeds.batch_seeds`),
so their crowds can be banked (:mod:`casn_marl.world.bank`) in one large batch instead of one
ORCA call per reset. :class:`Prefetcher` decides what to bank at each reset.
"""

from __future__ import annotations

import torch

from ..seeds import batch_seeds

__all__ = ["PREFETCH_ENVS", "Prefetcher"]

#: Crowds prefetched at most at once: every env's next ``ceil(rows / B)`` episodes (at
#: least a few), rows growing 128, 512, then this.
PREFETCH_ENVS = 1024


class Prefetcher:
    """Banks the crowds of a reset's seeds and of every env's next automatic episodes.

    At small B each ORCA call then serves many episodes; at large B it is as cheap live,
    so only the starts are banked (simulated ahead only at ``B <= PREFETCH_ENVS / 2``
    without worker actions). The batch grows from 128 crowds to :data:`PREFETCH_ENVS`
    (x4 per prefetch), so that a short run pays little ahead.

    Args:
        world: the env's :class:`~casn_marl.world.world.CrowdWorld`.
        num_envs: B.
        workers_as_agents: whether the workers' actions come from the step's input (their
            crowds then cannot be simulated ahead).
    """

    def __init__(self, world, num_envs: int, workers_as_agents: bool):
        self.world = world
        self.num_envs = num_envs
        self.simulate = num_envs <= PREFETCH_ENVS // 2 and not workers_as_agents
        # Crowds the next automatic prefetch asks for (grows x4 up to PREFETCH_ENVS).
        self.rows = PREFETCH_ENVS // 8

    def __call__(
        self,
        seeds: torch.Tensor,
        env_ids: torch.Tensor,
        seed_base: int,
        episode_counter: torch.Tensor,
    ) -> None:
        """Bank ``seeds [E]`` of the envs ``env_ids [E]`` (and, when they are the envs'
        automatic seeds, ``episode_counter [B]`` having advanced past them, every env's
        next episodes). Explicit seeds (``reset_with_seeds``) bank only themselves: what
        follows them is not known."""
        world, b, simulate = self.world, self.num_envs, self.simulate
        if world.bank is not None and bool(world.prefetched(seeds).all()):
            return
        automatic = batch_seeds(seed_base, episode_counter[env_ids] - 1, b, env_ids)
        if not bool((seeds == automatic).all()):
            world.prefetch(seeds, simulate=simulate)
            return
        rows = self.rows
        self.rows = min(4 * rows, PREFETCH_ENVS)
        # A few episodes ahead at least, so that prefetches (of what is new) stay rare.
        ahead = max(4 if simulate else 3, -(-rows // b))
        k = torch.arange(ahead, device=episode_counter.device)
        envs = torch.arange(b, device=episode_counter.device)
        future = batch_seeds(seed_base, episode_counter[:, None] + k, b, envs[:, None])
        future = future.reshape(-1)
        if world.bank is not None:  # only what is not banked yet
            future = future[~world.prefetched(future)]
        world.prefetch(torch.cat([seeds, future]), simulate=simulate)
