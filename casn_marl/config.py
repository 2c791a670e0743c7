"""The world's configuration: one dataclass, validated once, shared by every view."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field, fields

from .types import DEFAULT_ZONES

__all__ = ["CrowdConfig", "SCENARIOS", "REWARDS", "KINEMATICS", "ROBOT_ACTIONS", "ACTION_FRAMES"]

SCENARIOS = ("circle_crossing", "square_crossing")
REWARDS = ("casn", "uniform")
KINEMATICS = ("holonomic", "unicycle")
ROBOT_ACTIONS = ("discrete", "continuous")
ACTION_FRAMES = ("world", "goal")
AGGREGATIONS = ("worst", "sum")


def _as_triple(name: str, value) -> tuple[float, float, float]:
    if isinstance(value, int | float):
        return (float(value),) * 3
    try:
        values = tuple(float(v) for v in value)
    except TypeError as exc:
        raise ValueError(f"{name}: expected a number or 3 numbers, got {value!r}") from exc
    if len(values) != 3:
        raise ValueError(
            f"{name}: expected 3 values (normal, load_carrying, in_activity), got {len(values)}"
        )
    return values


@dataclass
class CrowdConfig:
    """Every setting of the crowd world, with CrowdNav's defaults.

    Attributes:
        n_humans: workers per environment: an int, or a sequence of ints from which each
            environment draws its count (uniformly, from its episode seed) at every reset.
        max_humans: worker slots per environment (N); defaults to the largest ``n_humans``.
        scenario: ``"circle_crossing"`` or ``"square_crossing"`` (CrowdNav's two).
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
        discomfort_factor: f of eq. 4 per WorkerType (a number applies to all; CrowdNav 0.5).
        uniform_zone: the single zone of ``reward="uniform"`` (0.2 m).
        aggregation: ``"worst"`` (the most violated worker) or ``"sum"`` over workers.
        worker_goal_reward: reward a worker receives on reaching its goal (0 = none).
        kinematics: ``"holonomic"`` or ``"unicycle"``.
        robot_action: ``"discrete"`` (81 CrowdNav actions) or ``"continuous"`` (a velocity).
        action_frame: ``"world"`` (CrowdNav: holonomic action rotations are world angles) or
            ``"goal"`` (rotation 0 points at the robot's goal, the frame of its observation).
            A Q-network or policy head over the goal-frame observation cannot tell which
            world-frame action leads to the goal, so the model-free learners use ``"goal"``.
        observe_worker_type: include the type one-hot and zone columns in the robot's rows.
        gamma: discount of CrowdNav's return, applied as gamma**(t * dt * v_pref).
    """

    n_humans: int | Sequence[int] = 5
    max_humans: int | None = None
    scenario: str = "circle_crossing"
    time_step: float = 0.25
    time_limit: float = 25.0
    timeout_margin: float = 1.0
    circle_radius: float = 4.0
    square_width: float = 10.0
    robot_radius: float = 0.3
    robot_v_pref: float = 1.0
    robot_start: tuple[float, float] = (0.0, -4.0)
    robot_goal: tuple[float, float] = (0.0, 4.0)
    human_radius: float = 0.3
    human_v_pref: float = 1.0
    randomize_attributes: bool = False
    zones: Sequence[float] = DEFAULT_ZONES
    type_mix: Sequence[float] = (1 / 3, 1 / 3, 1 / 3)
    static_in_activity: bool = False
    humans_see_robot: bool = False
    orca_safety_space: float = 0.0
    neighbor_dist: float = 10.0
    max_neighbors: int = 10
    time_horizon: float = 5.0
    reward: str = "casn"
    success_reward: float = 1.0
    collision_penalty: float = -0.25
    discomfort_factor: float | Sequence[float] = 0.5
    uniform_zone: float = 0.2
    aggregation: str = "worst"
    worker_goal_reward: float = 0.0
    kinematics: str = "holonomic"
    robot_action: str = "discrete"
    action_frame: str = "world"
    observe_worker_type: bool = True
    gamma: float = 0.9
    extra: dict = field(default_factory=dict, repr=False)

    def __post_init__(self) -> None:
        self.validate()

    # -- validation -------------------------------------------------------------------------
    def validate(self) -> None:
        """Raise ``ValueError`` naming the first invalid field."""
        if self.extra:
            raise ValueError(f"unknown config field(s): {sorted(self.extra)}")
        counts = self.human_counts
        if not counts:
            raise ValueError("n_humans: expected at least one count")
        for n in counts:
            if not isinstance(n, int) or isinstance(n, bool) or n < 0:
                raise ValueError(f"n_humans: expected non-negative ints, got {n!r}")
        if self.max_humans is None:
            self.max_humans = max(counts)
        if not isinstance(self.max_humans, int) or self.max_humans < 0:
            raise ValueError(f"max_humans: expected a non-negative int, got {self.max_humans!r}")
        if max(counts) > self.max_humans:
            raise ValueError(f"n_humans: {max(counts)} exceeds max_humans={self.max_humans}")
        if self.scenario not in SCENARIOS:
            raise ValueError(f"scenario: unknown {self.scenario!r}; choose one of {SCENARIOS}")
        if self.action_frame not in ACTION_FRAMES:
            raise ValueError(
                f"action_frame: unknown {self.action_frame!r}; choose one of {ACTION_FRAMES}"
            )
        if self.action_frame == "goal" and self.kinematics != "holonomic":
            raise ValueError(
                "action_frame: 'goal' applies to holonomic kinematics only (unicycle actions "
                "are already relative to the heading)"
            )
        if self.reward not in REWARDS:
            raise ValueError(f"reward: unknown {self.reward!r}; choose one of {REWARDS}")
        if self.kinematics not in KINEMATICS:
            raise ValueError(f"kinematics: unknown {self.kinematics!r}; choose one of {KINEMATICS}")
        if self.robot_action not in ROBOT_ACTIONS:
            raise ValueError(
                f"robot_action: unknown {self.robot_action!r}; choose one of {ROBOT_ACTIONS}"
            )
        if self.aggregation not in AGGREGATIONS:
            raise ValueError(
                f"aggregation: unknown {self.aggregation!r}; choose one of {AGGREGATIONS}"
            )
        for name in (
            "time_step",
            "time_limit",
            "circle_radius",
            "square_width",
            "robot_radius",
            "human_radius",
            "human_v_pref",
            "robot_v_pref",
            "neighbor_dist",
            "time_horizon",
        ):
            value = getattr(self, name)
            if not isinstance(value, int | float) or not math.isfinite(value) or value <= 0:
                raise ValueError(f"{name}: expected a positive finite number, got {value!r}")
        for name in ("timeout_margin", "orca_safety_space", "uniform_zone"):
            value = getattr(self, name)
            if not isinstance(value, int | float) or not math.isfinite(value) or value < 0:
                raise ValueError(f"{name}: expected a non-negative finite number, got {value!r}")
        if self.timeout_margin >= self.time_limit:
            raise ValueError("timeout_margin: must be smaller than time_limit")
        if not 0 < self.gamma <= 1:
            raise ValueError(f"gamma: expected 0 < gamma <= 1, got {self.gamma!r}")
        if not isinstance(self.max_neighbors, int) or self.max_neighbors < 0:
            raise ValueError(
                f"max_neighbors: expected a non-negative int, got {self.max_neighbors!r}"
            )
        self.zones = _as_triple("zones", self.zones)
        if any(z < 0 or not math.isfinite(z) for z in self.zones):
            raise ValueError(f"zones: radii must be non-negative, got {self.zones}")
        self.type_mix = _as_triple("type_mix", self.type_mix)
        if any(p < 0 for p in self.type_mix) or abs(sum(self.type_mix) - 1.0) > 1e-6:
            raise ValueError(
                f"type_mix: probabilities must be >= 0 and sum to 1, got {self.type_mix}"
            )
        self.discomfort_factor = _as_triple("discomfort_factor", self.discomfort_factor)
        if any(f < 0 for f in self.discomfort_factor):
            raise ValueError(f"discomfort_factor: must be >= 0, got {self.discomfort_factor}")
        for name in ("robot_start", "robot_goal"):
            value = tuple(float(v) for v in getattr(self, name))
            if len(value) != 2:
                raise ValueError(f"{name}: expected (x, y), got {getattr(self, name)!r}")
            setattr(self, name, value)

    # -- derived ----------------------------------------------------------------------------
    @property
    def human_counts(self) -> tuple[int, ...]:
        """The worker counts environments draw from at reset."""
        if isinstance(self.n_humans, int):
            return (self.n_humans,)
        return tuple(self.n_humans)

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
        """A validated copy with ``changes`` applied."""
        data = {k: v for k, v in asdict(self).items() if k != "extra"}
        data.update(changes)
        return CrowdConfig.from_kwargs(**data)
