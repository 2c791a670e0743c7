"""Crowds of episodes to come, computed ahead in large batches (exactly the live ones).

A crowd that ignores the robot (the paper's setting, ``humans_see_robot=False``) under a
stateless built-in policy moves independently of the robot: its whole trajectory is a pure
function of the episode seed and the config. A :class:`CrowdBank` therefore samples the
crowds of the seeds a view will play next (:meth:`CrowdWorld.prefetch
<casn_marl.core.CrowdWorld.prefetch>`) and simulates them block by block, as one batch,
with the very functions the live step calls: the world's human policy, its velocity cap
and its position update. Every row is computed independently of the others (the batched
ORCA is elementwise over agents), so a banked command has the bits of the live one; the
tests pin this.

The world falls back to the live policy, env by env, for seeds it has not prefetched,
for a worker given an explicit action, for a crowd whose state was edited from outside (it
compares position and velocity with the bank at every step), after ``load_state_dict``,
for a human policy swapped in after the prefetch, and always for ``humans_see_robot=True``,
user and stateful (``rvo2``) policies.
"""

from __future__ import annotations

import torch

from .arrays import TORCH
from .config import CrowdConfig
from .humans import CrowdState
from .humans.policies import ConstantVelocityPolicy, LinearPolicy, ORCAPolicy, StaticPolicy
from .scenarios import Crowd, sample_crowd

__all__ = [
    "STATELESS_POLICIES",
    "CrowdBank",
    "banks_trajectories",
    "clip_worker_velocity",
    "pack_crowd",
    "unpack_crowd",
]

#: Stateless built-in policies: their output for an env depends on that env's state alone.
STATELESS_POLICIES = (ORCAPolicy, LinearPolicy, StaticPolicy, ConstantVelocityPolicy)
# Steps simulated per extension: small at first (a short-lived env pays little), then
# doubling up to this.
_MAX_BLOCK = 32
_FIRST_BLOCK = 4
# Chunks kept at most (besides those running envs play).
_MAX_CHUNKS = 16


def banks_trajectories(config: CrowdConfig, human_policy) -> bool:
    """Whether a crowd under ``human_policy`` is a pure function of seed and config."""
    return (
        not config.humans_see_robot
        and human_policy is not None
        and type(human_policy) in STATELESS_POLICIES
    )


def clip_worker_velocity(v, v_pref, static, active) -> torch.Tensor:
    """Cap worker commands ``[..., N, 2]`` at ``v_pref [..., N]``; static and inactive
    workers get 0. The one velocity cap of the live step and the bank."""
    speed = torch.linalg.vector_norm(v, dim=-1, keepdim=True)
    cap = v_pref[..., None]
    v = torch.where(speed > cap, v * cap / speed.clamp_min(1e-12), v)
    still = (static | ~active)[..., None]
    return torch.where(still, torch.zeros_like(v), v)


def pack_crowd(crowd: Crowd) -> torch.Tensor:
    """A crowd ``[K, ...]`` as one ``[K, N, 9]`` tensor of its dtype: position, goal,
    radius, v_pref, type, static, active (small integers and flags are exact in floats)."""
    f = crowd.position.dtype
    return torch.cat(
        [
            crowd.position,
            crowd.goal,
            crowd.radius[..., None],
            crowd.v_pref[..., None],
            crowd.worker_type[..., None].to(f),
            crowd.static[..., None].to(f),
            crowd.active[..., None].to(f),
        ],
        dim=-1,
    )


def unpack_crowd(packed: torch.Tensor) -> Crowd:
    """The :class:`~casn_marl.scenarios.Crowd` of :func:`pack_crowd` (views of ``packed``)."""
    return Crowd(
        position=packed[..., 0:2],
        goal=packed[..., 2:4],
        radius=packed[..., 4],
        v_pref=packed[..., 5],
        worker_type=packed[..., 6].to(torch.int64),
        static=packed[..., 7] != 0,
        active=packed[..., 8] != 0,
    )


class _Chunk:
    """The crowds of ``K`` seeds: their initial state and, when banked, their commands.

    Attributes:
        seeds: ``[K]`` int64, sorted ascending.
        crowd: the initial :class:`~casn_marl.scenarios.Crowd` ``[K, ...]``.
        commands: ``[K, T, N, 2]`` capped worker velocities of steps ``0 .. t_done - 1``.
        state: ``[K, T, N, 4]`` position and velocity before each of those steps.
        t_done: steps simulated so far.
    """

    def __init__(self, cid: int, config, seeds, crowd: Crowd, horizon: int | None):
        self.cid, self.config, self.seeds, self.crowd = cid, config, seeds, crowd
        self.packed = pack_crowd(crowd)  # [K, N, 9], what a reset gathers
        self.t_done = 0
        self.taken = 0  # rows an env has started an episode from
        self.policy = None  # the human policy that simulates the trajectories
        self.simulated = horizon is not None
        self._host = None  # numpy views of commands and state (see trajectories)
        if horizon is not None:
            k, n = crowd.active.shape
            f = dict(dtype=crowd.position.dtype, device=seeds.device)
            self.commands = torch.zeros(k, horizon, n, 2, **f)
            self.state = torch.zeros(k, horizon, n, 4, **f)
            self.position = crowd.position.clone()
            self.velocity = torch.zeros_like(crowd.position)

    def trajectories(self, xp=TORCH) -> tuple:
        """``(commands, state)``: the tensors, or numpy views of them (kept: the chunk
        writes its steps into them in place)."""
        if xp is TORCH:
            return self.commands, self.state
        if self._host is None:
            self._host = (self.commands.numpy(), self.state.numpy())
        return self._host

    def rows(self, seeds: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``(hit [E] bool, row [E])`` of ``seeds [E]`` in this chunk."""
        row = torch.searchsorted(self.seeds, seeds).clamp_max(self.seeds.shape[0] - 1)
        return self.seeds[row] == seeds, row

    def extend(self, until: int, policy, time_step: float) -> None:
        """Simulate the crowds up to step ``until`` (exclusive), all K rows at once, with
        ``policy`` (the one the chunk was prefetched for)."""
        c, dt = self.crowd, time_step
        horizon = self.commands.shape[1]
        until = min(
            horizon, max(until, self.t_done + min(_MAX_BLOCK, max(_FIRST_BLOCK, self.t_done)))
        )
        k = c.position.shape[0]
        zeros2, zeros1 = c.position.new_zeros(k, 2), c.position.new_zeros(k)
        for t in range(self.t_done, until):
            state = CrowdState(
                position=self.position,
                velocity=self.velocity,
                goal=c.goal,
                radius=c.radius,
                v_pref=c.v_pref,
                worker_type=c.worker_type,
                active=c.active,
                static=c.static,
                robot_position=zeros2,
                robot_velocity=zeros2,
                robot_radius=zeros1,
                robot_visible=False,
                time_step=dt,
                config=self.config,
            )
            command = clip_worker_velocity(
                policy(state).to(c.position.dtype), c.v_pref, c.static, c.active
            )
            self.state[:, t, :, :2] = self.position
            self.state[:, t, :, 2:] = self.velocity
            self.commands[:, t] = command
            self.position = self.position + command * dt  # the live step's update
            self.velocity = command
        self.t_done = max(self.t_done, until)


class CrowdBank:
    """Prefetched crowds for one :class:`~casn_marl.core.CrowdWorld`, in chunks of seeds."""

    def __init__(self):
        self.chunks: dict[int, _Chunk] = {}
        self._next_id = 0

    def add(self, config: CrowdConfig, seeds, n_humans, dtype, horizon: int | None) -> _Chunk:
        """Sample the crowds of ``seeds [K]`` (sorted, unique; ``n_humans [K]`` or None to
        draw them by seed) and, with a ``horizon`` (steps per episode), bank their
        trajectories, simulated lazily; None keeps the starts only."""
        crowd = sample_crowd(config, seeds, n_humans, dtype=dtype)
        chunk = _Chunk(self._next_id, config, seeds, crowd, horizon)
        chunk.counts_by_seed = n_humans is None
        self.chunks[chunk.cid] = chunk
        self._next_id += 1
        return chunk

    def drop_unused(self, referenced: set[int], max_chunks: int = _MAX_CHUNKS) -> None:
        """Forget the chunks no env plays whose every seed was taken, then the oldest
        unplayed ones beyond ``max_chunks``."""
        for cid, chunk in list(self.chunks.items()):
            if cid not in referenced and chunk.taken >= chunk.seeds.shape[0]:
                del self.chunks[cid]
        for cid in sorted(self.chunks)[: max(0, len(self.chunks) - max_chunks)]:
            if cid not in referenced:
                del self.chunks[cid]

    def lookup(self, config: CrowdConfig, seeds: torch.Tensor, n_humans):
        """Where ``seeds [E]`` are banked for ``config``: ``(chunk id [E] (-1 if not),
        row [E], simulated [E])``, the last True where the trajectory is banked too.
        ``n_humans [E]``, when given, must match the banked counts; without, the counts
        must have been drawn by seed."""
        cid = torch.full_like(seeds, -1)
        row = torch.zeros_like(seeds)
        simulated = torch.zeros_like(seeds, dtype=torch.bool)
        for chunk in reversed(self.chunks.values()):
            if chunk.config != config or (n_humans is None and not chunk.counts_by_seed):
                continue
            hit, r = chunk.rows(seeds)
            if n_humans is not None:
                hit &= chunk.crowd.active[r].sum(1) == n_humans
            hit &= cid < 0
            cid = torch.where(hit, chunk.cid, cid)
            row = torch.where(hit, r, row)
            simulated |= hit & chunk.simulated
        return cid, row, simulated
