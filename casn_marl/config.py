"""The world's configuration: one dataclass, validated once, shared by every view."""

from __future__ import annotations

import math
import numbers
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import asdict, dataclass, field, fields
from os import PathLike, fspath

import numpy as np

from .worker_types import DEFAULT_ZONES

_np_bool = np.bool_

__all__ = [
    "CrowdConfig",
    "RANDOM_V_PREF",
    "SCENARIOS",
    "REWARDS",
    "KINEMATICS",
    "ROBOT_ACTIONS",
    "ACTION_FRAMES",
]

SCENARIOS = ("circle_crossing", "square_crossing", "mixed")
# "mixed" draws up to this many workers an episode (casn_marl.scenarios.MIXED_MAX_HUMANS).
_MIXED_MAX_HUMANS = 5
REWARDS = ("casn", "uniform")
KINEMATICS = ("holonomic", "unicycle")
ROBOT_ACTIONS = ("discrete", "continuous")
ACTION_FRAMES = ("world", "goal")
AGGREGATIONS = ("worst", "sum")
#: ``randomize_attributes`` draws each worker's v_pref (m/s) uniformly in this range, as
#: CrowdNav does; its top is the fastest a worker can then be commanded.
RANDOM_V_PREF = (0.5, 1.5)


def _is_real(value) -> bool:
    """A real number (Python or numpy), not a bool."""
    return isinstance(value, numbers.Real) and not isinstance(value, bool | _np_bool)


def _is_int(value) -> bool:
    """An integer (Python or numpy), not a bool."""
    return isinstance(value, numbers.Integral) and not isinstance(value, bool | _np_bool)


def _real(name: str, value, *, low: float | None = None, strict: bool = False) -> float:
    """``value`` as a finite number ``>= low`` (``> low`` when ``strict``), or a ValueError
    naming ``name``. Python numbers are returned as given, numpy ones as Python floats."""
    if low is None:
        what = "a finite number"
    else:
        what = f"a finite number {'>' if strict else '>='} {low:g}"
        if low == 0:
            what = "a positive finite number" if strict else "a non-negative finite number"
    if not _is_real(value) or not math.isfinite(value):
        raise ValueError(f"{name}: expected {what}, got {value!r}")
    if low is not None and (value <= low if strict else value < low):
        raise ValueError(f"{name}: expected {what}, got {value!r}")
    return value if isinstance(value, int | float) else float(value)


def _as_triple(name: str, value) -> tuple[float, float, float]:
    if _is_real(value):
        if not math.isfinite(value):
            raise ValueError(f"{name}: expected a finite number or 3 finite numbers, got {value!r}")
        return (float(value),) * 3
    if isinstance(value, str | bytes | bool) or not isinstance(value, Iterable):
        raise ValueError(f"{name}: expected a number or 3 numbers, got {value!r}")
    items = tuple(value)
    if len(items) != 3:
        raise ValueError(
            f"{name}: expected 3 values (normal, load_carrying, in_activity), got {len(items)}"
        )
    if not all(_is_real(v) and math.isfinite(v) for v in items):
        raise ValueError(f"{name}: expected 3 finite numbers, got {value!r}")
    return tuple(float(v) for v in items)


def _layout_spec(value) -> str:
    """A layout name or path as a string, checked by loading it (errors name the file)."""
    if isinstance(value, PathLike):
        value = fspath(value)
    if not isinstance(value, str) or not value:
        raise ValueError(f"layout: expected a layout name or a TOML path, got {value!r}")
    if value != "open":
        from .layouts import load_layout  # the layouts are data beside the config

        load_layout(value)
    return value


def _as_point(name: str, value) -> tuple[float, float]:
    if isinstance(value, str | bytes) or not isinstance(value, Iterable):
        raise ValueError(f"{name}: expected (x, y), got {value!r}")
    items = tuple(value)
    if len(items) != 2 or not all(_is_real(v) and math.isfinite(v) for v in items):
        raise ValueError(f"{name}: expected (x, y) of 2 finite numbers, got {value!r}")
    return tuple(float(v) for v in items)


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
        layout: the site (:mod:`casn_marl.layouts`): a shipped name (``"open"``,
            ``"corridor"``, ``"room"``, ``"site"``) or a layout TOML file. ``"open"`` is
            today's world; any other places the robot and the workers in its regions
            (``scenario`` aside) and the ORCA humans avoid its obstacles.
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
    layout: str = "open"
    extra: dict = field(default_factory=dict, repr=False)

    def __post_init__(self) -> None:
        self.validate()

    # -- validation -------------------------------------------------------------------------
    def validate(self) -> None:
        """Raise ``ValueError`` naming the first invalid field.

        Numbers must be finite and of a number type (Python or numpy; bools are not
        numbers here), flags must be bools, names must be among the listed choices.
        numpy scalars are stored as Python ones.
        """
        if self.extra:
            raise ValueError(f"unknown config field(s): {sorted(self.extra)}")
        self._validate_counts()
        for name, choices in (
            ("scenario", SCENARIOS),
            ("action_frame", ACTION_FRAMES),
            ("reward", REWARDS),
            ("kinematics", KINEMATICS),
            ("robot_action", ROBOT_ACTIONS),
            ("aggregation", AGGREGATIONS),
        ):
            value = getattr(self, name)
            if not isinstance(value, str) or value not in choices:
                raise ValueError(f"{name}: unknown {value!r}; choose one of {choices}")
            setattr(self, name, str(value))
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
        for name in (
            "randomize_attributes",
            "static_in_activity",
            "humans_see_robot",
            "observe_worker_type",
        ):
            value = getattr(self, name)
            if not isinstance(value, bool | _np_bool):
                raise ValueError(f"{name}: expected True or False, got {value!r}")
            setattr(self, name, bool(value))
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
            setattr(self, name, _real(name, getattr(self, name), low=0, strict=True))
        for name in ("timeout_margin", "orca_safety_space", "uniform_zone"):
            setattr(self, name, _real(name, getattr(self, name), low=0))
        for name in ("success_reward", "collision_penalty", "worker_goal_reward"):
            setattr(self, name, _real(name, getattr(self, name)))
        if self.timeout_margin >= self.time_limit:
            raise ValueError(
                f"timeout_margin: must be smaller than time_limit, got "
                f"{self.timeout_margin!r} >= time_limit={self.time_limit!r}"
            )
        self.gamma = _real("gamma", self.gamma, low=0, strict=True)
        if self.gamma > 1:
            raise ValueError(f"gamma: expected 0 < gamma <= 1, got {self.gamma!r}")
        if not _is_int(self.max_neighbors) or self.max_neighbors < 0:
            raise ValueError(
                f"max_neighbors: expected a non-negative int, got {self.max_neighbors!r}"
            )
        self.max_neighbors = int(self.max_neighbors)
        self.zones = _as_triple("zones", self.zones)
        if any(z < 0 for z in self.zones):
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
            setattr(self, name, _as_point(name, getattr(self, name)))
        self.layout = _layout_spec(self.layout)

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
        if not _is_int(self.max_humans) or self.max_humans < 0:
            raise ValueError(f"max_humans: expected a non-negative int, got {self.max_humans!r}")
        self.max_humans = int(self.max_humans)
        if max(counts) > self.max_humans:
            raise ValueError(f"n_humans: {max(counts)} exceeds max_humans={self.max_humans}")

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
        """A validated copy with ``changes`` applied."""
        data = {k: v for k, v in asdict(self).items() if k != "extra"}
        data.update(changes)
        return CrowdConfig.from_kwargs(**data)
