"""The world's configuration: one dataclass, validated once, shared by every view."""

from __future__ import annotations

import math
import numbers
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import asdict, dataclass, field, fields
from os import PathLike, fspath

import numpy as np

from .behaviours import check_worker_behaviour
from .checks import Apply, Bool, Count, OneOf, Optional, Real, check, is_int, is_real, validate
from .worker_types import DEFAULT_ZONES

_np_bool = np.bool_

__all__ = [
    "CrowdConfig",
    "LIMITS",
    "RANDOM_V_PREF",
    "SCENARIOS",
    "REWARDS",
    "KINEMATICS",
    "ROBOT_ACTIONS",
    "ACTION_FRAMES",
    "DISCOMFORT_FACTORS",
    "ROBOT_OBSTACLE_VIEWS",
    "layout_spec",
]

SCENARIOS = ("circle_crossing", "square_crossing", "mixed")
# "mixed" draws up to this many workers an episode (casn_marl.scenarios.MIXED_MAX_HUMANS).
_MIXED_MAX_HUMANS = 5
REWARDS = ("casn", "uniform")
KINEMATICS = ("holonomic", "unicycle")
ROBOT_ACTIONS = ("discrete", "continuous")
ACTION_FRAMES = ("world", "goal")
AGGREGATIONS = ("worst", "sum")
#: eq. 4's discomfort factor f per WorkerType (normal, load-carrying, in-activity) that each
#: ``reward`` uses unless ``discomfort_factor`` is given. The paper "tried different reward
#: factors" and gives none, only that the zones of the two special groups are "enforced
#: greatly": CrowdNav's 0.5 for normal workers, 1.5 and 2.5 for the others (at 2.5, the
#: deepest intrusion into a 0.4 m zone costs a step what a collision costs). ``"uniform"``
#: is CrowdNav's reward: 0.5 for everyone. The one definition: the training env and every
#: view take it from here.
DISCOMFORT_FACTORS = {"casn": (0.5, 1.5, 2.5), "uniform": (0.5, 0.5, 0.5)}
WORKER_REWARDS = ("goal", "progress")
#: ``"robot"``: CrowdNav's rule, the robot's success, collision or timeout ends the
#: episode; ``"workers"``: each worker is done at its goal, and the episode ends when every
#: worker is done or at the timeout (the multi-agent mode).
EPISODE_ENDS = ("robot", "workers")
#: ``randomize_attributes`` draws each worker's v_pref (m/s) uniformly in this range, as
#: CrowdNav does; its top is the fastest a worker can then be commanded.
RANDOM_V_PREF = (0.5, 1.5)
#: What the robot sees of the obstacles (``robot_obstacle_view``); see
#: :mod:`casn_marl.world.obstacles`.
ROBOT_OBSTACLE_VIEWS = ("segments", "lidar", "both", "none")


#: The physical ranges of the world's settings, each field's documented bound (meters,
#: seconds, m/s, reward units). Within them every sum and product the world forms (squared
#: distances, returns, step counts) stays finite in float32, so a value the config accepts
#: cannot turn into inf or NaN in an observation, a reward or an info.
LIMITS = {
    "coordinate": 1e3,  # |x|, |y| of a start or goal (the robot's, a given worker's), m
    "size": 1e3,  # circle_radius, square_width, neighbor_dist, m
    "radius": 10.0,  # a robot's or worker's radius, zone radii, safety space, m
    "speed": 10.0,  # v_pref of the robot and of the workers, m/s
    "time_step": (1e-3, 10.0),  # seconds per step
    "time": 1e4,  # time_limit, time_horizon, s
    "steps": 10**6,  # max_steps, the steps of the longest episode
    "reward": 1e6,  # |success_reward|, |collision_penalty|, |worker_goal_reward|, factors
    "humans": 1024,  # max_humans, worker slots per environment
    "envs": 2**20,  # environments stepped together (a world's batch size)
    "slots": 2**24,  # worker slots of one world, envs x max(1, max_humans)
    "neighbors": 1024,  # max_neighbors
    "obstacle_rows": 1024,  # obstacle segments the robot sees
    "lidar_beams": 4096,  # beams of the robot's lidar
}


def _is_real(value) -> bool:
    """A real number (Python or numpy), not a bool."""
    return isinstance(value, numbers.Real) and not isinstance(value, bool | _np_bool)


def _is_int(value) -> bool:
    """An integer (Python or numpy), not a bool."""
    return is_int(value, numpy=True)


def _as_triple(name: str, value) -> tuple[float, float, float]:
    if _is_real(value):
        if not is_real(value, numpy=True):  # NaN, inf, or an int past any float
            raise ValueError(f"{name}: expected a finite number or 3 finite numbers, got {value!r}")
        return (float(value),) * 3
    if isinstance(value, str | bytes | bool) or not isinstance(value, Iterable):
        raise ValueError(f"{name}: expected a number or 3 numbers, got {value!r}")
    items = tuple(value)
    if len(items) != 3:
        raise ValueError(
            f"{name}: expected 3 values (normal, load_carrying, in_activity), got {len(items)}"
        )
    if not all(is_real(v, numpy=True) for v in items):
        raise ValueError(f"{name}: expected 3 finite numbers, got {value!r}")
    return tuple(float(v) for v in items)


def layout_spec(name: str, value) -> str:
    """A layout name or path as a string, checked by loading it (errors name the file)."""
    if isinstance(value, PathLike):
        value = fspath(value)
    if not isinstance(value, str) or not value:
        raise ValueError(f"{name}: expected a layout name or a TOML path, got {value!r}")
    if value != "open":
        from .layouts import load_layout  # the layouts are data beside the config

        try:
            load_layout(value)
        except ValueError as exc:  # "<file>: <field>: ..." also names the field
            text = str(exc)
            raise ValueError(text if text.startswith(f"{name}:") else f"{name}: {text}") from None
    return value


def _as_point(name: str, value) -> tuple[float, float]:
    if isinstance(value, str | bytes) or not isinstance(value, Iterable):
        raise ValueError(f"{name}: expected (x, y), got {value!r}")
    items = tuple(value)
    if len(items) != 2 or not all(is_real(v, numpy=True) for v in items):
        raise ValueError(f"{name}: expected (x, y) of 2 finite numbers, got {value!r}")
    bound = LIMITS["coordinate"]
    if any(abs(v) > bound for v in items):
        raise ValueError(f"{name}: expected |x|, |y| <= {bound:g} m, got {value!r}")
    return tuple(float(v) for v in items)


def _zones(name: str, value) -> tuple[float, float, float]:
    zones = _as_triple(name, value)
    if any(z < 0 or z > LIMITS["radius"] for z in zones):
        raise ValueError(f"{name}: radii must be in [0, {LIMITS['radius']:g}] m, got {zones}")
    return zones


def _type_mix(name: str, value) -> tuple[float, float, float]:
    mix = _as_triple(name, value)
    if any(p < 0 for p in mix) or abs(sum(mix) - 1.0) > 1e-6:
        raise ValueError(f"{name}: probabilities must be >= 0 and sum to 1, got {mix}")
    return mix


def _factors(name: str, value) -> tuple[float, float, float]:
    factors = _as_triple(name, value)
    if any(f < 0 or f > LIMITS["reward"] for f in factors):
        raise ValueError(f"{name}: must be in [0, {LIMITS['reward']:g}], got {factors}")
    return factors


def _spec(default, rule):
    """A field with an immutable ``default``, checked by ``rule``."""
    return field(default=default, metadata=check(rule))


_FLAG = Bool(python=True)
_POINT = Apply(_as_point)
_SIZE = Real(low=0, strict=True, high=LIMITS["size"])
_RADIUS = Real(low=0, strict=True, high=LIMITS["radius"])
_MARGIN = Real(low=0, high=LIMITS["radius"])
_SPEED = Real(low=0, strict=True, high=LIMITS["speed"])
_TIME = Real(low=0, strict=True, high=LIMITS["time"])
_REWARD = Real(low=-LIMITS["reward"], high=LIMITS["reward"])
_WEIGHT = Real(low=0, high=LIMITS["reward"])


@dataclass
class CrowdConfig:
    """Every setting of the crowd world, with CrowdNav's defaults.

    Attributes:
        n_humans: workers per environment: an int, or a sequence of ints from which each
            environment draws its count (uniformly, from its episode seed) at every reset.
        max_humans: worker slots per environment (N); defaults to the largest ``n_humans``.
        scenario: ``"circle_crossing"``, ``"square_crossing"`` or ``"mixed"`` (CrowdNav's
            three; ``mixed`` draws each episode's worker count itself, 0 to 5, and needs
            ``max_humans >= 5``: see :mod:`casn_marl.scenarios`).
        time_step: seconds per step (CrowdNav 0.25).
        time_limit: episode limit in seconds (25).
        timeout_margin: CrowdNav times out once ``time >= time_limit - timeout_margin``
            (its code uses 1 s, so episodes end at 24 s); set 0 for a strict 25 s.
        circle_radius: circle_crossing radius (4 m).
        square_width: square_crossing side (10 m).
        robot_radius, robot_v_pref: the robot (0.3 m, 1 m/s).
        robot_start, robot_goal: (0, -4) to (0, 4).
        human_radius, human_v_pref: workers (0.3 m, 1 m/s).
        randomize_attributes: draw v_pref ~ U(0.5, 1.5) and radius ~ U(0.3, 0.5) per worker.
        zones: work-zone radii (m) per WorkerType (Table 1: 0.2, 0.3, 0.4).
        type_mix: probabilities of NORMAL, LOAD_CARRYING, IN_ACTIVITY (default uniform).
        static_in_activity: IN_ACTIVITY workers stand still at a work spot inside the crossing.
        humans_see_robot: whether human policies see the robot (the paper: no).
        orca_safety_space: added to the 0.01 m radius inflation of ORCA humans.
        neighbor_dist, max_neighbors, time_horizon: ORCA (CrowdNav: 10, 10, 5).
        reward: ``"casn"`` (eq. 4, per-type zones) or ``"uniform"`` (CrowdNav, 0.2 m for all).
        success_reward, collision_penalty: +1 and -0.25.
        discomfort_factor: f of eq. 4 per WorkerType (a number applies to all); None (the
            default) takes the reward's :data:`DISCOMFORT_FACTORS`: (0.5, 1.5, 2.5) under
            ``"casn"``, CrowdNav's 0.5 under ``"uniform"``.
        uniform_zone: the single zone of ``reward="uniform"`` (0.2 m).
        aggregation: ``"worst"`` (the most violated worker) or ``"sum"`` over workers.
        robot_progress_weight: reward per metre the robot's step gains toward its goal,
            added on the steps that end no episode (CrowdNav++'s potential reward; 0, the
            paper's reward, adds nothing).
        robot_progress_outside_zones: pay the progress term's gains only on steps that
            violate no zone, a worker's or a vehicle's (its losses on every step), so the
            term never pays the robot to cut through a work zone.
        worker_goal_reward: reward a worker receives on reaching its goal (0 = none).
        kinematics: ``"holonomic"`` or ``"unicycle"``.
        robot_action: ``"discrete"`` (81 CrowdNav actions) or ``"continuous"`` (a velocity).
        action_frame: ``"world"`` (CrowdNav: holonomic action rotations are world angles) or
            ``"goal"`` (rotation 0 points at the robot's goal, the frame of its observation).
            A Q-network or policy head over the goal-frame observation cannot tell which
            world-frame action leads to the goal, so the model-free learners use ``"goal"``.
        observe_worker_type: include the type one-hot and zone columns in the robot's rows.
        gamma: discount of CrowdNav's return, applied as gamma**(t * dt * v_pref).
        worker_reward: ``"goal"`` (``worker_goal_reward`` on arrival, else 0) or
            ``"progress"`` (dense, for learning workers; see
            :func:`~casn_marl.world.rules.worker_step`).
        worker_progress_weight: ``"progress"``: reward per metre gained toward the goal.
        worker_goal_bonus: ``"progress"``: reward on reaching the goal.
        worker_collision_penalty: ``"progress"``: reward of a step overlapping another worker.
        worker_robot_collision_penalty: ``"progress"``: reward of a collision with the robot.
        worker_equipment_collision_penalty: ``"progress"``: reward of a collision with a
            moving vehicle (a layout's equipment).
        worker_comfort_weight: ``"progress"``: penalty per m/s of velocity change (0: none).
        worker_personal_space: ``"progress"``: metres of surface gap to the other workers
            below which a worker is penalised (0: none).
        worker_personal_space_weight: ``"progress"``: penalty per metre inside that space.
        worker_course_weight: ``"progress"``: penalty per step on the worker's share of
            its collision courses (:func:`~casn_marl.world.courses.course_penalty`: per
            other worker, 0 to 1, the depth by which the two would overlap at their
            closest approach within ``worker_course_horizon``, split by who closes in);
            0: none.
        worker_course_horizon: ``"progress"``: seconds ahead that closest approach looks.
        episode_end: ``"robot"`` (CrowdNav) or ``"workers"`` (per-worker termination, the
            multi-agent mode; :data:`EPISODE_ENDS`).
        layout: the site (:mod:`casn_marl.layouts`): a shipped name (``"open"``,
            ``"corridor"``, ``"room"``, ``"site"``) or a layout TOML file. ``"open"`` is
            today's world; any other places the robot and the workers in its regions
            (``scenario`` aside) and the ORCA humans avoid its obstacles.
        equipment_zone: the zone radius (m) of the layout's moving equipment
            (:mod:`casn_marl.world.equipment`): eq. 4 penalises the robot inside it as
            inside a worker's zone, and the ``*_equipment`` metrics count it (1.0 m).
        equipment_discomfort_factor: f of eq. 4 for the equipment's zone (2.5).
        worker_behaviour: on a site, what each worker type does, overriding the layout's
            routes: ``{"in_activity": "wander", "load_carrying": "cross"}`` (types
            ``normal``, ``load_carrying``, ``in_activity``; behaviours ``cross``,
            ``shuttle``, ``stand``, ``wander``: :mod:`casn_marl.behaviours`). None (the
            default): each route's ``behaviour``, else the type's default. Under
            ``episode_end="workers"`` a worker with a plan is done at its last point
            only: a shuttling or wandering one never is (its episode ends at the timeout).
        obstacle_rows: K, the nearest obstacle segments the robot sees as rows (8).
        robot_obstacle_view: what the robot sees of the obstacles, in a world that has
            some: ``"segments"`` (the K nearest as rows), ``"lidar"``, ``"both"`` or
            ``"none"`` (:data:`ROBOT_OBSTACLE_VIEWS`).
        lidar_beams: L, the lidar's beams (16).
        lidar_range: the lidar's range (4 m).
        robot_action_mask: the robot also observes ``action_mask [81]``, the discrete
            actions whose step ends in no collision (with a worker, an obstacle or a
            vehicle; :func:`~casn_marl.world.safety.safe_actions`), all True where none
            does. A masked policy (TorchRL's ``MaskedCategorical``) then never picks a
            colliding action while another exists. Discrete actions only.
        robot_action_mask_steps: how far the mask looks: 1 (the coming step, exact) or 2
            (some action of the step after must not collide either;
            :func:`~casn_marl.world.safety.safe_actions_two_steps`).
        robot_action_mask_prediction: the workers' velocities over the mask's second
            step: ``"current"`` (theirs now, what the robot observes) or ``"policy"`` (the
            human policy's commands of the coming step: exact for a crowd that ignores
            the robot, and a prediction where the workers take explicit actions).
        robot_action_mask_zones: the mask also leaves out, in an env where some allowed
            action's step keeps out of every work zone (a worker's by its type, a
            vehicle's), the allowed actions whose step enters one
            (:func:`~casn_marl.world.safety.outside_zones_where_possible`): a shield for
            the zones, exact for the coming step, as the collision mask is.
        robot_action_mask_zone_steps: how far the zone shield looks: 1 (the coming step)
            or 2 (prefer the zone-free actions after which some zone-free, collision-free
            step exists, on the workers' velocities of ``robot_action_mask_prediction``;
            :func:`~casn_marl.world.safety.outside_zones_two_steps`).

    Every number is bounded by its physical range in :data:`LIMITS`: coordinates within
    1 km of the origin, sizes up to 1 km, radii and zones up to 10 m, speeds up to 10 m/s,
    time steps of 1 ms to 10 s, times up to 10,000 s and episodes up to 10**6 steps, rewards
    and discomfort factors up to 10**6 in size, up to 1024 worker slots and neighbors. A
    value outside its range raises ``ValueError`` naming the field and the bound.
    """

    n_humans: int | Sequence[int] = 5
    max_humans: int | None = None
    scenario: str = _spec("circle_crossing", OneOf(SCENARIOS))
    time_step: float = _spec(0.25, Real(low=LIMITS["time_step"][0], high=LIMITS["time_step"][1]))
    time_limit: float = _spec(25.0, _TIME)
    timeout_margin: float = _spec(1.0, Real(low=0, high=LIMITS["time"]))
    circle_radius: float = _spec(4.0, _SIZE)
    square_width: float = _spec(10.0, _SIZE)
    robot_radius: float = _spec(0.3, _RADIUS)
    robot_v_pref: float = _spec(1.0, _SPEED)
    robot_start: tuple[float, float] = _spec((0.0, -4.0), _POINT)
    robot_goal: tuple[float, float] = _spec((0.0, 4.0), _POINT)
    human_radius: float = _spec(0.3, _RADIUS)
    human_v_pref: float = _spec(1.0, _SPEED)
    randomize_attributes: bool = _spec(False, _FLAG)
    zones: Sequence[float] = _spec(DEFAULT_ZONES, Apply(_zones))
    type_mix: Sequence[float] = _spec((1 / 3, 1 / 3, 1 / 3), Apply(_type_mix))
    static_in_activity: bool = _spec(False, _FLAG)
    humans_see_robot: bool = _spec(False, _FLAG)
    orca_safety_space: float = _spec(0.0, _MARGIN)
    neighbor_dist: float = _spec(10.0, _SIZE)
    max_neighbors: int = _spec(10, Count(numpy=True, high=LIMITS["neighbors"]))
    time_horizon: float = _spec(5.0, _TIME)
    reward: str = _spec("casn", OneOf(REWARDS))
    success_reward: float = _spec(1.0, _REWARD)
    collision_penalty: float = _spec(-0.25, _REWARD)
    discomfort_factor: float | Sequence[float] | None = _spec(None, Optional(Apply(_factors)))
    uniform_zone: float = _spec(0.2, _MARGIN)
    aggregation: str = _spec("worst", OneOf(AGGREGATIONS))
    robot_progress_weight: float = _spec(0.0, _WEIGHT)
    robot_progress_outside_zones: bool = _spec(False, _FLAG)
    worker_goal_reward: float = _spec(0.0, _REWARD)
    kinematics: str = _spec("holonomic", OneOf(KINEMATICS))
    robot_action: str = _spec("discrete", OneOf(ROBOT_ACTIONS))
    action_frame: str = _spec("world", OneOf(ACTION_FRAMES))
    observe_worker_type: bool = _spec(True, _FLAG)
    gamma: float = _spec(0.9, Real(low=0, strict=True, high=1))
    worker_reward: str = _spec("goal", OneOf(WORKER_REWARDS))
    worker_progress_weight: float = _spec(1.0, _REWARD)
    worker_goal_bonus: float = _spec(1.0, _REWARD)
    worker_collision_penalty: float = _spec(-1.0, _REWARD)
    worker_robot_collision_penalty: float = _spec(-1.0, _REWARD)
    worker_equipment_collision_penalty: float = _spec(-1.0, _REWARD)
    worker_comfort_weight: float = _spec(0.0, _WEIGHT)
    worker_personal_space: float = _spec(0.0, _MARGIN)
    worker_personal_space_weight: float = _spec(1.0, _WEIGHT)
    worker_course_weight: float = _spec(1.0, _WEIGHT)
    worker_course_horizon: float = _spec(1.0, _TIME)
    episode_end: str = _spec("robot", OneOf(EPISODE_ENDS))
    layout: str = _spec("open", Apply(layout_spec))
    equipment_zone: float = _spec(1.0, _MARGIN)
    equipment_discomfort_factor: float = _spec(2.5, _WEIGHT)
    worker_behaviour: Mapping[str, str] | None = _spec(
        None, Optional(Apply(check_worker_behaviour))
    )
    # -- the robot's view of the obstacles (casn_marl.world.obstacles) --
    obstacle_rows: int = _spec(8, Count(low=1, numpy=True, high=LIMITS["obstacle_rows"]))
    robot_obstacle_view: str = _spec("segments", OneOf(ROBOT_OBSTACLE_VIEWS))
    lidar_beams: int = _spec(16, Count(low=1, numpy=True, high=LIMITS["lidar_beams"]))
    lidar_range: float = _spec(4.0, _SIZE)
    robot_action_mask: bool = _spec(False, _FLAG)
    robot_action_mask_steps: int = _spec(1, Count(low=1, numpy=True, high=2))
    robot_action_mask_prediction: str = _spec("current", OneOf(("current", "policy")))
    robot_action_mask_zones: bool = _spec(False, _FLAG)
    robot_action_mask_zone_steps: int = _spec(1, Count(low=1, numpy=True, high=2))
    extra: dict = field(default_factory=dict, repr=False)

    def __post_init__(self) -> None:
        self.validate()

    # -- validation -------------------------------------------------------------------------
    def validate(self) -> None:
        """Raise ``ValueError`` naming the first invalid field.

        Numbers must be finite and of a number type (Python or numpy; bools are not
        numbers here), flags must be bools, names must be among the listed choices.
        numpy scalars are stored as Python ones. Each field's check is declared on it
        (:mod:`casn_marl.checks`); :meth:`check_rules` relates the fields.
        """
        if self.extra:
            raise ValueError(f"unknown config field(s): {sorted(self.extra)}")
        self._validate_counts()
        validate(self)

    def check_rules(self, where: str = "") -> None:
        """The rules between fields (after each field's own check)."""
        if self.discomfort_factor is None:  # the reward's own; it follows the reward in replace
            self.discomfort_factor = DISCOMFORT_FACTORS[self.reward]
            self._reward_factor = self.discomfort_factor
        if self.scenario == "mixed" and self.max_humans < _MIXED_MAX_HUMANS:
            raise ValueError(
                f"max_humans: scenario 'mixed' draws up to {_MIXED_MAX_HUMANS} workers an "
                f"episode (CrowdNav's rule); need max_humans >= {_MIXED_MAX_HUMANS}, got "
                f"{self.max_humans}"
            )
        if self.action_frame == "goal" and self.kinematics != "holonomic":
            raise ValueError(
                "action_frame: 'goal' applies to holonomic kinematics only (unicycle actions "
                "are already relative to the heading)"
            )
        if self.robot_action_mask and self.robot_action != "discrete":
            raise ValueError(
                "robot_action_mask: masks the 81 discrete actions; needs robot_action="
                f"'discrete', got {self.robot_action!r}"
            )
        if self.robot_action_mask_zones and not self.robot_action_mask:
            raise ValueError(
                "robot_action_mask_zones: narrows the robot's action mask; needs "
                "robot_action_mask=True"
            )
        if self.robot_action_mask_zone_steps == 2 and not self.robot_action_mask_zones:
            raise ValueError(
                "robot_action_mask_zone_steps: how far the zone shield looks; needs "
                "robot_action_mask_zones=True"
            )
        if self.timeout_margin >= self.time_limit:
            raise ValueError(
                f"timeout_margin: must be smaller than time_limit, got "
                f"{self.timeout_margin!r} >= time_limit={self.time_limit!r}"
            )
        if self.max_steps > LIMITS["steps"]:
            raise ValueError(
                f"time_step: time_limit={self.time_limit!r} s in steps of {self.time_step!r} s "
                f"is {self.max_steps} steps, above the limit of {LIMITS['steps']}"
            )

    def _validate_counts(self) -> None:
        """``n_humans`` (an int or a non-empty sequence of ints >= 0) and ``max_humans``."""
        value = self.n_humans
        if _is_int(value):
            if value < 0:
                raise ValueError(f"n_humans: expected a non-negative int, got {value!r}")
            counts = (int(value),)
            if not isinstance(value, int):
                self.n_humans = counts[0]
        elif isinstance(value, str | bytes | Mapping) or not isinstance(value, Iterable):
            raise ValueError(f"n_humans: expected an int or a sequence of ints, got {value!r}")
        else:
            counts = tuple(value)
            if not counts:
                raise ValueError("n_humans: expected at least one count")
            for n in counts:
                if not _is_int(n) or n < 0:
                    raise ValueError(f"n_humans: expected non-negative ints, got {n!r}")
            if not all(isinstance(n, int) for n in counts) or not isinstance(value, list | tuple):
                self.n_humans = tuple(int(n) for n in counts)
        counts = self.human_counts
        if self.max_humans is None:
            self.max_humans = max(counts)
        self.max_humans = Count(numpy=True, high=LIMITS["humans"])("max_humans", self.max_humans)
        if max(counts) > self.max_humans:
            raise ValueError(f"n_humans: {max(counts)} exceeds max_humans={self.max_humans}")

    def check_batch(self, name: str, batch_size: int) -> None:
        """Refuse a world of ``batch_size`` envs beyond ``LIMITS["envs"]`` or with more than
        ``LIMITS["slots"]`` worker slots (envs x max_humans), naming ``name``, before
        anything is allocated."""
        slots = batch_size * max(1, self.max_humans)
        if batch_size > LIMITS["envs"] or slots > LIMITS["slots"]:
            raise ValueError(
                f"{name}: {batch_size} envs x {self.max_humans} worker slots is above the "
                f"limits of {LIMITS['envs']} envs and {LIMITS['slots']} slots"
            )

    # -- derived ----------------------------------------------------------------------------
    @property
    def human_counts(self) -> tuple[int, ...]:
        """The worker counts environments draw from at reset."""
        if _is_int(self.n_humans):
            return (int(self.n_humans),)
        return tuple(int(n) for n in self.n_humans)

    @property
    def max_steps(self) -> int:
        """Steps after which an episode is truncated at the latest."""
        return math.ceil((self.time_limit - self.timeout_margin) / self.time_step - 1e-9) + 1

    @classmethod
    def from_kwargs(cls, **kwargs) -> CrowdConfig:
        """Build a config; unknown keys raise ``ValueError`` naming them."""
        names = {f.name for f in fields(cls)} - {"extra"}
        unknown = sorted(set(kwargs) - names)
        if unknown:
            raise ValueError(f"unknown config field(s): {unknown}")
        return cls(**kwargs)

    def replace(self, **changes) -> CrowdConfig:
        """A validated copy with ``changes`` applied. A ``discomfort_factor`` that came
        from the reward (none was given) follows a changed ``reward``."""
        data = {k: v for k, v in asdict(self).items() if k != "extra"}
        if getattr(self, "_reward_factor", None) == self.discomfort_factor:
            data["discomfort_factor"] = None
        data.update(changes)
        return CrowdConfig.from_kwargs(**data)
