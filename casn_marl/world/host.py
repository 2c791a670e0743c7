"""The host stepper: an opt-in accelerator that steps one environment on numpy views.

At B = 1 a torch call costs more dispatch than the handful of numbers it computes, and a
step is a few hundred such calls. :class:`HostCrowdWorld` is a :class:`~casn_marl.world.CrowdWorld`
whose :meth:`~HostCrowdWorld.step` and observations run the same rules
(:mod:`casn_marl.world.rules`) on numpy views of its tensors, through the numpy namespace
of :mod:`casn_marl.arrays`, which gives the bits of the torch one; the tests in
``tests/world/test_accelerators.py`` (and, among obstacles and vehicles,
``tests/world/test_world_obstacles.py``) pin it to the torch world bit for bit. The
tensors stay the state: the host step writes fresh arrays back as tensors sharing their
memory, and every other method is the torch world's.

The PettingZoo and Gymnasium views and ``CASNEnv`` build a ``HostCrowdWorld``; it steps on
the host when :attr:`~HostCrowdWorld.host_step` is true (by default for one env on the
CPU in float32 or float64), and on torch otherwise (a batch, a finished env, a GPU). A
site steps on the host too: its obstacles (:mod:`casn_marl.world.obstacles`) and vehicles
(:mod:`casn_marl.world.equipment`) are rules of the same kind, and so are the workers'
plans (:mod:`casn_marl.world.plans`). The workers' live policy (an obstacle ORCA, say)
runs on torch, on tensors that share the host arrays' memory.

Where such a world builds the workers' ORCA itself (``human_policy="orca"``, the default)
on the CPU in float32, its ORCA with obstacles runs on the numba kernel
(:mod:`casn_marl.orca_numba`, the same bits as torch's), at any batch size.
"""

from __future__ import annotations

import operator

import numpy as np
import torch

from ..arrays import NUMPY, TORCH
from . import obstacles_numba
from .bank import banks_trajectories
from .equipment import ROUTE_FIELDS, has_routes, route_motion
from .memo import TensorMemo
from .obstacles import Obstacles
from .rules import (
    Tables,
    advance_waypoints,
    observe_robot,
    observe_workers,
    worker_info,
    worker_observation_tables,
    worker_step,
    world_step,
)
from .state import WORLD_STATE_FIELDS, WorldState
from .world import CrowdWorld, StepResult, ended

__all__ = ["HostCrowdWorld"]

_HOST_DTYPES = (torch.float32, torch.float64)
# What advance_waypoints reads after the workers' positions, in its order.
_PLAN_INPUTS = (
    "radius", "goal", "waypoints", "waypoint_count", "waypoint_index", "waypoint_loop",
)  # fmt: skip


def _tensors(*arrays) -> list[torch.Tensor]:
    """Host arrays as tensors on their memory (read-only broadcast views copied first)."""
    return [torch.from_numpy(a if a.flags.writeable else a.copy()) for a in arrays]


class HostCrowdWorld(CrowdWorld):
    """A :class:`~casn_marl.world.CrowdWorld` that steps one CPU env on numpy views.

    Takes the arguments of :class:`~casn_marl.world.CrowdWorld`. ``robot_observation``
    and ``worker_observation`` also take ``xp=``:data:`~casn_marl.arrays.NUMPY`, for the
    same values as numpy arrays.
    """

    def __init__(self, *args, human_policy="orca", **kwargs):
        super().__init__(*args, human_policy=human_policy, **kwargs)
        # The compiled loops (the same bits, faster) run on the CPU in float32.
        compiled = self.device.type == "cpu" and self.dtype == torch.float32
        if compiled and obstacles_numba.available():  # numba is installed
            # The workers' ORCA this world builds (casn_marl.orca_numba), not a given one.
            if isinstance(human_policy, str) and human_policy == "orca":
                self.human_policy.kernel = "numba"
            self.obstacle_kernel = "numba"  # the robot's geometry: world/obstacles_numba.py
        self._views: dict = {}  # name -> (tensor, its numpy view); see _host
        self._host_state: tuple | None = None  # see state
        self._host_tables = TensorMemo()  # the workers' observation tables, see worker_observation
        #: Whether :meth:`step` runs on numpy views when every env is live (the same rules
        #: and bits): by default for one env on the CPU. Set False for the torch step.
        self.host_step = (
            self.batch_size == 1 and self.device.type == "cpu" and self.dtype in _HOST_DTYPES
        )

    # -- numpy views of the tensors ---------------------------------------------------------
    def _host(self, name: str):
        """A numpy view of the tensor attribute ``name``, kept while it is the same tensor
        (in-place edits show through a view; a replaced tensor gets a new one)."""
        tensor = getattr(self, name)
        cached = self._views.get(name)
        if cached is not None and cached[0] is tensor:
            return cached[1]
        view = tensor.detach().numpy()
        self._views[name] = (tensor, view)
        return view

    def _set_host(self, name: str, array) -> None:
        """Set the tensor attribute ``name`` to a tensor on ``array``'s memory."""
        tensor = torch.from_numpy(array)
        setattr(self, name, tensor)
        self._views[name] = (tensor, array)

    def state(self, xp=TORCH) -> WorldState:
        """The :class:`~casn_marl.world.state.WorldState`: references to the tensors, or
        (``xp`` :data:`~casn_marl.arrays.NUMPY`) numpy views of them."""
        if xp is TORCH:
            return super().state()
        # Kept while every field is the same tensor (a step replaces several): building it
        # costs a view lookup per field, and a host step reads it three times.
        # The obstacles too: a reset may bring a first table, or replace its tensors.
        table = self.obstacles
        rows = () if table is None else (table.segments, table.segment_mask)
        tensors = (*map(self.__dict__.get, WORLD_STATE_FIELDS), table, *rows, self.obstacle_kernel)
        cached = self._host_state
        if (
            cached is not None
            and len(cached[0]) == len(tensors)
            and all(map(operator.is_, cached[0], tensors))
        ):
            return cached[1]
        obstacles = None
        if table is not None:
            segments, mask = table.segments.numpy(), table.segment_mask.numpy()
            obstacles = Obstacles(segments, mask, self.obstacle_kernel)
        state = WorldState(*map(self._host, WORLD_STATE_FIELDS), obstacles=obstacles)
        self._host_state = (tensors, state)
        return state

    # -- the step ---------------------------------------------------------------------------
    def step(self, robot_action, worker_velocity=None, worker_override=None) -> StepResult:
        """:meth:`CrowdWorld.step <casn_marl.world.CrowdWorld.step>`, on numpy views when
        :attr:`host_step` and every env is live (else the torch step)."""
        if not self.host_step:
            return super().step(robot_action, worker_velocity, worker_override)
        done = self._host("done")
        if bool(self._host("needs_reset").any()) or bool(done.any()):
            return super().step(robot_action, worker_velocity, worker_override)
        live = ~done
        command = self._host_commands(live, worker_velocity, worker_override)
        velocity = command.detach().numpy() if isinstance(command, torch.Tensor) else command
        if self.config.episode_end == "workers":  # a worker done at its goal stands there
            velocity = np.where(self._host("reached")[..., None], 0.0, velocity)
            velocity = velocity.astype(self._host("position").dtype, copy=False)
            command = velocity
        state = self.state(NUMPY)
        tables = Tables(*map(self._host, Tables._fields))
        step, metrics = world_step(
            state, robot_action.detach().numpy(), velocity, tables, self.config
        )
        new = step.next
        # Fresh arrays, but for the command and an unchanged heading.
        for k in ("robot_position", "robot_velocity", "position", "time"):
            self._set_host(k, getattr(new, k))
        if new.robot_heading is not state.robot_heading:
            self._set_host("robot_heading", new.robot_heading)
        if has_routes(self):  # the vehicles' exact point of their loop, by the time
            position, velocity = route_motion(
                *map(self._host, ROUTE_FIELDS), new.time, self.config.time_step
            )
            self._set_host("equipment_position", position)
            self._set_host("equipment_velocity", velocity)
        if isinstance(command, torch.Tensor):
            self.velocity = command
        else:
            self._set_host("velocity", command)
        reached = self._host("reached")
        final = None
        if self._plans:  # workers at a point of their plan take the next one
            goal, index, final, moved = advance_waypoints(
                new.position, *map(self._host, _PLAN_INPUTS), live
            )
            if bool(moved.any()):  # else the goals keep their tensor (and the memos)
                self._set_host("goal", goal)
                self._set_host("waypoint_index", index)
        workers = worker_step(
            state, new.position, velocity, step.separation, reached, live, self.config, final
        )
        reached |= workers.at_goal  # in place: the tensor's memory
        timeout, collision, success = step.outcome
        active = self._host("active")
        terminated, truncated = ended(
            reached, active, collision, success, timeout, live, self.config
        )
        info, episode = self._account(
            step.reward, metrics, collision, success, truncated, live, step.collisions
        )
        self._set_host("done", done | terminated | truncated)
        # Back to tensors, sharing the arrays' memory.
        reward, worker_reward, separation, live, terminated, worker_terminated = _tensors(
            step.reward, workers.reward, step.separation, live, terminated, reached & active
        )
        info = dict(zip(info, _tensors(*info.values()), strict=True))
        episode = dict(zip(episode, _tensors(*episode.values()), strict=True))
        ends = np.asarray(terminated) | np.asarray(truncated)
        events = worker_info(workers, ends, reached, active)
        events = dict(zip(events, _tensors(*events.values()), strict=True))
        return StepResult(
            reward, worker_reward, terminated, info["timeout"], separation, info, episode, live,
            worker_terminated, events,
        )  # fmt: skip

    def _host_commands(self, live, worker_velocity, worker_override):
        """The step's worker commands: a numpy array when read from the bank alone, else
        the torch world's tensor (``live``: a numpy ``[B]``)."""
        banked = None
        if self._bank_ids and banks_trajectories(self.config, self.human_policy):
            commands, on_bank, chunk = self.bank.commands(
                self._bank_ids, self._host("_bank_chunk"), self._host("_bank_row"),
                self.episodes.sums(NUMPY)["steps"], live, self._host("position"),
                self._host("velocity"), self.human_policy, self.config.time_step,
                (self._host("equipment_position"), self._host("equipment_velocity")),
            )  # fmt: skip
            self._set_host("_bank_chunk", chunk)
            if worker_velocity is None and bool(on_bank.all()):
                return commands
            banked = tuple(_tensors(commands, on_bank))  # the rest runs on tensors
        live = torch.from_numpy(live)
        return self._worker_commands(live, worker_velocity, worker_override, banked)

    # -- observations -----------------------------------------------------------------------
    def robot_observation(self, xp=TORCH, env_ids=None) -> dict:
        """:meth:`CrowdWorld.robot_observation <casn_marl.world.CrowdWorld.robot_observation>`;
        numpy arrays with ``xp`` :data:`~casn_marl.arrays.NUMPY` (the same values, every
        env's)."""
        if xp is TORCH:
            return super().robot_observation(env_ids=env_ids)
        if env_ids is not None:
            raise ValueError("env_ids: the numpy observation is of every env")
        obs = observe_robot(self.state(NUMPY), self._host("zones"), self.config)
        if self.config.robot_action_mask:  # torch-only: the 81 candidates' decoding
            obs["action_mask"] = self.action_mask().numpy()
        return obs

    def worker_observation(self, xp=TORCH) -> dict:
        """:meth:`CrowdWorld.worker_observation <casn_marl.world.CrowdWorld.worker_observation>`;
        numpy arrays with ``xp`` :data:`~casn_marl.arrays.NUMPY` (the same values)."""
        if xp is TORCH:
            return super().worker_observation()
        # The tables on the host, kept as the torch world keeps its own (their inputs'
        # tensors unchanged).
        inputs = (self.goal, self.radius, self.v_pref, self.worker_type, self.active, self.zones)
        state = self.state(NUMPY)
        build = lambda: worker_observation_tables(
            state, self._host("zones"), self.config.humans_see_robot
        )
        own_fixed, mask = self._host_tables.get(inputs, build, (self.config,))
        return observe_workers(state, own_fixed, mask)
