"""The batched, tensor-native crowd world: the one simulator every view is built on.

``B`` environments, each with one robot and up to ``N`` worker slots (an active mask lets
5 and 10 workers share a batch). The world step, the separations, the metrics and the
reward live here, once; the PettingZoo and TorchRL environments only translate.

The step follows CrowdNav's ``CrowdSim.step``:

1. the workers' commands come from the human policy (or from explicit actions);
2. separations are the closest approach along the step, using the workers' *current*
   velocities and the robot's command (:func:`~casn_marl.geometry.separation_along_step`);
3. success is the robot's new position within its radius of the goal;
4. outcomes take precedence timeout > collision > success > violation (CrowdNav times
   out once ``time >= time_limit - timeout_margin``, i.e. at 24 s by default);
5. everyone moves; a worker that reached its goal keeps running its policy there.

Steps 2-5 are :func:`transition`, a pure function of a :class:`WorldState` with free
leading dims: the world's step calls it with ``[B]``, and the SARL lookahead
(:mod:`casn_marl.algorithms.sarl`) with ``[B, A]`` over the 81 candidate actions.

Environments that finished stay frozen until they are reset.
"""

from __future__ import annotations

import math
import operator
from dataclasses import dataclass
from typing import NamedTuple

import torch

from .actions import action_table, robot_velocity
from .arrays import NUMPY, TORCH, host_memo, namespace
from .bank import (
    STATELESS_POLICIES,
    CrowdBank,
    banks_trajectories,
    clip_worker_velocity,
    pack_crowd,
    unpack_crowd,
)
from .config import CrowdConfig
from .geometry import separation_along_step
from .humans import CROWD_STATE_TENSORS, CrowdState, make_human_policy
from .metrics import EpisodeAccumulator, step_metrics
from .scenarios import sample_crowd

__all__ = [
    "CrowdWorld",
    "StepResult",
    "WorldState",
    "Outcome",
    "Transition",
    "transition",
    "robot_reward",
    "robot_observation",
    "step_outcomes",
    "ROBOT_STATE_DIM",
    "WORKER_OWN_COLUMNS",
    "read_worker_own",
    "worker_row_dim",
    "WORKER_OWN_DIM",
    "WORKER_OTHER_DIM",
]

#: The robot's own state: distance to goal, v_pref, heading, radius, vx, vy (goal frame).
ROBOT_STATE_DIM = 6
#: The columns of a worker's own row (``worker_observation()["own"]``), written by
#: :meth:`CrowdWorld.worker_observation` and read back by :func:`read_worker_own`.
WORKER_OWN_COLUMNS = {
    "position": slice(0, 2),
    "velocity": slice(2, 4),
    "goal": slice(4, 6),
    "radius": slice(6, 7),
    "v_pref": slice(7, 8),
    "type_one_hot": slice(8, 11),
    "zone": slice(11, 12),
}
#: A worker's own state: px, py, vx, vy, gx, gy, radius, v_pref, type one-hot (3), zone.
WORKER_OWN_DIM = 12
#: What a worker sees of another agent: px, py, vx, vy, radius.
WORKER_OTHER_DIM = 5


def read_worker_own(own: torch.Tensor) -> dict[str, torch.Tensor]:
    """The fields of workers' own rows ``[..., 12]`` (:data:`WORKER_OWN_COLUMNS`):
    ``position, velocity, goal [..., 2]``, ``radius, v_pref, zone [...]`` and
    ``worker_type [...]`` int64 (from the one-hot)."""
    col = {k: own[..., c] for k, c in WORKER_OWN_COLUMNS.items()}
    for k in ("radius", "v_pref", "zone"):
        col[k] = col[k][..., 0]
    col["worker_type"] = col.pop("type_one_hot").argmax(-1)
    return col


def worker_row_dim(observe_worker_type: bool) -> int:
    """Columns of the robot's per-worker rows: px, py, vx, vy, r, distance, r + r_h,
    and, when the type is observed, its one-hot (3) and zone radius."""
    return 7 + (4 if observe_worker_type else 0)


@dataclass(frozen=True, slots=True)
class WorldState:
    """The world's state as one object: what the rules read (references, not copies).

    Leading dims ``[...]`` are free and broadcast: ``[B]`` for the world
    (:meth:`CrowdWorld.state`); in the SARL lookahead the robot's fields are ``[B, A]``,
    one per candidate action, and the workers' ``[B, 1]`` (:meth:`unsqueeze`).

    A plain dataclass, not a tensorclass: one is built every step, so it must cost
    nothing (here a tensorclass took 28 us to build and 1.4 us per field read, this 1 us
    and 30 ns), and its fields broadcast instead of sharing one batch size.

    Attributes:
        robot_position, robot_velocity, robot_goal: ``[..., 2]``.
        robot_heading, robot_radius, robot_v_pref: ``[...]``.
        position, velocity, goal: ``[..., N, 2]`` workers.
        radius, v_pref: ``[..., N]``.
        worker_type: ``[..., N]`` int64 :class:`~casn_marl.worker_types.WorkerType`.
        active: ``[..., N]`` bool; inactive slots take no part in any rule.
        time: ``[...]`` seconds elapsed in the episode.
    """

    robot_position: torch.Tensor
    robot_velocity: torch.Tensor
    robot_goal: torch.Tensor
    robot_heading: torch.Tensor
    robot_radius: torch.Tensor
    robot_v_pref: torch.Tensor
    position: torch.Tensor
    velocity: torch.Tensor
    goal: torch.Tensor
    radius: torch.Tensor
    v_pref: torch.Tensor
    worker_type: torch.Tensor
    active: torch.Tensor
    time: torch.Tensor

    def unsqueeze(self, dim: int) -> WorldState:
        """Every field with a new leading dim of size 1 at ``dim`` (``0 <= dim <=`` the
        number of leading dims), e.g. ``[B] -> [B, 1]`` to broadcast against candidates."""
        return WorldState(*(getattr(self, k).unsqueeze(dim) for k in self.__slots__))


class Outcome(NamedTuple):
    """A step's outcome, each ``[...]`` bool, mutually exclusive (CrowdNav's precedence
    timeout > collision > success)."""

    timeout: torch.Tensor
    collision: torch.Tensor
    success: torch.Tensor


def step_outcomes(
    state: WorldState, separation, new_robot_position, config: CrowdConfig
) -> Outcome:
    """CrowdNav's outcome of a step, with its precedence timeout > collision > success.

    CrowdNav times out once ``time >= time_limit - timeout_margin``.

    Args:
        state: the state before the step (its time, robot goal and radius).
        separation: ``[..., N]`` separations along the step (inf for inactive slots).
        new_robot_position: ``[..., 2]``.
        config: time limit and CrowdNav's timeout margin.

    Returns:
        An :class:`Outcome`, each entry with the broadcast leading dims ``[...]``.
    """
    xp = namespace(separation)
    timeout = state.time >= config.time_limit - config.timeout_margin - 1e-6
    collision = xp.any(separation < 0, -1) & ~timeout
    timeout = xp.expand(timeout, collision.shape)
    distance = xp.norm(new_robot_position - state.robot_goal)
    at_goal = distance < state.robot_radius
    return Outcome(timeout, collision, at_goal & ~timeout & ~collision)


def robot_reward(
    state: WorldState,
    separation,
    outcome: Outcome,
    config: CrowdConfig,
    reward_zones,
    discomfort_factor,
) -> torch.Tensor:
    """Eq. 4 of the paper, with CrowdNav's precedence; the one reward implementation.

    +``success_reward`` on success, ``collision_penalty`` on collision, 0 on timeout, else
    ``f_type * (d_min - zone) * time_step`` over the violated workers, aggregated by
    ``config.aggregation`` ("worst": the most negative one; "sum").

    Args:
        state: the state before the step (its worker types and active slots).
        separation: ``[..., N]`` separations (e.g. ``[B, A, N]`` for the 81 candidate
            actions of a lookahead).
        outcome: the step's :class:`Outcome`, ``[...]``.
        config: the :class:`~casn_marl.config.CrowdConfig`.
        reward_zones: ``[3]`` zone per type used by the reward (per-type, or uniform).
        discomfort_factor: ``[3]`` f per type.

    Returns:
        ``[...]`` rewards.
    """
    xp = namespace(separation)
    zone = reward_zones[state.worker_type]
    factor = discomfort_factor[state.worker_type]
    violated = state.active & (separation < zone)
    penalty = xp.where(violated, factor * (separation - zone) * config.time_step, 0.0)
    if penalty.shape[-1] == 0:
        discomfort = xp.sum(penalty, -1)
    elif config.aggregation == "worst":
        discomfort = xp.amin(penalty, -1)
    else:
        discomfort = xp.sum(penalty, -1)
    reward = xp.where(outcome.success, config.success_reward, discomfort)
    reward = xp.where(outcome.collision, config.collision_penalty, reward)
    return xp.where(outcome.timeout, 0.0, reward)


@dataclass(frozen=True, slots=True)
class Transition:
    """What :func:`transition` returns; leading dims ``[...]`` as its inputs broadcast.

    Attributes:
        separation: ``[..., N]`` closest approach along the step (inf when inactive).
        outcome: the step's :class:`Outcome`.
        reward: ``[...]`` the robot's reward (eq. 4).
        next: the :class:`WorldState` after the step (workers' goals, radii, types and
            slots unchanged).
    """

    separation: torch.Tensor
    outcome: Outcome
    reward: torch.Tensor
    next: WorldState


def transition(
    state: WorldState,
    robot_velocity,
    robot_heading,
    worker_velocity,
    config: CrowdConfig,
    reward_zones,
    discomfort_factor,
) -> Transition:
    """One step of the world from ``state``: the one transition that :meth:`CrowdWorld.step`
    (leading dims ``[B]``) and the SARL lookahead (``[B, A]`` over candidate actions) share,
    as CrowdNav's lookahead is its ``step`` with ``update=False``.

    Follows CrowdNav's ``CrowdSim.step``: separations are the closest approach along the
    step, with the workers' *current* velocities and the robot's command
    (:func:`~casn_marl.geometry.separation_along_step`); success is the robot's new
    position within its radius of the goal; then everyone moves.

    Args:
        state: the state before the step.
        robot_velocity: ``[..., 2]`` the robot's command (world frame).
        robot_heading: ``[...]`` its heading after the step.
        worker_velocity: ``[..., N, 2]`` the workers' commands, already capped
            (:meth:`CrowdWorld.clip_worker_velocity`).
        config: the :class:`~casn_marl.config.CrowdConfig`.
        reward_zones, discomfort_factor: ``[3]`` each, see :func:`robot_reward`.

    Returns:
        A :class:`Transition`.
    """
    dt = config.time_step
    separation = separation_along_step(
        state.robot_position,
        robot_velocity,
        state.robot_radius,
        state.position,
        state.velocity,
        state.radius,
        dt,
    )
    separation = namespace(separation).where(state.active, separation, float("inf"))
    new_robot_position = state.robot_position + robot_velocity * dt
    outcome = step_outcomes(state, separation, new_robot_position, config)
    reward = robot_reward(state, separation, outcome, config, reward_zones, discomfort_factor)
    # Built field by field: dataclasses.replace costs several times as much, every step.
    next_state = WorldState(
        robot_position=new_robot_position,
        robot_velocity=robot_velocity,
        robot_goal=state.robot_goal,
        robot_heading=robot_heading,
        robot_radius=state.robot_radius,
        robot_v_pref=state.robot_v_pref,
        position=state.position + worker_velocity * dt,
        velocity=worker_velocity,
        goal=state.goal,
        radius=state.radius,
        v_pref=state.v_pref,
        worker_type=state.worker_type,
        active=state.active,
        time=state.time + dt,
    )
    return Transition(separation, outcome, reward, next_state)


def robot_observation(state: WorldState, zones, config: CrowdConfig) -> dict[str, torch.Tensor]:
    """The robot's observation in its goal frame, as CrowdNav's ``rotate()``.

    Args:
        state: leading dims ``[...]`` (``[B]`` for the world, ``[B, A]`` for a lookahead
            over candidate actions: robot fields ``[B, A]``, workers ``[B, 1]``).
        zones: ``[3]`` zone radius per type.
        config: decides the heading column (unicycle only) and the type columns.

    Returns:
        ``robot_state [..., 6]``: distance to goal, v_pref, heading (unicycle, else 0),
        radius, vx, vy; ``workers [..., N, k]``: relative px, py, vx, vy, radius, distance,
        radius sum, then (``observe_worker_type``) type one-hot and zone, zero rows for
        inactive slots; ``worker_mask [..., N]`` bool.
    """
    xp = namespace(state.position)
    robot_position, robot_radius = state.robot_position, state.robot_radius
    position, velocity, radius = state.position, state.velocity, state.radius
    to_goal = state.robot_goal - robot_position
    rot = xp.atan2(to_goal[..., 1], to_goal[..., 0])
    c, s = xp.cos(rot), xp.sin(rot)
    rv = state.robot_velocity
    theta = state.robot_heading - rot if config.kinematics == "unicycle" else xp.zeros_like(rot)
    robot_state = xp.stack(
        [
            xp.norm(to_goal),
            xp.expand(state.robot_v_pref, rot.shape),
            theta,
            xp.expand(robot_radius, rot.shape),
            rv[..., 0] * c + rv[..., 1] * s,
            rv[..., 1] * c - rv[..., 0] * s,
        ],
        -1,
    )
    # Relative positions and velocities rotated together: one pass per operation.
    cc, ss = c[..., None, None], s[..., None, None]
    rel = position - robot_position[..., None, :]
    pv = xp.stack(xp.broadcast(rel, velocity), -2)  # [..., N, 2, 2]
    x, y = pv[..., 0], pv[..., 1]  # [..., N, 2]: (position, velocity)
    rotated = xp.stack([x * cc + y * ss, y * cc - x * ss], -1)
    rotated = rotated.reshape(*rotated.shape[:-2], 4)  # px, py, vx, vy
    # Broadcast with velocity's leading dims too: every column then expands to ``lead``.
    *rest, vel = xp.broadcast(
        radius, xp.norm(rel), radius + robot_radius[..., None], velocity[..., 0]
    )
    lead = tuple(vel.shape)
    columns = [rotated, xp.stack(rest, -1)]  # px, py, vx, vy | r, distance, r + r_h
    if config.observe_worker_type:
        # One-hot type and zone, as rows of a [3, 4] table.
        columns.append(_type_table(zones)[state.worker_type])
    workers = xp.cat([xp.expand(col, (*lead, col.shape[-1])) for col in columns], -1)
    mask = xp.expand(state.active, workers.shape[:-1])
    workers = xp.where(mask[..., None], workers, 0.0)
    return {"robot_state": robot_state, "workers": workers, "worker_mask": xp.copy(mask)}


def _type_table(zones):
    """``[3, 4]``: each type's one-hot row and its zone radius (kept per zone values on
    the host, where building it costs more than the lookup)."""
    xp = namespace(zones)
    build = lambda: xp.cat([xp.eye(3, zones), zones[:, None]], 1)
    if xp is TORCH:
        return build()
    return host_memo(("type_table", zones.dtype.char, zones.tobytes()), build)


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
            ``timeout`` ``[B]``.
        episode: per-episode entries (:data:`~casn_marl.metrics.EPISODE_KEYS`) as of this
            step; meaningful where ``done``.
        live: ``[B]`` envs that actually stepped (those already done did not).
    """

    reward: torch.Tensor
    worker_reward: torch.Tensor
    terminated: torch.Tensor
    truncated: torch.Tensor
    separation: torch.Tensor
    info: dict
    episode: dict
    live: torch.Tensor

    @property
    def done(self) -> torch.Tensor:
        return self.terminated | self.truncated


_HOST_DTYPES = (torch.float32, torch.float64)
# What the host step reads besides the WorldState (see CrowdWorld._host).
_CONSTANTS = ("actions", "reward_zones", "discomfort_factor", "zones")
_REWARD_FIELDS = ("goal", "radius", "active", "reached")
_BANK_FIELDS = ("position", "velocity", "_bank_chunk", "_bank_row")


def _tensors(*arrays) -> list[torch.Tensor]:
    """Host arrays as tensors on their memory (read-only broadcast views copied first)."""
    return [torch.from_numpy(a if a.flags.writeable else a.copy()) for a in arrays]


class CrowdWorld:
    """B environments of one robot and up to N workers, stepped as tensors.

    Args:
        config: a :class:`~casn_marl.config.CrowdConfig` (or keyword overrides).
        batch_size: B.
        device: torch device of every tensor.
        dtype: floating dtype of the world.
        human_policy: a registered name, a :class:`~casn_marl.humans.HumanPolicy`, a
            callable, a TensorDict module, or None (all worker actions explicit).

    The state tensors are public attributes: ``robot_position [B, 2]``,
    ``robot_velocity [B, 2]``, ``robot_goal [B, 2]``, ``robot_heading [B]``,
    ``robot_radius [B]``, ``position/velocity/goal [B, N, 2]``, ``radius/v_pref [B, N]``,
    ``worker_type [B, N]``, ``active/static [B, N]``, ``time [B]``, ``done [B]``, ``seed [B]``.
    """

    def __init__(
        self,
        config: CrowdConfig | None = None,
        batch_size: int = 1,
        *,
        device="cpu",
        dtype=torch.float32,
        human_policy="orca",
        **overrides,
    ):
        if config is None:
            config = CrowdConfig.from_kwargs(**overrides)
        elif overrides:
            config = config.replace(**overrides)
        if not isinstance(batch_size, int) or batch_size < 1:
            raise ValueError(f"batch_size: expected a positive int, got {batch_size!r}")
        self.config = config
        self.batch_size = batch_size
        self.device = torch.device(device)
        self.dtype = dtype
        self.human_policy = make_human_policy(human_policy, config)
        b, n = batch_size, config.max_humans
        f = dict(dtype=dtype, device=self.device)
        self.zones = torch.tensor(config.zones, **f)
        self.reward_zones = (
            self.zones if config.reward == "casn" else torch.full((3,), config.uniform_zone, **f)
        )
        self.discomfort_factor = torch.tensor(config.discomfort_factor, **f)
        self.actions = action_table(config.kinematics, config.robot_v_pref, **f)
        self.robot_position = torch.zeros(b, 2, **f)
        self.robot_velocity = torch.zeros(b, 2, **f)
        self.robot_goal = torch.zeros(b, 2, **f)
        self.robot_heading = torch.zeros(b, **f)
        self.robot_radius = torch.full((b,), config.robot_radius, **f)
        self.robot_v_pref = torch.full((b,), config.robot_v_pref, **f)
        self.position = torch.zeros(b, n, 2, **f)
        self.velocity = torch.zeros(b, n, 2, **f)
        self.goal = torch.zeros(b, n, 2, **f)
        self.radius = torch.full((b, n), config.human_radius, **f)
        self.v_pref = torch.full((b, n), config.human_v_pref, **f)
        self.worker_type = torch.zeros(b, n, dtype=torch.int64, device=self.device)
        self.active = torch.zeros(b, n, dtype=torch.bool, device=self.device)
        self.static = torch.zeros(b, n, dtype=torch.bool, device=self.device)
        self.reached = torch.zeros(b, n, dtype=torch.bool, device=self.device)
        self.time = torch.zeros(b, **f)
        self.done = torch.ones(b, dtype=torch.bool, device=self.device)
        self.seed = torch.zeros(b, dtype=torch.int64, device=self.device)
        self.needs_reset = torch.ones(b, dtype=torch.bool, device=self.device)
        self.episodes = EpisodeAccumulator(
            b, self.device, dtype, config.gamma ** (config.time_step * config.robot_v_pref)
        )
        #: Prefetched crowds (:meth:`prefetch`), None until a view prefetches.
        self.bank: CrowdBank | None = None
        # Each env's banked crowd: chunk id (-1: live policy) and row in that chunk.
        self._bank_chunk = torch.full((b,), -1, dtype=torch.int64, device=self.device)
        self._bank_row = torch.zeros(b, dtype=torch.int64, device=self.device)
        self._bank_ids: set[int] = set()
        self._policy_memo: tuple | None = None  # see policy_actions
        self._host_views: dict = {}  # see _host
        self._host_state: tuple | None = None  # see state
        #: Whether :meth:`step` runs on numpy views of the tensors when every env is live
        #: (:mod:`casn_marl.arrays`: the same rules and bits): by default for one env on
        #: the CPU, where torch's cost per call dominates.
        self.host_step = b == 1 and self.device.type == "cpu" and dtype in _HOST_DTYPES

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
        if env_ids is None:
            env_ids = torch.arange(self.batch_size, device=self.device)
        env_ids = torch.as_tensor(env_ids, device=self.device).to(torch.int64).reshape(-1)
        seeds = torch.as_tensor(seeds, device=self.device).to(torch.int64).reshape(-1)
        if seeds.numel() == 1 and env_ids.numel() != 1:
            raise ValueError("seeds: give one seed per reset environment")
        if seeds.shape != env_ids.shape:
            raise ValueError(
                f"seeds: expected shape {list(env_ids.shape)}, got {list(seeds.shape)}"
            )
        if env_ids.numel() and (int(env_ids.min()) < 0 or int(env_ids.max()) >= self.batch_size):
            raise ValueError(f"env_ids: indices must lie in [0, {self.batch_size})")
        if n_humans is not None:
            n_humans = (
                torch.as_tensor(n_humans, device=self.device).to(torch.int64).expand(env_ids.shape)
            )
            if env_ids.numel() and (
                int(n_humans.max()) > self.config.max_humans or int(n_humans.min()) < 0
            ):
                raise ValueError(
                    f"n_humans: counts must lie in [0, max_humans={self.config.max_humans}]"
                )
        if config.max_humans != self.config.max_humans:
            raise ValueError(
                f"config: max_humans={config.max_humans}, this world has "
                f"{self.config.max_humans} worker slots"
            )
        crowd, banked = self._initial_crowd(seeds, n_humans, config)  # validates first
        self._start(seeds, env_ids, crowd, banked, config=config)

    def reset_with_crowds(self, crowds, seeds, env_ids=None) -> None:
        """Start episodes from given crowds instead of sampled ones.

        Args:
            crowds: ``E`` crowd dicts (see :func:`~casn_marl.scenarios.given_crowds`,
                which validates them, naming the crowd's index and the field).
            seeds: ``[E]`` episode seeds (reported, and drawing absent worker types).
            env_ids: ``[E]`` envs to reset (default: all B).
        """
        from .scenarios import given_crowds

        if env_ids is None:
            env_ids = torch.arange(self.batch_size, device=self.device)
        env_ids = torch.as_tensor(env_ids, device=self.device).to(torch.int64).reshape(-1)
        seeds = torch.as_tensor(seeds, device=self.device).to(torch.int64).reshape(-1)
        if seeds.shape != env_ids.shape:
            raise ValueError(
                f"seeds: expected shape {list(env_ids.shape)}, got {list(seeds.shape)}"
            )
        if env_ids.numel() and (int(env_ids.min()) < 0 or int(env_ids.max()) >= self.batch_size):
            raise ValueError(f"env_ids: indices must lie in [0, {self.batch_size})")
        if len(crowds) != env_ids.numel():
            raise ValueError(f"crowds: expected {env_ids.numel()} crowds, got {len(crowds)}")
        crowd, robot = given_crowds(self.config, list(crowds), seeds, dtype=self.dtype)
        live = None if self.bank is None else (torch.full_like(seeds, -1), seeds * 0)
        self._start(seeds, env_ids, crowd, live, robot)

    def _start(self, seeds, env_ids, crowd, banked, robot=None, config=None) -> None:
        """Write the starts of ``env_ids`` ``[E]``: ``crowd``, and ``robot`` (a
        :class:`~casn_marl.scenarios.RobotStart`, or None for ``config``'s robot)."""
        cfg = self.config if config is None else config
        self.position[env_ids] = crowd.position
        self.goal[env_ids] = crowd.goal
        self.velocity[env_ids] = 0
        self.radius[env_ids] = crowd.radius
        self.v_pref[env_ids] = crowd.v_pref
        self.worker_type[env_ids] = crowd.worker_type
        self.active[env_ids] = crowd.active
        self.static[env_ids] = crowd.static
        self.reached[env_ids] = False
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
        self.done[env_ids] = False
        self.needs_reset[env_ids] = False
        self.seed[env_ids] = seeds
        self.episodes.reset(env_ids)
        if self.bank is not None:
            self._bank_chunk[env_ids], self._bank_row[env_ids] = banked
            self._bank_ids = set(self._bank_chunk.unique().tolist()) - {-1}
        if self.human_policy is not None:
            self.human_policy.reset(self.crowd_state(), env_ids)

    def prefetch(self, seeds, n_humans=None, *, simulate: bool = True) -> None:
        """Prepare the crowds of episodes to come, in one batch.

        Their starts are sampled now; where the crowd is a pure function of the seed (it
        does not see the robot and follows a stateless built-in policy, see
        :mod:`casn_marl.bank`) their trajectories are simulated ahead too, block by block
        as the episodes reach them. A later :meth:`reset` with one of these seeds (and the
        same config and counts) then takes its crowd from the bank, and :meth:`step` its
        worker velocities: the same bits as the live policy, at the cost of a large batch.

        Args:
            seeds: ``[K]`` episode seeds.
            n_humans: ``[K]`` worker counts, or None to draw them from the seeds (as
                :meth:`reset` does without counts).
            simulate: also bank the trajectories where exact (False: the starts only,
                for batches large enough that the live policy is as cheap per env).
        """
        seeds = torch.as_tensor(seeds, device=self.device).to(torch.int64).reshape(-1)
        seeds, order = seeds.sort()  # the bank keeps its seeds sorted and unique
        keep = torch.ones_like(seeds, dtype=torch.bool)
        keep[1:] = seeds[1:] != seeds[:-1]
        seeds = seeds[keep]
        if n_humans is not None:
            n_humans = torch.as_tensor(n_humans, device=self.device).to(torch.int64)
            n_humans = n_humans.expand(order.shape)[order][keep]
        if self.bank is None:
            self.bank = CrowdBank()
        self.bank.drop_unused(self._bank_ids)
        exact = simulate and banks_trajectories(self.config, self.human_policy)
        chunk = self.bank.add(
            self.config, seeds, n_humans, self.dtype, self.config.max_steps if exact else None
        )
        chunk.policy = self.human_policy

    def prefetched(self, seeds, n_humans=None) -> torch.Tensor:
        """``[E]`` bool: whether :meth:`reset` would take these seeds' crowds from the bank."""
        seeds = torch.as_tensor(seeds, device=self.device).to(torch.int64).reshape(-1)
        if self.bank is None:
            return torch.zeros_like(seeds, dtype=torch.bool)
        if n_humans is not None:
            n_humans = torch.as_tensor(n_humans, device=self.device).to(torch.int64)
        if n_humans is not None:
            n_humans = n_humans.expand(seeds.shape)
        return self.bank.lookup(self.config, seeds, n_humans)[0] >= 0

    def _initial_crowd(self, seeds: torch.Tensor, n_humans, config: CrowdConfig):
        """The crowds of ``seeds [E]``: from the bank where prefetched, else sampled.

        Returns:
            ``(crowd, banked)``: ``banked`` is None without a bank, else ``(chunk id
            [E], row [E])`` of each env's banked trajectory (chunk -1: live policy).
        """
        if self.bank is None or not self.bank.chunks:
            crowd = sample_crowd(config, seeds, n_humans, dtype=self.dtype)
            return crowd, None if self.bank is None else (torch.full_like(seeds, -1), seeds * 0)
        cid, row, simulated = self.bank.lookup(config, seeds, n_humans)
        hit = cid >= 0
        ids, counts = cid[hit].unique(return_counts=True)
        for c, count in zip(ids.tolist(), counts.tolist(), strict=True):
            self.bank.chunks[c].taken += count
        # Each chunk keeps its crowds packed as one [K, N, 9] tensor: one gather per chunk.
        if bool(hit.all()) and ids.numel() == 1:
            packed = self.bank.chunks[int(ids)].packed[row]
        else:
            miss = (~hit).nonzero().squeeze(1)
            packed = self.position.new_zeros((seeds.shape[0], config.max_humans, 9))
            if miss.numel():
                counts = None if n_humans is None else n_humans.expand(seeds.shape)[miss]
                packed[miss] = pack_crowd(
                    sample_crowd(config, seeds[miss], counts, dtype=self.dtype)
                )
            for c in ids.tolist():
                pick = cid == c
                packed[pick] = self.bank.chunks[c].packed[row[pick]]
        crowd = unpack_crowd(packed)
        # Crowds banked as starts only move by the live policy.
        return crowd, (torch.where(simulated, cid, -1), row)

    # -- checkpoints ------------------------------------------------------------------------
    _STATE = (
        "robot_position",
        "robot_velocity",
        "robot_goal",
        "robot_heading",
        "robot_radius",
        "robot_v_pref",
        "position",
        "velocity",
        "goal",
        "radius",
        "v_pref",
        "worker_type",
        "active",
        "static",
        "reached",
        "time",
        "done",
        "seed",
        "needs_reset",
    )
    _EPISODE_STATE = ("steps", "violation_steps", "violation_separation_sum", "discounted_return")

    def state_dict(self) -> dict[str, torch.Tensor]:
        """Every state tensor (copies), episode sums included, for checkpoints."""
        state = {k: getattr(self, k).clone() for k in self._STATE}
        state.update(
            {f"episode.{k}": getattr(self.episodes, k).clone() for k in self._EPISODE_STATE}
        )
        return state

    def load_state_dict(self, state: dict[str, torch.Tensor]) -> None:
        """Restore :meth:`state_dict`; shapes must match this world's ``[B, N]``.

        A stateful human policy (``rvo2``) is reset for every env, since its own
        simulators are not part of the state.
        """
        for k in self._STATE:
            cur = getattr(self, k)
            new = state[k]
            if new.shape != cur.shape:
                raise ValueError(
                    f"state_dict: {k} has shape {list(new.shape)}, "
                    f"this world needs {list(cur.shape)}"
                )
            setattr(self, k, new.to(device=cur.device, dtype=cur.dtype).clone())
        for k in self._EPISODE_STATE:
            cur = getattr(self.episodes, k)
            setattr(self.episodes, k, state[f"episode.{k}"].to(cur.device, cur.dtype).clone())
        self._bank_chunk.fill_(-1)  # restored episodes move by the live policy
        self._bank_ids = set()
        if self.human_policy is not None:
            self.human_policy.reset(
                self.crowd_state(), torch.arange(self.batch_size, device=self.device)
            )

    # -- views of the state ---------------------------------------------------------------
    def state(self, xp=TORCH) -> WorldState:
        """The :class:`WorldState` the rules read, ``[B]`` leading dims: references to the
        tensors, or (``xp`` :data:`~casn_marl.arrays.NUMPY`) numpy views of them."""
        if xp is TORCH:
            return WorldState(*(getattr(self, k) for k in WorldState.__slots__))
        # Kept while every field is the same tensor (a step replaces several): building it
        # costs a view lookup per field, and a host step reads it three times.
        tensors = tuple(map(self.__dict__.get, WorldState.__slots__))
        cached = self._host_state
        if cached is not None and all(map(operator.is_, cached[0], tensors)):
            return cached[1]
        state = WorldState(*map(self._host, WorldState.__slots__))
        self._host_state = (tensors, state)
        return state

    def _host(self, name: str):
        """A numpy view of the tensor attribute ``name``, kept while it is the same tensor
        (in-place edits show through a view; a replaced tensor gets a new one)."""
        tensor = getattr(self, name)
        cached = self._host_views.get(name)
        if cached is not None and cached[0] is tensor:
            return cached[1]
        view = tensor.detach().numpy()
        self._host_views[name] = (tensor, view)
        return view

    def _set_host(self, name: str, array) -> None:
        """Set the tensor attribute ``name`` to a tensor on ``array``'s memory."""
        tensor = torch.from_numpy(array)
        setattr(self, name, tensor)
        self._host_views[name] = (tensor, array)

    def crowd_state(self) -> CrowdState:
        """The :class:`~casn_marl.humans.CrowdState` human policies read."""
        return CrowdState(
            **{k: getattr(self, k) for k in CROWD_STATE_TENSORS},
            robot_visible=self.config.humans_see_robot,
            time_step=self.config.time_step,
            config=self.config,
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
        """Robot velocity ``[B, 2]`` and heading ``[B]`` from an action.

        Discrete actions are indices ``[B]`` into the 81 CrowdNav actions; continuous ones
        are velocities ``[B, 2]`` (holonomic) or ``(speed, rotation)`` rows (unicycle),
        clipped to v_pref. With ``action_frame="goal"`` holonomic velocities are in the
        goal frame (x toward the goal) and are rotated to the world here.
        """
        return self._decode(action, self.state(), self.actions)

    def _decode(self, action, state: WorldState, actions):
        """:meth:`decode_robot_action` on ``state``'s arrays (tensors or numpy views)."""
        xp = namespace(state.robot_position)
        if self.config.robot_action == "discrete":
            rows = actions[xp.int64(action)]
        else:
            rows = xp.like_float(action, state.robot_position)
            if self.config.kinematics == "holonomic":
                speed = xp.norm(rows)[:, None]
                cap = state.robot_v_pref[:, None]
                rows = xp.where(speed > cap, rows * cap / xp.clamp_min(speed, 1e-12), rows)
            else:
                rows = xp.stack(
                    [
                        xp.clip(rows[:, 0], 0, self.config.robot_v_pref),
                        xp.clip(rows[:, 1], -math.pi / 4, math.pi / 4),
                    ],
                    -1,
                )
        rows = self._to_world(rows[:, None], state)[:, 0]
        return robot_velocity(rows, state.robot_heading, self.config.kinematics)

    def candidate_actions(self) -> tuple[torch.Tensor, torch.Tensor]:
        """World velocity ``[B, A, 2]`` and heading ``[B, A]`` of every discrete action.

        The one decoding of the 81 actions that the lookahead and the ORCA demonstrator
        share with :meth:`step`.
        """
        b, a = self.batch_size, self.actions.shape[0]
        rows = self._to_world(self.actions.expand(b, a, 2), self.state())
        v, heading = robot_velocity(
            rows.reshape(b * a, 2),
            self.robot_heading.repeat_interleave(a),
            self.config.kinematics,
        )
        return v.reshape(b, a, 2), heading.reshape(b, a)

    def _to_world(self, rows, state: WorldState):
        """Holonomic action rows ``[B, K, 2]`` rotated from ``state``'s goal frame when
        asked."""
        if self.config.action_frame != "goal":
            return rows
        xp = namespace(rows)
        to_goal = state.robot_goal - state.robot_position
        rot = xp.atan2(to_goal[:, 1], to_goal[:, 0])
        c, s = xp.cos(rot)[:, None], xp.sin(rot)[:, None]
        x, y = rows[..., 0], rows[..., 1]
        return xp.stack([x * c - y * s, x * s + y * c], -1)

    def policy_actions(self) -> torch.Tensor:
        """``[B, N, 2]`` worker commands from the human policy (zeros without one).

        A stateless built-in policy's answer is a function of the state alone, so it is
        kept until the state changes: the step that follows a SARL lookahead reuses the
        lookahead's call instead of running ORCA a second time.
        """
        if self.human_policy is None:
            return torch.zeros_like(self.velocity)
        # What a stateless policy's answer depends on: every input tensor at its version
        # (in-place edits bump it), the policy and the config.
        memoised = type(self.human_policy) in STATELESS_POLICIES
        if memoised:
            inputs = tuple(getattr(self, k) for k in CROWD_STATE_TENSORS)
            key = (
                tuple((id(t), t._version) for t in inputs),
                id(self.human_policy),
                id(self.config),
            )
            memo = self._policy_memo
            if memo is not None and memo[0] == key and memo[2]._version == memo[3]:
                return memo[2]
        v = self.human_policy(self.crowd_state())
        if v.shape != self.velocity.shape:
            raise ValueError(
                f"human_policy: expected velocities of shape "
                f"{list(self.velocity.shape)}, got {list(v.shape)}"
            )
        v = v.to(dtype=self.dtype, device=self.device)
        if memoised:  # the inputs stay referenced with the key: no other tensor takes their ids
            self._policy_memo = (key, inputs, v, v._version)
        return v

    def clip_worker_velocity(self, v: torch.Tensor) -> torch.Tensor:
        """Cap worker commands ``[B, N, 2]`` at v_pref; static and inactive ones are 0."""
        return clip_worker_velocity(v, self.v_pref, self.static, self.active)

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
        host = self.host_step
        needs_reset = self._host("needs_reset") if host else self.needs_reset
        done = self._host("done") if host else self.done
        if bool(needs_reset.any()):
            missing = self.needs_reset.nonzero().squeeze(1).tolist()
            raise RuntimeError(f"step() before reset() for env(s) {missing[:8]}")
        cfg, dt = self.config, self.config.time_step
        # Usually every env is live (views reset finished ones): then no masking is needed.
        all_live = not bool(done.any())
        # One env on the CPU steps on numpy views of its tensors: the same rules, with the
        # same bits (casn_marl.arrays), at a fraction of torch's cost per call.
        xp = NUMPY if host and all_live else TORCH
        live = ~done if xp is NUMPY else ~self.done
        command = self._worker_commands(live, worker_velocity, worker_override, xp)
        constants = (self.actions, self.reward_zones, self.discomfort_factor, self.zones)
        worker_velocity = command
        if xp is NUMPY:
            robot_action = robot_action.detach().numpy()
            if isinstance(command, torch.Tensor):  # from the policy, not the bank
                worker_velocity = command.detach().numpy()
            constants = list(map(self._host, _CONSTANTS))
        actions, reward_zones, discomfort_factor, zones = constants
        state = self.state(xp)
        v_robot, heading = self._decode(robot_action, state, actions)
        step = transition(
            state, v_robot, heading, worker_velocity, cfg, reward_zones, discomfort_factor
        )
        separation, reward, new = step.separation, step.reward, step.next
        timeout, collision, success = step.outcome
        metrics = step_metrics(
            separation, state.worker_type, state.active, zones, collision, success, timeout
        )
        if not all_live:
            collision, success, timeout = collision & live, success & live, timeout & live
            reward = torch.where(live, reward, 0.0)
        terminated = collision | success
        truncated = timeout

        # Move everyone in the live envs; finished envs stay frozen until reset.
        if xp is NUMPY:  # fresh arrays, but for the command and an unchanged heading
            for k in ("robot_position", "robot_velocity", "position", "time"):
                self._set_host(k, getattr(new, k))
            if new.robot_heading is not state.robot_heading:
                self._set_host("robot_heading", new.robot_heading)
            if isinstance(command, torch.Tensor):
                self.velocity = command
            else:
                self._set_host("velocity", command)
        elif all_live:  # every operand below is a fresh tensor: nothing aliases
            self.robot_position, self.robot_velocity = new.robot_position, new.robot_velocity
            self.robot_heading, self.position = new.robot_heading, new.position
            self.velocity, self.time = new.velocity, new.time
        else:
            lv = live[:, None]
            self.robot_position = torch.where(lv, new.robot_position, self.robot_position)
            self.robot_velocity = torch.where(lv, new.robot_velocity, self.robot_velocity)
            self.robot_heading = torch.where(live, new.robot_heading, self.robot_heading)
            self.position = torch.where(lv[..., None], new.position, self.position)
            self.velocity = torch.where(lv[..., None], new.velocity, self.velocity)
            self.time = torch.where(live, new.time, self.time)
        worker_reward = self._worker_reward(live, new.position if xp is NUMPY else self.position)

        self.episodes.add(reward, metrics, live)
        info = dict(metrics, collision=collision, success=success, timeout=timeout)
        episode = self.episodes.episode(info["success"], info["collision"], info["timeout"], dt)
        if xp is NUMPY:  # back to tensors, sharing the arrays' memory
            self._set_host("done", done | terminated | truncated)
            reward, worker_reward, separation, live, terminated = _tensors(
                reward, worker_reward, separation, live, terminated
            )
            info = dict(zip(info, _tensors(*info.values())))
            episode = dict(zip(episode, _tensors(*episode.values())))
            truncated = info["timeout"]
        else:
            self.done = self.done | terminated | truncated
        return StepResult(
            reward, worker_reward, terminated, truncated, separation, info, episode, live
        )

    def worker_commands(self) -> torch.Tensor:
        """``[B, N, 2]`` the capped commands the workers take in the next :meth:`step`
        without explicit actions: the bank's where the env plays a banked crowd, else the
        human policy's (kept for that step, see :meth:`policy_actions`)."""
        return self._worker_commands(~self.done, None, None)

    def _worker_commands(self, live, worker_velocity, worker_override, xp=TORCH):
        """``[B, N, 2]`` capped worker velocities of this step: explicit ones where given,
        else the human policy's, read from the bank for envs that play a banked crowd.
        With ``xp`` :data:`~casn_marl.arrays.NUMPY` (``live`` a numpy array), a command
        read from the bank alone is a numpy array; any other is a tensor."""
        banked = on_bank = None
        # The policy or config may have been swapped since the prefetch: then live.
        if self._bank_ids and banks_trajectories(self.config, self.human_policy):
            banked, on_bank = self._banked_commands(live, xp)
            if worker_velocity is None and bool(on_bank.all()):
                return banked
            if xp is NUMPY:  # the rest runs on tensors
                banked, on_bank = _tensors(banked, on_bank)
        if worker_velocity is None:
            command = self.clip_worker_velocity(self._policy_rows(on_bank))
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
                    override[..., None], worker_velocity.to(self.dtype), self._policy_rows(on_bank)
                )
            command = self.clip_worker_velocity(command)
        if on_bank is not None:
            command = torch.where(on_bank[:, None, None], banked, command)
        return command

    def _policy_rows(self, skip: torch.Tensor | None) -> torch.Tensor:
        """The human policy's ``[B, N, 2]`` velocities, computed only for the envs not in
        ``skip [B]`` (zeros there); exact for the policies the bank admits, whose rows are
        independent of each other."""
        if skip is None or not bool(skip.any()):
            return self.policy_actions()
        rows = (~skip).nonzero().squeeze(1)
        out = torch.zeros_like(self.velocity)
        if rows.numel():
            state = self.crowd_state()
            sub = {k: getattr(state, k)[rows] for k in CROWD_STATE_TENSORS}
            v = self.human_policy(
                CrowdState(
                    **sub,
                    robot_visible=state.robot_visible,
                    time_step=state.time_step,
                    config=state.config,
                )
            )
            out[rows] = v.to(dtype=self.dtype, device=self.device)
        return out

    def _banked_commands(self, live, xp=TORCH) -> tuple:
        """``(commands [B, N, 2], on_bank [B])`` for the envs playing a banked crowd,
        whose trajectory is simulated further when an episode reaches its end so far.
        Tensors, or with ``xp`` :data:`~casn_marl.arrays.NUMPY` numpy arrays.

        An env whose position or velocity is not the bank's (edited from outside) leaves
        the bank for the rest of its episode.
        """
        t = self.episodes.sums(xp)["steps"]  # [B] the step index within each episode
        if xp is TORCH:
            position, velocity, bank_chunk, bank_row = (getattr(self, k) for k in _BANK_FIELDS)
        else:
            position, velocity, bank_chunk, bank_row = map(self._host, _BANK_FIELDS)
        now = xp.cat([position, velocity], -1)  # [B, N, 4]
        several = len(self._bank_ids) > 1
        out = on_bank = None
        for cid in sorted(self._bank_ids):
            chunk = self.bank.chunks[cid]
            mine = bank_chunk == cid
            if chunk.policy is not self.human_policy:  # banked under another policy
                mine = xp.zeros_like(mine)
            need = int(xp.where(mine & live, t, -1).max()) + 1
            if need > chunk.t_done:
                chunk.extend(need, self.human_policy, self.config.time_step)
            step = xp.clip(t, None, max(chunk.t_done - 1, 0))
            row = xp.clip(bank_row, None, chunk.seeds.shape[0] - 1) if several else bank_row
            commands, states = chunk.trajectories(xp)
            command = commands[row, step]
            same = xp.all(xp.reshape(states[row, step] == now, (now.shape[0], -1)), 1)
            mine_ok = mine & same
            out = command if out is None else xp.where(mine_ok[:, None, None], command, out)
            on_bank = mine_ok if on_bank is None else on_bank | mine_ok
        bank_chunk = xp.where(on_bank | ~live, bank_chunk, -1)
        if xp is TORCH:
            self._bank_chunk = bank_chunk
        else:
            self._set_host("_bank_chunk", bank_chunk)
        return out, on_bank

    def _worker_reward(self, live, position):
        """``[B, N]`` the goal reward of the workers that reach their goal at ``position``
        (after the step) for the first time; tensors, or numpy arrays."""
        xp = namespace(position)
        if xp is TORCH:
            goal, radius, active, reached = self.goal, self.radius, self.active, self.reached
        else:
            goal, radius, active, reached = map(self._host, _REWARD_FIELDS)
        at_goal = xp.norm(position - goal) < radius
        first = at_goal & ~reached & active & live[:, None]
        reached |= at_goal & active  # in place: on the tensor, or through its numpy view
        return xp.like_float(first, position) * self.config.worker_goal_reward

    # -- observations -----------------------------------------------------------------------
    def robot_observation(self, xp=TORCH) -> dict:
        """The robot's observation of every env; see :func:`robot_observation`. Tensors,
        or with ``xp`` :data:`~casn_marl.arrays.NUMPY` numpy arrays (for one env on the
        host: the same values, computed there)."""
        zones = self.zones if xp is TORCH else self._host("zones")
        return robot_observation(self.state(xp), zones, self.config)

    def _worker_observation_constants(self) -> tuple[torch.Tensor, torch.Tensor]:
        """What :meth:`worker_observation` shares across the steps of an episode: the own
        columns after velocity ``[B, N, 8]`` and the mask ``[B, N, N + 1]``. Cached while
        the tensors it reads are the same objects at the same version (any in-place edit,
        e.g. a reset, bumps the version)."""
        parts = (self.goal, self.radius, self.v_pref, self.worker_type, self.active)
        key = (tuple((id(t), t._version) for t in parts), self.config.humans_see_robot)
        cached = getattr(self, "_worker_obs_cache", None)
        if cached is not None and cached[0] == key:
            return cached[2]
        b, n = self.active.shape
        one_hot = torch.nn.functional.one_hot(self.worker_type, 3).to(self.dtype)
        # WORKER_OWN_COLUMNS from goal on; position and velocity go first at each step.
        own_fixed = torch.cat(
            [
                self.goal,
                self.radius[..., None],
                self.v_pref[..., None],
                one_hot,
                self.worker_zone()[..., None],
            ],
            dim=-1,
        )
        seen = torch.cat(
            [self.active, torch.full_like(self.active[:, :1], self.config.humans_see_robot)], dim=1
        )
        mask = seen[:, None, :].expand(b, n, n + 1).clone()
        mask[:, :, :n] &= ~torch.eye(n, dtype=torch.bool, device=self.device)[None]
        mask &= self.active[..., None]
        # The tensors stay referenced with their key, so no other tensor can take their ids.
        self._worker_obs_cache = (key, parts, (own_fixed, mask))
        return own_fixed, mask

    def worker_observation(self, xp=TORCH) -> dict:
        """Each worker's own full state and what it sees of the others: tensors, or with
        ``xp`` :data:`~casn_marl.arrays.NUMPY` numpy arrays (see :meth:`robot_observation`).

        Returns:
            ``own [B, N, 12]``: px, py, vx, vy, gx, gy, radius, v_pref, type one-hot, zone;
            ``others [B, N, N + 1, 5]``: px, py, vx, vy, radius of every worker slot and,
            last, the robot; ``others_mask [B, N, N + 1]``: active others (never itself),
            the robot only when ``humans_see_robot``.
        """
        own_fixed, mask = self._worker_observation_constants()
        state = self.state(xp)
        if xp is NUMPY:
            own_fixed, mask = own_fixed.numpy(), mask.numpy()
        position, velocity = state.position, state.velocity
        own = xp.cat([position, velocity, own_fixed], -1)
        robot = [state.robot_position, state.robot_velocity, state.robot_radius[:, None]]
        agents = xp.cat(
            [xp.cat([position, velocity, state.radius[..., None]], -1), xp.cat(robot, -1)[:, None]],
            1,
        )  # [B, N + 1, 5]
        others = xp.where(mask[..., None], agents[:, None], 0.0)  # [B, N, N + 1, 5]
        return {"own": own, "others": others, "others_mask": xp.copy(mask)}
