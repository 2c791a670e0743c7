"""The batched, tensor-native crowd world: the one simulator every view is built on.

``B`` environments, each with one robot and up to ``N`` worker slots (an active mask lets
5 and 10 workers share a batch). :class:`CrowdWorld` holds the state
(:class:`~casn_marl.world.state.CrowdWorldState`'s fields, as attributes), asks the human
policy (or the crowd bank) for the workers' commands, and applies the rules of
:mod:`casn_marl.world.rules`; the views (PettingZoo, Gymnasium, TorchRL) only translate.

Environments that finished stay frozen until they are reset.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import torch

from ..actions import action_table
from ..arrays import TORCH
from ..checks import check_device
from ..config import CrowdConfig
from ..geometry import separation_along_step
from ..humans import CROWD_STATE_TENSORS, CrowdState, make_human_policy
from ..metrics import EpisodeAccumulator
from ..scenarios import layout_robot_start, sample_crowd
from .bank import STATELESS_POLICIES, CrowdBank, banked_seeds, banks_trajectories, prefetch_into
from .equipment import advance_equipment, place_equipment, with_absent, without_absent
from .memo import TensorMemo
from .obstacles import (
    obstacles_for,
    set_world_obstacle_kernel,
    world_obstacle_kernel,
    world_obstacles,
)
from .plans import PLAN_FIELDS, plan_width_of, write_plans
from .rules import (
    CollisionSplit,
    Tables,
    advance_waypoints,
    candidate_velocities,
    cap_worker_velocity,
    decode_action,
    observe_robot,
    observe_workers,
    worker_info,
    worker_observation_tables,
    worker_step,
    world_step,
)
from .safety import needs_worker_commands, robot_action_mask
from .state import (
    EPISODE_FIELDS,
    EQUIPMENT_STATE_KEYS,
    OPTIONAL_STATE_FIELDS,
    STATE_FIELDS,
    WORLD_STATE_FIELDS,
    CrowdWorldState,
    WorldState,
)

__all__ = ["CrowdWorld", "StepResult", "OBSTACLE_LAYOUT_KEY"]

#: The ``state_dict`` key of each env's layout (a row of the world's obstacle table),
#: present only in a world with obstacles.
OBSTACLE_LAYOUT_KEY = "obstacle_layout"

# What a step moves, in the envs that are live.
_MOVED = ("robot_position", "robot_velocity", "robot_heading", "position", "velocity", "time")


@dataclass
class StepResult:
    """What one :meth:`CrowdWorld.step` returns; every tensor has leading dim B.

    Attributes:
        reward: ``[B]`` the robot's reward.
        worker_reward: ``[B, N]``.
        terminated: ``[B]`` success or collision.
        truncated: ``[B]`` timeout.
        separation: ``[B, N]`` per-worker separation along the step (inf when inactive).
        info: per-step metrics: ``min_separation [B]``, ``violation [B, 3]``,
            ``violation_separation [B, 3]``, ``event [B]``, ``collision``, ``success``,
            ``timeout`` ``[B]``, the collision split ``collision_worker / _equipment /
            _obstacle`` and the equipment zone's ``violation_equipment``,
            ``violation_separation_equipment`` ``[B]``
            (:data:`~casn_marl.world.equipment.EQUIPMENT_INFO_KEYS`).
        episode: per-episode entries (:data:`~casn_marl.metrics.EPISODE_KEYS`, and with
            equipment :data:`~casn_marl.metrics.EQUIPMENT_EPISODE_KEYS`) as of this step;
            meaningful where ``done``.
        live: ``[B]`` envs that actually stepped (those already done did not).
        worker_terminated: ``[B, N]`` bool, each worker at its goal (its own end under
            ``config.episode_end="workers"``; never for inactive slots).
        worker_info: per-step ``[B, N]`` bool worker events: ``at_goal``, ``arrived``
            (first arrival), ``collision_worker / _robot / _equipment`` (WORKER_EVENT_KEYS),
            ``ended`` (:func:`~casn_marl.world.rules.worker_info`).
    """

    reward: torch.Tensor
    worker_reward: torch.Tensor
    terminated: torch.Tensor
    truncated: torch.Tensor
    separation: torch.Tensor
    info: dict
    episode: dict
    live: torch.Tensor
    worker_terminated: torch.Tensor | None = None
    worker_info: dict | None = None

    @property
    def done(self) -> torch.Tensor:
        return self.terminated | self.truncated


def ended(reached, active, collision, success, timeout, live, config) -> tuple:
    """``(terminated [B], truncated [B])`` of a step from its outcome: CrowdNav's rule (the
    robot's collision or success, the timeout), or with ``config.episode_end="workers"``
    every active worker at its goal (``reached``, after the step), else the timeout."""
    if config.episode_end == "robot":
        return collision | success, timeout
    terminated = (reached | ~active).all(-1) & live
    return terminated, timeout & ~terminated


def _check_torch(xp) -> None:
    if xp is not TORCH:
        raise ValueError(
            "xp: a CrowdWorld computes on torch; numpy arrays come from a HostCrowdWorld "
            "(casn_marl.world.host)"
        )


def _env_ids_and_seeds(seeds, env_ids, batch_size: int, device) -> tuple:
    """``(env_ids [E], seeds [E])`` int64 of a reset, checked (default: every env)."""
    if env_ids is None:
        env_ids = torch.arange(batch_size, device=device)
    env_ids = torch.as_tensor(env_ids, device=device).to(torch.int64).reshape(-1)
    seeds = torch.as_tensor(seeds, device=device).to(torch.int64).reshape(-1)
    if seeds.numel() == 1 and env_ids.numel() != 1:
        raise ValueError("seeds: give one seed per reset environment")
    if seeds.shape != env_ids.shape:
        raise ValueError(f"seeds: expected shape {list(env_ids.shape)}, got {list(seeds.shape)}")
    if env_ids.numel() and (int(env_ids.min()) < 0 or int(env_ids.max()) >= batch_size):
        raise ValueError(f"env_ids: indices must lie in [0, {batch_size})")
    return env_ids, seeds


def _worker_counts(n_humans, env_ids, config, max_humans: int):
    """A reset's ``n_humans`` as ``[E]`` int64 (or None), checked, and its ``config``'s
    worker slots checked against the world's ``max_humans``."""
    if n_humans is not None:
        n_humans = torch.as_tensor(n_humans, device=env_ids.device).to(torch.int64)
        n_humans = n_humans.expand(env_ids.shape)
        if env_ids.numel() and (int(n_humans.max()) > max_humans or int(n_humans.min()) < 0):
            raise ValueError(f"n_humans: counts must lie in [0, max_humans={max_humans}]")
    if config.max_humans != max_humans:
        raise ValueError(
            f"config: max_humans={config.max_humans}, this world has {max_humans} worker slots"
        )
    return n_humans


def collision_keys(collisions: CollisionSplit) -> dict:
    """The step info and episode entries ``collision_worker / _equipment / _obstacle``."""
    return {f"collision_{k}": v for k, v in zip(CollisionSplit._fields, collisions, strict=True)}


def _bank_commands(world, live) -> tuple[torch.Tensor, torch.Tensor]:
    """``(commands [B, N, 2], on_bank [B])`` the bank's commands of this step
    (:meth:`CrowdBank.commands <casn_marl.world.bank.CrowdBank.commands>`)."""
    commands, on_bank, world._bank_chunk = world.bank.commands(
        world._bank_ids, world._bank_chunk, world._bank_row, world.episodes.sums()["steps"],
        live, world.position, world.velocity, world.human_policy, world.config.time_step,
        (world.equipment_position, world.equipment_velocity),
    )  # fmt: skip
    return commands, on_bank


def _policy_rows(world, skip: torch.Tensor | None) -> torch.Tensor:
    """The human policy's ``[B, N, 2]`` velocities, computed only for the envs not in
    ``skip [B]`` (zeros there); exact for the policies the bank admits, whose rows are
    independent of each other."""
    if skip is None or not bool(skip.any()):
        return world.policy_actions()
    rows = (~skip).nonzero().squeeze(1)
    out = torch.zeros_like(world.velocity)
    if rows.numel():
        state = world.crowd_state()
        sub = {k: getattr(state, k)[rows] for k in CROWD_STATE_TENSORS}
        if world.obstacles is not None:
            sub["obstacles"], sub["polygons"] = world.obstacles.rows(rows)
        sub = replace(state, **sub)
        out[rows] = world.human_policy(sub).to(dtype=world.dtype, device=world.device)
    return out


class CrowdWorld:
    """B environments of one robot and up to N workers, stepped as tensors.

    Args:
        config: a :class:`~casn_marl.config.CrowdConfig` (or keyword overrides).
        batch_size: B.
        device: torch device of every tensor.
        dtype: floating dtype of the world.
        human_policy: a registered name, a :class:`~casn_marl.humans.HumanPolicy`, a
            callable, a TensorDict module, or None (all worker actions explicit).
        layouts: other layouts a reset's ``config`` (a stage) may bring; where any has
            obstacles, each env keeps its own (:attr:`obstacles`); the most vehicles set
            the equipment slots. Views (fixed specs) give them all (a later one adds parts).

    The state tensors are public attributes, one per field of
    :class:`~casn_marl.world.state.CrowdWorldState`: ``robot_position [B, 2]``,
    ``robot_velocity [B, 2]``, ``robot_goal [B, 2]``, ``robot_heading [B]``,
    ``robot_radius [B]``, ``position/velocity/goal [B, N, 2]``, ``radius/v_pref [B, N]``,
    ``worker_type [B, N]``, ``active/static/reached [B, N]``, ``time [B]``, ``done [B]``,
    ``seed [B]``, ``needs_reset [B]``, and the workers' plans ``waypoints [B, N, W, 2]``,
    ``waypoint_count/waypoint_index [B, N]``, ``waypoint_loop [B, N]``
    (:mod:`casn_marl.world.plans`). The constant tables are ``zones``,
    ``reward_zones``, ``discomfort_factor`` and ``actions`` (:class:`~casn_marl.world.rules.Tables`).
    ``obstacles``: the envs' :class:`~casn_marl.world.obstacles.WorldObstacles` (or None).
    """

    #: Whether :meth:`step` runs on numpy views: never here; see
    #: :class:`~casn_marl.world.host.HostCrowdWorld`.
    host_step = False

    def __init__(
        self,
        config: CrowdConfig | None = None,
        batch_size: int = 1,
        *,
        device="cpu",
        dtype=torch.float32,
        human_policy="orca",
        layouts=(),
        **overrides,
    ):
        if config is None:
            config = CrowdConfig.from_kwargs(**overrides)
        elif overrides:
            config = config.replace(**overrides)
        if not isinstance(batch_size, int) or batch_size < 1:
            raise ValueError(f"batch_size: expected a positive int, got {batch_size!r}")
        config.check_batch("batch_size", batch_size)
        self.config = config
        self.batch_size = batch_size
        self.device = check_device("device", device)
        self.dtype = dtype
        self.human_policy = make_human_policy(human_policy, config)
        f = dict(dtype=dtype, device=self.device)
        self.zones = torch.tensor(config.zones, **f)
        self.reward_zones = (
            self.zones if config.reward == "casn" else torch.full((3,), config.uniform_zone, **f)
        )
        self.discomfort_factor = torch.tensor(config.discomfort_factor, **f)
        self.actions = action_table(config.kinematics, config.robot_v_pref, **f)
        self.obstacles = world_obstacles(config, layouts, batch_size, dtype, self.device)
        initial = CrowdWorldState.allocate(
            batch_size, config, dtype, self.device, plan_width_of(config), layouts
        )
        for k in STATE_FIELDS:
            setattr(self, k, getattr(initial, k))
        self._plans = False  # whether some worker may follow a plan (world/plans.py)
        self.episodes = EpisodeAccumulator(
            batch_size, self.device, dtype, config.gamma ** (config.time_step * config.robot_v_pref)
        )
        #: Prefetched crowds (:meth:`prefetch`), None until a view prefetches.
        self.bank: CrowdBank | None = None
        # Each env's banked crowd: chunk id (-1: live policy) and row in that chunk.
        self._bank_chunk = torch.full((batch_size,), -1, dtype=torch.int64, device=self.device)
        self._bank_row = torch.zeros(batch_size, dtype=torch.int64, device=self.device)
        self._bank_ids: set[int] = set()
        # The policy's answer, reused until the state changes (see policy_actions).
        self._policy_memo = TensorMemo(guard_result=True)
        self._worker_tables = TensorMemo()  # see worker_observation

    # -- reset ------------------------------------------------------------------------------
    def reset(self, seeds, env_ids=None, n_humans=None, *, config: CrowdConfig | None = None):
        """Start new episodes.

        Args:
            seeds: ``[E]`` episode seeds (an int for one env); each seed fixes its crowd.
            env_ids: ``[E]`` indices of the envs to reset (default: all B).
            n_humans: ``[E]`` worker counts, or None to draw from ``config.n_humans``.
            config: the config these episodes start from (their crowd and the robot's
                start), e.g. a curriculum stage's; default the world's. The world's own
                config still governs every step.
        """
        config = self.config if config is None else config
        env_ids, seeds = _env_ids_and_seeds(seeds, env_ids, self.batch_size, self.device)
        n_humans = _worker_counts(n_humans, env_ids, config, self.config.max_humans)
        if self.bank is None:
            crowd, banked = sample_crowd(config, seeds, n_humans, dtype=self.dtype), None
        else:
            crowd, banked = self.bank.take(config, seeds, n_humans, self.dtype)
        self._start(seeds, env_ids, crowd, banked, config=config)

    def reset_with_crowds(self, crowds, seeds, env_ids=None) -> None:
        """Start episodes from given crowds instead of sampled ones.

        Args:
            crowds: ``E`` crowd dicts (see :func:`~casn_marl.scenarios.given_crowds`,
                which validates them, naming the crowd's index and the field).
            seeds: ``[E]`` episode seeds (reported, and drawing absent worker types).
            env_ids: ``[E]`` envs to reset (default: all B).
        """
        from ..scenarios import crowd_sizes, given_crowds

        env_ids, seeds = _env_ids_and_seeds(seeds, env_ids, self.batch_size, self.device)
        if len(crowd_sizes(crowds)) != env_ids.numel():  # a list first, then its length
            raise ValueError(f"crowds: expected {env_ids.numel()} crowds, got {len(crowds)}")
        crowd, robot = given_crowds(self.config, list(crowds), seeds, dtype=self.dtype)
        live = None if self.bank is None else (torch.full_like(seeds, -1), seeds * 0)
        self._start(seeds, env_ids, crowd, live, robot)

    def _start(self, seeds, env_ids, crowd, banked, robot=None, config=None) -> None:
        """Write the starts of ``env_ids`` ``[E]``: ``crowd``, and ``robot`` (a
        :class:`~casn_marl.scenarios.RobotStart`, or None for ``config``'s robot: its
        ``robot_start`` and ``robot_goal``, or on a site its layout's, by seed);
        ``banked``: each env's ``(chunk id [E], row [E])`` in the bank, or None."""
        cfg = self.config if config is None else config
        kept = self._policy_memo.peek(self._policy_inputs(), self._policy_of())
        obstacles = self.obstacles
        if robot is None and cfg.layout != "open":  # a site places the robot by seed
            robot = layout_robot_start(cfg, seeds, self.dtype)
        for k in ("position", "goal", "radius", "v_pref", "worker_type", "active", "static"):
            getattr(self, k)[env_ids] = getattr(crowd, k)
        self.velocity[env_ids] = 0
        self.reached[env_ids] = False
        self._plans = write_plans(self, env_ids, crowd)
        if robot is None:
            f = dict(dtype=self.dtype, device=self.device)
            self.robot_position[env_ids] = torch.tensor(cfg.robot_start, **f)
            self.robot_goal[env_ids] = torch.tensor(cfg.robot_goal, **f)
            self.robot_radius[env_ids] = cfg.robot_radius
            self.robot_v_pref[env_ids] = cfg.robot_v_pref
        else:
            self.robot_position[env_ids] = robot.position
            self.robot_goal[env_ids] = robot.goal
            self.robot_radius[env_ids] = robot.radius
            self.robot_v_pref[env_ids] = robot.v_pref
        self.robot_velocity[env_ids] = 0
        self.robot_heading[env_ids] = torch.pi / 2
        self.time[env_ids] = 0
        place_equipment(self, env_ids, seeds, cfg)
        self.done[env_ids] = False
        self.needs_reset[env_ids] = False
        self.seed[env_ids] = seeds
        self.episodes.reset(env_ids)
        self.obstacles = obstacles_for(self, cfg)
        if self.obstacles is not None:  # each env its episode's layout's obstacles
            self.obstacles.write(env_ids, cfg.layout)
        if self.bank is not None:
            self._bank_chunk[env_ids], self._bank_row[env_ids] = banked
            self._bank_ids = set(self._bank_chunk.unique().tolist()) - {-1}
        if self.human_policy is not None:
            self.human_policy.reset(self.crowd_state(), env_ids)
        # The other envs' answers stand (each env's crowd is its own), unless the reset
        # brought the world's first obstacles.
        if kept is not None and self.obstacles is obstacles:
            reset = torch.zeros_like(self.done).index_fill_(0, env_ids, True)
            kept = torch.where(reset[:, None, None], _policy_rows(self, ~reset), kept)
            self._policy_memo.put(self._policy_inputs(), kept, self._policy_of())

    def prefetch(self, seeds, n_humans=None, *, simulate: bool = True) -> None:
        """Prepare the crowds of episodes to come, in one batch.

        Their starts are sampled now; where the crowd is a pure function of the seed (it
        does not see the robot and follows a stateless built-in policy, see
        :mod:`casn_marl.world.bank`) their trajectories are simulated ahead too, block by
        block as the episodes reach them. A later :meth:`reset` with one of these seeds
        (and the same config and counts) then takes its crowd from the bank, and
        :meth:`step` its worker velocities: the same bits as the live policy, at the cost
        of a large batch.

        Args:
            seeds: ``[K]`` episode seeds.
            n_humans: ``[K]`` worker counts, or None to draw them from the seeds (as
                :meth:`reset` does without counts).
            simulate: also bank the trajectories where exact (False: the starts only,
                for batches large enough that the live policy is as cheap per env).
        """
        prefetch_into(self, seeds, n_humans, simulate)

    def prefetched(self, seeds, n_humans=None) -> torch.Tensor:
        """``[E]`` bool: whether :meth:`reset` would take these seeds' crowds from the bank."""
        return banked_seeds(self, seeds, n_humans)

    # -- checkpoints ------------------------------------------------------------------------
    def state_dict(self) -> dict[str, torch.Tensor]:
        """Every state tensor (copies; :data:`~casn_marl.world.state.STATE_FIELDS`) and the
        episode sums (``episode.<name>``), for checkpoints; the plans where there is room
        (W > 0), the equipment's where it has slots: open keeps older checkpoints' keys."""
        skip = () if self.waypoints.shape[2] else PLAN_FIELDS
        state = {k: getattr(self, k).clone() for k in STATE_FIELDS if k not in skip}
        state.update({f"episode.{k}": getattr(self.episodes, k).clone() for k in EPISODE_FIELDS})
        if self.obstacles is not None:  # each env's layout, a row of the obstacle table
            state[OBSTACLE_LAYOUT_KEY] = self.obstacles.index.clone()
        return without_absent(self, state, EQUIPMENT_STATE_KEYS)

    def load_state_dict(self, state: dict[str, torch.Tensor]) -> None:
        """Restore :meth:`state_dict`; shapes must match this world's ``[B, N]``. Every
        entry is checked before any is written.

        A stateful human policy (``rvo2``) is reset for every env, since its own
        simulators are not part of the state.
        """
        owners = [(k, k, self) for k in STATE_FIELDS]
        owners += [(f"episode.{k}", k, self.episodes) for k in EPISODE_FIELDS]
        state = with_absent(self, state, owners)  # saved before the equipment: none to load
        # Fields an older state_dict lacks load at their initial values; plans of any W.
        state = {k: torch.zeros_like(getattr(self, k)) for k in OPTIONAL_STATE_FIELDS} | dict(state)
        for key, name, owner in owners:
            if key not in state:
                raise ValueError(f"state_dict: missing {key!r}")
            cur, new = getattr(owner, name), state[key]
            need = list(cur.shape)
            if key == "waypoints" and isinstance(new, torch.Tensor) and new.dim() == 4:
                need[2] = new.shape[2]  # plans of any length
            if not isinstance(new, torch.Tensor) or list(new.shape) != need:
                shape = list(new.shape) if isinstance(new, torch.Tensor) else type(new).__name__
                raise ValueError(f"state_dict: {key} has shape {shape}, this world needs {need}")
        if self.obstacles is not None:  # checked before anything is written
            layout_index = self.obstacles.checked_index(state.get(OBSTACLE_LAYOUT_KEY))
        for key, name, owner in owners:
            cur = getattr(owner, name)
            setattr(owner, name, state[key].to(device=cur.device, dtype=cur.dtype).clone())
        self._plans = bool(self.waypoint_count.any())
        self.episodes.equipment = self.equipment_radius.shape[1] > 0  # as a reset sets it
        if self.obstacles is not None:
            self.obstacles.load_index(layout_index)
        self._bank_chunk.fill_(-1)  # restored episodes move by the live policy
        self._bank_ids = set()
        if self.human_policy is not None:
            self.human_policy.reset(
                self.crowd_state(), torch.arange(self.batch_size, device=self.device)
            )

    # -- views of the state ---------------------------------------------------------------
    # Its doc is the getter's.
    obstacle_kernel = property(world_obstacle_kernel, set_world_obstacle_kernel)

    @property
    def tables(self) -> Tables:
        """The constant :class:`~casn_marl.world.rules.Tables` the rules read."""
        return Tables(self.actions, self.reward_zones, self.discomfort_factor, self.zones)

    def state(self, xp=TORCH) -> WorldState:
        """The :class:`~casn_marl.world.state.WorldState` the rules read, ``[B]`` leading
        dims: references to the tensors (``xp``: torch only; see
        :class:`~casn_marl.world.host.HostCrowdWorld` for numpy views)."""
        _check_torch(xp)
        obstacles = self.obstacles and self.obstacles.view(self.obstacle_kernel)  # or None
        return WorldState(*map(self.__getattribute__, WORLD_STATE_FIELDS), obstacles=obstacles)

    def crowd_state(self) -> CrowdState:
        """The :class:`~casn_marl.humans.CrowdState` human policies read."""
        return CrowdState(
            **{k: getattr(self, k) for k in CROWD_STATE_TENSORS},  # the equipment's too
            robot_visible=self.config.humans_see_robot,
            time_step=self.config.time_step,
            config=self.config,
            **({} if self.obstacles is None else self.obstacles.crowd_fields()),
        )

    def separation_now(self, env_ids: torch.Tensor | None = None) -> torch.Tensor:
        """``[E, N]`` each worker's current surface-to-surface distance from the robot
        (inf for inactive slots): the separation before any step, at a reset.

        Args:
            env_ids: ``[E]`` the envs (default: all B).
        """
        pick = slice(None) if env_ids is None else env_ids
        robot, position = self.robot_position[pick], self.position[pick]
        separation = separation_along_step(
            robot,
            torch.zeros_like(robot),
            self.robot_radius[pick],
            position,
            torch.zeros_like(position),
            self.radius[pick],
            self.config.time_step,
        )
        return torch.where(self.active[pick], separation, float("inf"))

    def worker_zone(self) -> torch.Tensor:
        """``[B, N]`` each worker's work-zone radius (Table 1 by type)."""
        return self.zones[self.worker_type]

    # -- actions ----------------------------------------------------------------------------
    def decode_robot_action(self, action: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Robot velocity ``[B, 2]`` and heading ``[B]`` from an action; see
        :func:`~casn_marl.world.rules.decode_action`."""
        return decode_action(action, self.state(), self.actions, self.config)

    def candidate_actions(self) -> tuple[torch.Tensor, torch.Tensor]:
        """World velocity ``[B, A, 2]`` and heading ``[B, A]`` of every discrete action.

        The one decoding of the 81 actions that the lookahead and the ORCA demonstrator
        share with :meth:`step`.
        """
        return candidate_velocities(self.state(), self.actions, self.config)

    def policy_actions(self) -> torch.Tensor:
        """``[B, N, 2]`` worker commands from the human policy (zeros without one).

        A stateless built-in policy's answer is a function of the state alone, so it is
        kept until the state changes (:class:`~casn_marl.world.memo.TensorMemo`): the step
        that follows a SARL lookahead reuses the lookahead's call instead of running ORCA a
        second time.
        """
        if self.human_policy is None:
            return torch.zeros_like(self.velocity)
        if type(self.human_policy) not in STATELESS_POLICIES:
            return self._call_policy()
        return self._policy_memo.get(self._policy_inputs(), self._call_policy, self._policy_of())

    def _policy_inputs(self) -> list:  # the memo's key: the crowd, and each env's layout
        inputs = [getattr(self, k) for k in CROWD_STATE_TENSORS]
        return inputs + ([] if self.obstacles is None else [self.obstacles.index])

    def _policy_of(self) -> tuple:
        return (self.human_policy, self.config, self.obstacles)

    def _call_policy(self) -> torch.Tensor:
        v = self.human_policy(self.crowd_state())
        if v.shape != self.velocity.shape:
            raise ValueError(
                f"human_policy: expected velocities of shape "
                f"{list(self.velocity.shape)}, got {list(v.shape)}"
            )
        return v.to(dtype=self.dtype, device=self.device)

    def clip_worker_velocity(self, v: torch.Tensor) -> torch.Tensor:
        """Cap worker commands ``[B, N, 2]`` at v_pref; static and inactive ones are 0
        (:func:`~casn_marl.world.rules.cap_worker_velocity`)."""
        return cap_worker_velocity(v, self.v_pref, self.static, self.active)

    def worker_commands(self) -> torch.Tensor:
        """``[B, N, 2]`` the capped commands the workers take in the next :meth:`step`
        without explicit actions: the bank's where the env plays a banked crowd, else the
        human policy's (kept for that step, see :meth:`policy_actions`)."""
        return self._worker_commands(~self.done, None, None)

    def _worker_commands(self, live, worker_velocity, worker_override, banked=None):
        """``[B, N, 2]`` capped worker velocities of this step: explicit ones where given,
        else the human policy's, read from the bank for envs that play a banked crowd.
        ``banked``: the bank's ``(commands, on_bank)`` if already read."""
        # The policy or config may have been swapped since the prefetch: then live.
        if banked is None and self._bank_ids and banks_trajectories(self.config, self.human_policy):
            banked = _bank_commands(self, live)
            if worker_velocity is None and bool(banked[1].all()):
                return banked[0]
        banked, on_bank = (None, None) if banked is None else banked
        if worker_velocity is None:
            command = self.clip_worker_velocity(_policy_rows(self, on_bank))
        else:
            override = torch.ones_like(self.active) if worker_override is None else worker_override
            if on_bank is not None:  # explicit actions take an env off its banked crowd
                touched = override.any(dim=1)
                on_bank = on_bank & ~touched
                self._bank_chunk = torch.where(touched, -1, self._bank_chunk)
            if bool(override.all()):
                command = worker_velocity.to(self.dtype)
            else:
                command = torch.where(
                    override[..., None], worker_velocity.to(self.dtype), _policy_rows(self, on_bank)
                )
            command = self.clip_worker_velocity(command)
        if on_bank is not None:
            command = torch.where(on_bank[:, None, None], banked, command)
        return command

    # -- the step ---------------------------------------------------------------------------
    def step(
        self,
        robot_action: torch.Tensor,
        worker_velocity: torch.Tensor | None = None,
        worker_override: torch.Tensor | None = None,
    ) -> StepResult:
        """Advance every live environment by one ``time_step``.

        Args:
            robot_action: ``[B]`` discrete indices or ``[B, 2]`` continuous commands.
            worker_velocity: ``[B, N, 2]`` explicit worker velocities, or None.
            worker_override: ``[B, N]`` bool, which workers take ``worker_velocity``
                instead of the human policy (default: all, when velocities are given).

        Returns:
            A :class:`StepResult`.
        """
        if bool(self.needs_reset.any()):
            missing = self.needs_reset.nonzero().squeeze(1).tolist()
            raise RuntimeError(f"step() before reset() for env(s) {missing[:8]}")
        live = ~self.done
        # Usually every env is live (views reset finished ones): then nothing is masked.
        all_live = bool(live.all())
        command = self._worker_commands(live, worker_velocity, worker_override)
        if self.config.episode_end == "workers":  # a worker done at its goal stands there
            command = torch.where(self.reached[..., None], 0.0, command)
        before = self.state()
        step, metrics = world_step(before, robot_action, command, self.tables, self.config)
        timeout, collision, success = step.outcome
        collisions = step.collisions
        reward = step.reward
        if not all_live:  # finished envs stay frozen until reset, and report nothing
            collision, success, timeout = collision & live, success & live, timeout & live
            collisions = CollisionSplit(*(c & live for c in collisions))
            reward = torch.where(live, reward, 0.0)
        for k in _MOVED:
            new = getattr(step.next, k)
            if not all_live:
                new = torch.where(live.view(-1, *(1,) * (new.dim() - 1)), new, getattr(self, k))
            setattr(self, k, new)
        advance_equipment(self)  # the vehicles' exact point of their loop, by the time
        final = None
        if self._plans:  # workers at a point of their plan take the next one
            goal, index, final, moved = advance_waypoints(
                self.position, self.radius, self.goal, self.waypoints, self.waypoint_count,
                self.waypoint_index, self.waypoint_loop, live,
            )  # fmt: skip
            if bool(moved.any()):  # else the goals keep their tensor (and the memos)
                self.goal, self.waypoint_index = goal, index
        workers = worker_step(
            before, self.position, self.velocity, step.separation, self.reached, live,
            self.config, final,
        )  # fmt: skip
        self.reached |= workers.at_goal
        terminated, truncated = ended(
            self.reached, self.active, collision, success, timeout, live, self.config
        )
        info, episode = self._account(reward, metrics, collision, success, truncated, live, collisions)  # fmt: skip
        self.done = self.done | terminated | truncated
        return StepResult(
            reward, workers.reward, terminated, truncated, step.separation, info, episode, live,
            self.reached & self.active,
            worker_info(workers, terminated | truncated, self.reached, self.active),
        )  # fmt: skip

    def _account(
        self, reward, metrics, collision, success, timeout, live, collisions
    ) -> tuple[dict, dict]:
        """Add a step to the episode sums: ``(info, episode)`` of :class:`StepResult`
        (``collisions``: the step's :class:`~casn_marl.world.rules.CollisionSplit`)."""
        self.episodes.add(reward, metrics, live)
        split, dt = collision_keys(collisions), self.config.time_step
        info = dict(metrics, collision=collision, success=success, timeout=timeout, **split)
        return info, self.episodes.episode(success, collision, timeout, dt, split)

    # -- observations -----------------------------------------------------------------------
    def robot_observation(self, xp=TORCH, env_ids=None) -> dict:
        """The robot's observation of every env (:func:`~casn_marl.world.rules.observe_robot`;
        ``xp``: torch only here), with ``action_mask [B, 81]`` under ``robot_action_mask``;
        ``env_ids [E]``: of those envs only (``[E, ...]``, the same bits as their rows)."""
        state = self.state(xp) if env_ids is None else self.state(xp).rows(env_ids)
        obs = observe_robot(state, self.zones, self.config)
        if self.config.robot_action_mask:
            obs["action_mask"] = self.action_mask(env_ids)
        return obs

    def action_mask(self, env_ids=None) -> torch.Tensor:
        """``[B, 81]`` bool (``[E, 81]`` of ``env_ids``): the robot's allowed actions by
        the config's ``robot_action_mask*`` keys (:func:`~casn_marl.world.safety.robot_action_mask`)."""
        (v, heading), state, cfg = self.candidate_actions(), self.state(), self.config
        coming = self.worker_commands() if needs_worker_commands(cfg) else None
        if env_ids is not None:
            v, heading, state = v[env_ids], heading[env_ids], state.rows(env_ids)
            coming = None if coming is None else coming[env_ids]
        return robot_action_mask(state, v, heading, self.actions, self.zones, cfg, coming)

    def worker_observation(self, xp=TORCH) -> dict:
        """Each worker's own full state and what it sees of the others
        (:func:`~casn_marl.world.rules.observe_workers`; ``xp``: torch only here): ``own
        [B, N, 12]``, ``others [B, N, N + 1, 5]``, ``others_mask [B, N, N + 1]``."""
        state = self.state(xp)
        return observe_workers(state, *self._worker_observation_tables())

    def _worker_observation_tables(self) -> tuple[torch.Tensor, torch.Tensor]:
        """:func:`~casn_marl.world.rules.worker_observation_tables`, kept while the
        tensors it reads are unchanged (:class:`~casn_marl.world.memo.TensorMemo`)."""
        inputs = (self.goal, self.radius, self.v_pref, self.worker_type, self.active, self.zones)
        build = lambda: worker_observation_tables(
            self.state(), self.zones, self.config.humans_see_robot
        )
        return self._worker_tables.get(inputs, build, (self.config,))
