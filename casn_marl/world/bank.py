"""Crowds of episodes to come, computed ahead in large batches (exactly the live ones).

A crowd that ignores the robot (the paper's setting, ``humans_see_robot=False``) under a
stateless built-in policy moves independently of the robot: its whole trajectory is a pure
function of the episode seed and the config. A :class:`CrowdBank` therefore samples the
crowds of the seeds a view will play next (:meth:`CrowdWorld.prefetch
<casn_marl.world.CrowdWorld.prefetch>`) and simulates them block by block, as one batch,
with the very functions the live step calls: the world's human policy, its velocity cap,
its position update and its goal switch (the workers' plans on a site:
:func:`~casn_marl.world.rules.advance_waypoints`). On a layout the crowds avoid the
obstacles the env will hold (the world's row of the layout,
:meth:`~casn_marl.world.obstacles.WorldObstacles.layout_set`), and the moving equipment,
whose motion is a pure function of the seed and the time too, drives beside them by the
live step's rule (:func:`~casn_marl.world.equipment.equipment_routes`,
:func:`~casn_marl.world.equipment.equipment_motion`), in the world's equipment slots.
Every row is computed independently of the others (the batched ORCA is elementwise over
agents), so a banked command has the bits of the live one; the tests pin this.

The world falls back to the live policy, env by env, for seeds it has not prefetched,
for a worker given an explicit action, for a crowd whose state was edited from outside (it
compares the workers' and the vehicles' positions and velocities with the bank at every
step), for a chunk banked in other equipment slots than the world has now, after
``load_state_dict``,
for a human policy swapped in after the prefetch, and always for ``humans_see_robot=True``,
user and stateful (``rvo2``) policies.
"""

from __future__ import annotations

from types import SimpleNamespace

import torch

from ..arrays import TORCH, namespace
from ..config import CrowdConfig
from ..humans import CrowdState
from ..humans.policies import ConstantVelocityPolicy, LinearPolicy, ORCAPolicy, StaticPolicy
from ..scenarios import Crowd, sample_crowd
from .equipment import equipment_motion, equipment_routes
from .rules import advance_waypoints, cap_worker_velocity

__all__ = [
    "STATELESS_POLICIES",
    "CrowdBank",
    "banks_trajectories",
    "banked_seeds",
    "pack_crowd",
    "prefetch_into",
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
    """Whether a crowd under ``human_policy`` is a pure function of seed and config (not
    with ``episode_end="workers"``, where a worker at its goal stops). Obstacles and moving
    equipment keep it so: the bank simulates the vehicles beside the crowd."""
    return (
        not config.humans_see_robot
        and config.episode_end == "robot"
        and human_policy is not None
        and type(human_policy) in STATELESS_POLICIES
    )


def pack_crowd(crowd: Crowd) -> torch.Tensor:
    """A crowd ``[K, ...]`` as one ``[K, N, 9]`` tensor of its dtype: position, goal,
    radius, v_pref, type, static, active (small integers and flags are exact in floats);
    with plans ``[K, N, 11 + 2 W]``: then their count, loop flag and ``W`` points."""
    f = crowd.position.dtype
    columns = [
        crowd.position,
        crowd.goal,
        crowd.radius[..., None],
        crowd.v_pref[..., None],
        crowd.worker_type[..., None].to(f),
        crowd.static[..., None].to(f),
        crowd.active[..., None].to(f),
    ]
    if crowd.waypoints is not None:
        columns += [
            crowd.waypoint_count[..., None].to(f),
            crowd.waypoint_loop[..., None].to(f),
            crowd.waypoints.flatten(-2),
        ]
    return torch.cat(columns, dim=-1)


def unpack_crowd(packed: torch.Tensor) -> Crowd:
    """The :class:`~casn_marl.scenarios.Crowd` of :func:`pack_crowd` (views of ``packed``)."""
    plans = {}
    if packed.shape[-1] > 9:
        plans = dict(
            waypoint_count=packed[..., 9].to(torch.int64),
            waypoint_loop=packed[..., 10] != 0,
            waypoints=packed[..., 11:].unflatten(-1, (-1, 2)),
        )
    return Crowd(
        position=packed[..., 0:2],
        goal=packed[..., 2:4],
        radius=packed[..., 4],
        v_pref=packed[..., 5],
        worker_type=packed[..., 6].to(torch.int64),
        static=packed[..., 7] != 0,
        active=packed[..., 8] != 0,
        **plans,
    )


class _Chunk:
    """The crowds of ``K`` seeds: their initial state and, when banked, their commands.

    Attributes:
        seeds: ``[K]`` int64, sorted ascending.
        crowd: the initial :class:`~casn_marl.scenarios.Crowd` ``[K, ...]``.
        commands: ``[K, T, N, 2]`` capped worker velocities of steps ``0 .. t_done - 1``.
        state: ``[K, T, N + Q, 4]`` position and velocity of the workers, then of the
            ``Q`` equipment slots, before each of those steps.
        t_done: steps simulated so far.
    """

    def __init__(
        self, cid: int, config, seeds, crowd: Crowd, horizon: int | None, obstacles, slots
    ):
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
            self.state = torch.zeros(k, horizon, n + slots[0], 4, **f)
            self.position = crowd.position.clone()
            self.velocity = torch.zeros_like(crowd.position)
            self.goal = crowd.goal  # replaced as the workers' plans advance
            self.index = torch.zeros_like(crowd.active, dtype=torch.int64)
            self.scene = {}  # the CrowdState's obstacle and equipment fields
            if obstacles is not None:  # the set and polygons of the layout's envs
                self.scene = {"obstacles": obstacles[0].expand(k), "polygons": [obstacles[1]] * k}
            self.vehicles = None
            if slots[0]:  # the vehicles, driven as the live step drives them
                routes = equipment_routes(config, seeds, slots, f["dtype"], seeds.device)
                self.vehicles = SimpleNamespace(config=config, **routes)
                self.time = torch.zeros(k, **f)
                self._drive()

    def _drive(self) -> None:
        """The vehicles at ``self.time`` (:func:`~casn_marl.world.equipment.equipment_motion`)
        into the fields of the next :class:`~casn_marl.humans.CrowdState`."""
        v = self.vehicles
        position, velocity = equipment_motion(v, self.time)
        self.scene.update(
            equipment_position=position, equipment_velocity=velocity,
            equipment_radius=v.equipment_radius, equipment_active=v.equipment_active,
        )  # fmt: skip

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
        fixed = {f: getattr(c, f) for f in ("radius", "v_pref", "worker_type", "active")}
        every = torch.ones(k, dtype=torch.bool, device=c.position.device)
        for t in range(self.t_done, until):
            state = CrowdState(
                position=self.position,
                velocity=self.velocity,
                goal=self.goal,
                **fixed,
                static=c.static,
                robot_position=zeros2,
                robot_velocity=zeros2,
                robot_radius=zeros1,
                robot_visible=False,
                time_step=dt,
                config=self.config,
                **self.scene,
            )
            command = cap_worker_velocity(
                policy(state).to(c.position.dtype), c.v_pref, c.static, c.active
            )
            n = self.position.shape[1]
            self.state[:, t, :n, :2] = self.position
            self.state[:, t, :n, 2:] = self.velocity
            self.commands[:, t] = command
            self.position = self.position + command * dt  # the live step's update
            self.velocity = command
            if self.vehicles is not None:  # the live step's time, then the vehicles by it
                self.state[:, t, n:, :2] = self.scene["equipment_position"]
                self.state[:, t, n:, 2:] = self.scene["equipment_velocity"]
                self.time = self.time + dt
                self._drive()
            if c.waypoints is not None:  # the live step's goal switch
                self.goal, self.index = advance_waypoints(
                    self.position, c.radius, self.goal, c.waypoints, c.waypoint_count,
                    self.index, c.waypoint_loop, every,
                )[:2]  # fmt: skip
        self.t_done = max(self.t_done, until)


class CrowdBank:
    """Prefetched crowds for one :class:`~casn_marl.world.CrowdWorld`, in chunks of seeds.

    The world calls it at three moments: :meth:`prefetch` (the crowds of seeds to come),
    :meth:`take` (at a reset: the banked crowds of its seeds) and :meth:`commands` (at a
    step: the banked commands of the envs that play a banked crowd).
    """

    def __init__(self):
        self.chunks: dict[int, _Chunk] = {}
        self._next_id = 0

    def add(
        self, config: CrowdConfig, seeds, n_humans, dtype, horizon: int | None,
        obstacles=None, slots=(0, 0),
    ) -> _Chunk:  # fmt: skip
        """Sample the crowds of ``seeds [K]`` (sorted, unique; ``n_humans [K]`` or None to
        draw them by seed) and, with a ``horizon`` (steps per episode), bank their
        trajectories, simulated lazily; None keeps the starts only. ``obstacles``: the
        ``(ObstacleSet of batch 1, polygons)`` the envs of ``config``'s layout hold (None
        in a world without obstacles); ``slots``: the world's equipment slots ``(Q, L)``."""
        crowd = sample_crowd(config, seeds, n_humans, dtype=dtype)
        chunk = _Chunk(self._next_id, config, seeds, crowd, horizon, obstacles, slots)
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

    def prefetch(
        self, config: CrowdConfig, seeds, n_humans, dtype, policy, horizon: int | None, in_use,
        obstacles=None, slots=(0, 0),
    ) -> None:  # fmt: skip
        """Bank the crowds of ``seeds [K]`` (int64, in any order, repeats ignored;
        ``n_humans [K]`` or None) under ``policy``, with their trajectories up to
        ``horizon`` steps (None: starts only), among ``obstacles`` and in equipment
        ``slots`` (see :meth:`add`); first forget the chunks no env of ``in_use`` (chunk
        ids) plays that are used up (:meth:`drop_unused`)."""
        seeds, order = seeds.sort()  # a chunk keeps its seeds sorted and unique
        keep = torch.ones_like(seeds, dtype=torch.bool)
        keep[1:] = seeds[1:] != seeds[:-1]
        seeds = seeds[keep]
        if n_humans is not None:
            n_humans = torch.as_tensor(n_humans, device=seeds.device).to(torch.int64)
            n_humans = n_humans.expand(order.shape)[order][keep]
        self.drop_unused(in_use)
        self.add(config, seeds, n_humans, dtype, horizon, obstacles, slots).policy = policy

    def take(self, config: CrowdConfig, seeds: torch.Tensor, n_humans, dtype) -> tuple:
        """The crowds of ``seeds [E]`` for a reset: the banked ones where prefetched, the
        others sampled (:func:`~casn_marl.scenarios.sample_crowd`).

        Returns:
            ``(crowd, (chunk id [E], row [E]))``: each env's banked trajectory, chunk -1
            where it moves by the live policy (not banked, or banked as a start only).
        """
        if not self.chunks:
            crowd = sample_crowd(config, seeds, n_humans, dtype=dtype)
            return crowd, (torch.full_like(seeds, -1), seeds * 0)
        cid, row, simulated = self.lookup(config, seeds, n_humans)
        hit = cid >= 0
        ids, counts = cid[hit].unique(return_counts=True)
        for c, count in zip(ids.tolist(), counts.tolist(), strict=True):
            self.chunks[c].taken += count
        # Each chunk keeps its crowds packed as one [K, N, 9] tensor: one gather per chunk.
        if bool(hit.all()) and ids.numel() == 1:
            packed = self.chunks[int(ids)].packed[row]
        else:
            miss = (~hit).nonzero().squeeze(1)
            fresh = None
            if miss.numel():
                counts = None if n_humans is None else n_humans.expand(seeds.shape)[miss]
                fresh = pack_crowd(sample_crowd(config, seeds[miss], counts, dtype=dtype))
            # Plans make the rows wider; every crowd of one config packs to one width.
            like = (
                fresh if fresh is not None or not ids.numel() else self.chunks[int(ids[0])].packed
            )
            width = 9 if like is None else like.shape[-1]
            packed = torch.zeros(
                (seeds.shape[0], config.max_humans, width), dtype=dtype, device=seeds.device
            )
            if fresh is not None:
                packed[miss] = fresh
            for c in ids.tolist():
                pick = cid == c
                packed[pick] = self.chunks[c].packed[row[pick]]
        # Crowds banked as starts only move by the live policy.
        return unpack_crowd(packed), (torch.where(simulated, cid, -1), row)

    def commands(
        self, playing: set[int], chunk, row, t, live, position, velocity, policy, dt,
        equipment=None,
    ):  # fmt: skip
        """The banked commands of a step, for the envs that play a banked crowd; every
        array a tensor, or every one a numpy array (:mod:`casn_marl.world.host`).

        A chunk's trajectories are simulated further when an episode reaches their end so
        far. An env whose workers' (or, given ``equipment``, vehicles') position or
        velocity is not the bank's (edited from outside), whose chunk was banked under
        another policy than ``policy``, or in other equipment slots, leaves the bank.

        Args:
            playing: the ids of the chunks the envs play.
            chunk, row: ``[B]`` each env's chunk id (-1: live policy) and row there.
            t: ``[B]`` each env's step index within its episode.
            live: ``[B]`` bool, the envs that step.
            position, velocity: ``[B, N, 2]`` the workers' now.
            policy: the world's human policy.
            dt: the time step (s).
            equipment: ``(position, velocity)`` ``[B, Q, 2]`` each, the vehicles' now, or
                None to compare the workers only.

        Returns:
            ``(commands [B, N, 2], on_bank [B], chunk [B])``: the commands (meaningful
            where ``on_bank``) and the envs' chunk ids, -1 for those that left the bank.
        """
        xp = namespace(position)
        now = xp.cat([position, velocity], -1)  # [B, N, 4], then the vehicles' [B, Q, 4]
        if equipment is not None and equipment[0].shape[1]:
            now = xp.cat([now, xp.cat(list(equipment), -1)], 1)
        n = position.shape[1]
        several = len(playing) > 1
        out = on_bank = None
        for cid in sorted(playing):
            banked = self.chunks[cid]
            mine = chunk == cid
            slots_differ = equipment is not None and banked.state.shape[2] != now.shape[1]
            if banked.policy is not policy or slots_differ:  # another policy, or other slots
                mine = xp.zeros_like(mine)
            need = int(xp.where(mine & live, t, -1).max()) + 1
            if need > banked.t_done:
                banked.extend(need, policy, dt)
            step = xp.clip(t, None, max(banked.t_done - 1, 0))
            rows = xp.clip(row, None, banked.seeds.shape[0] - 1) if several else row
            commands, states = banked.trajectories(xp)
            command = commands[rows, step]
            then, now_ = states[rows, step], now
            if then.shape[1] != now.shape[1]:  # the workers only (or no env of this chunk)
                then, now_ = then[:, :n], now[:, :n]
            same = xp.all(xp.reshape(then == now_, (now.shape[0], -1)), 1)
            mine_ok = mine & same
            out = command if out is None else xp.where(mine_ok[:, None, None], command, out)
            on_bank = mine_ok if on_bank is None else on_bank | mine_ok
        return out, on_bank, xp.where(on_bank | ~live, chunk, -1)


# -- the world's side (CrowdWorld.prefetch and .prefetched) --------------------------------
def prefetch_into(world, seeds, n_humans, simulate: bool) -> None:
    """:meth:`CrowdWorld.prefetch <casn_marl.world.CrowdWorld.prefetch>`: bank ``seeds``
    (``[K]``; ``n_humans [K]`` or None) under ``world``'s config and human policy, with
    their trajectories where exact and ``simulate``, among the obstacles its envs of that
    layout hold and in its equipment slots (the bank is made on first use)."""
    seeds = torch.as_tensor(seeds, device=world.device).to(torch.int64).reshape(-1)
    if world.bank is None:
        world.bank = CrowdBank()
    exact = simulate and banks_trajectories(world.config, world.human_policy)
    horizon = world.config.max_steps if exact else None
    scene = world.obstacles and world.obstacles.layout_set(world.config.layout)  # its rows
    world.bank.prefetch(
        world.config, seeds, n_humans, world.dtype, world.human_policy, horizon,
        world._bank_ids, scene, tuple(world.equipment_leg_arc.shape[1:]),
    )  # fmt: skip


def banked_seeds(world, seeds, n_humans) -> torch.Tensor:
    """``[E]`` bool: whether ``world``'s resets would take the crowds of ``seeds [E]``
    (``n_humans [E]`` or None) from its bank
    (:meth:`CrowdWorld.prefetched <casn_marl.world.CrowdWorld.prefetched>`)."""
    seeds = torch.as_tensor(seeds, device=world.device).to(torch.int64).reshape(-1)
    if world.bank is None:
        return torch.zeros_like(seeds, dtype=torch.bool)
    if n_humans is not None:
        n_humans = torch.as_tensor(n_humans, device=world.device).to(torch.int64)
        n_humans = n_humans.expand(seeds.shape)
    return world.bank.lookup(world.config, seeds, n_humans)[0] >= 0
