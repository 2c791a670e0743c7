"""The world's state, each field declared once.

Three dataclasses share the field declarations by inheritance:

* :class:`WorkerFields`: the workers' tensors, shared by the two views below;
* :class:`WorldState` (``WorkerFields`` + the robot + the clock): what the rules of
  :mod:`casn_marl.world.rules` read, with free leading dims;
* :class:`CrowdWorldState` (``WorldState`` + the bookkeeping): every state tensor of a
  :class:`~casn_marl.world.CrowdWorld`, which allocates its attributes from it and builds
  its ``state_dict`` from its :func:`~dataclasses.fields`.

:class:`~casn_marl.humans.CrowdState`, what a human policy reads, is ``WorkerFields`` plus
the robot's position, velocity and radius and the crowd's settings.

Each field carries its shape after ``[B]`` (``()``, ``(2,)``, ``("N",)`` or
``("N", 2)``; ``"W"``: the plans' points, ``"Q"``: the equipment slots, ``"L"``: their
route legs, see :mod:`casn_marl.world.equipment`), its dtype (``"float"``: the world's)
and its initial value (a number, or the name of a :class:`~casn_marl.config.CrowdConfig`
attribute) in its metadata.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields
from typing import Any

import torch

from ..metrics import EPISODE_SUMS

__all__ = [
    "WorkerFields",
    "WorldState",
    "CrowdWorldState",
    "STATE_FIELDS",
    "OPTIONAL_STATE_FIELDS",
    "WORLD_STATE_FIELDS",
    "EPISODE_FIELDS",
    "EQUIPMENT_STATE_KEYS",
]

_DTYPES = {"float": None, "int64": torch.int64, "bool": torch.bool}


def _tensor(*shape, dtype: str = "float", fill: float | bool | str = 0, optional: bool = False):
    """A state field: ``[B, *shape]`` (``"N"``: the worker slots, ``"W"``: the plans'
    points) of ``dtype``, starting at ``fill`` (a number, or the name of a config
    attribute); ``optional``: a ``state_dict`` without it (an older one) loads, the field
    at its initial value."""
    return field(metadata={"shape": shape, "dtype": dtype, "fill": fill, "optional": optional})


@dataclass(frozen=True, slots=True)
class WorkerFields:
    """The workers' tensors (leading dims ``[...]``, ``[B]`` in the world).

    Attributes:
        position, velocity, goal: ``[..., N, 2]`` metres, metres per second.
        radius, v_pref: ``[..., N]`` metres, metres per second.
        worker_type: ``[..., N]`` int64 :class:`~casn_marl.worker_types.WorkerType`.
        active: ``[..., N]`` bool; inactive slots take no part in any rule.
    """

    position: torch.Tensor = _tensor("N", 2)
    velocity: torch.Tensor = _tensor("N", 2)
    goal: torch.Tensor = _tensor("N", 2)
    radius: torch.Tensor = _tensor("N", fill="human_radius")
    v_pref: torch.Tensor = _tensor("N", fill="human_v_pref")
    worker_type: torch.Tensor = _tensor("N", dtype="int64")
    active: torch.Tensor = _tensor("N", dtype="bool", fill=False)


@dataclass(frozen=True, slots=True)
class WorldState(WorkerFields):
    """The world's state as one object: what the rules read (references, not copies).

    Leading dims ``[...]`` are free and broadcast: ``[B]`` for the world
    (:meth:`CrowdWorld.state <casn_marl.world.CrowdWorld.state>`); in the SARL lookahead
    the robot's fields are ``[B, A]``, one per candidate action, and the workers'
    ``[B, 1]`` (:meth:`unsqueeze`).

    A plain dataclass, not a tensorclass: one is built every step, so it must be cheap to
    build and read, and its fields broadcast instead of sharing one batch size.

    Attributes:
        robot_position, robot_velocity, robot_goal: ``[..., 2]``.
        robot_heading: ``[...]`` radians; robot_radius, robot_v_pref: ``[...]``.
        time: ``[...]`` seconds elapsed in the episode.
        equipment_position, equipment_velocity: ``[..., Q, 2]`` the vehicles' (m, m/s;
            the velocity is that of the coming step); ``Q`` is 0 without equipment.
        equipment_radius: ``[..., Q]`` m; equipment_active: ``[..., Q]`` bool.

    The workers' fields are those of :class:`WorkerFields`.
    """

    robot_position: torch.Tensor = _tensor(2)
    robot_velocity: torch.Tensor = _tensor(2)
    robot_goal: torch.Tensor = _tensor(2)
    robot_heading: torch.Tensor = _tensor()
    robot_radius: torch.Tensor = _tensor(fill="robot_radius")
    robot_v_pref: torch.Tensor = _tensor(fill="robot_v_pref")
    time: torch.Tensor = _tensor()
    # Moving equipment (casn_marl.world.equipment): zero-size without it.
    equipment_position: torch.Tensor = _tensor("Q", 2)
    equipment_velocity: torch.Tensor = _tensor("Q", 2)
    equipment_radius: torch.Tensor = _tensor("Q")
    equipment_active: torch.Tensor = _tensor("Q", dtype="bool", fill=False)
    #: The env's obstacle segments (:class:`~casn_marl.world.obstacles.Obstacles`,
    #: ``[..., S, 2, 2]`` + mask), or None in a world without obstacles (``open``).
    obstacles: Any = field(default=None, kw_only=True)

    def unsqueeze(self, dim: int) -> WorldState:
        """Every field with a new leading dim of size 1 at ``dim`` (``0 <= dim <=`` the
        number of leading dims), e.g. ``[B] -> [B, 1]`` to broadcast against candidates."""
        obstacles = None if self.obstacles is None else self.obstacles.unsqueeze(dim)
        return WorldState(
            **{k: getattr(self, k).unsqueeze(dim) for k in WORLD_STATE_FIELDS},
            obstacles=obstacles,
        )

    def rows(self, rows) -> WorldState:
        """The rows ``rows [R]`` of the leading dim (``[B] -> [R]``)."""
        obstacles = None if self.obstacles is None else self.obstacles.rows(rows)
        return WorldState(**{k: getattr(self, k)[rows] for k in WORLD_STATE_FIELDS},
                          obstacles=obstacles)  # fmt: skip


@dataclass(frozen=True, slots=True)
class CrowdWorldState(WorldState):
    """Every state tensor of a :class:`~casn_marl.world.CrowdWorld`, ``[B]`` leading dims.

    Attributes:
        static: ``[B, N]`` bool, workers held still whatever their policy says.
        reached: ``[B, N]`` bool, workers that reached their goal this episode.
        done: ``[B]`` bool, envs whose episode ended (frozen until reset).
        seed: ``[B]`` int64, each env's episode seed.
        needs_reset: ``[B]`` bool, envs never reset (or restored without a reset).
        equipment_speed, equipment_loop, equipment_phase: ``[B, Q]`` each vehicle's speed
            (m/s), loop length (m) and metres along the loop at time 0.
        equipment_leg_start, equipment_leg: ``[B, Q, L, 2]`` each route leg's first point
            and vector; equipment_leg_arc: ``[B, Q, L]`` where along the loop each leg
            starts (inf past the route).
        waypoints: ``[B, N, W, 2]`` each worker's plan on a site, the goals it takes in
            turn (:mod:`casn_marl.behaviours`); W is 0 in the open world.
        waypoint_count: ``[B, N]`` int64 plan lengths (0: no plan, the goal is fixed).
        waypoint_index: ``[B, N]`` int64 the point of the plan that is the goal now.
        waypoint_loop: ``[B, N]`` bool, plans walked again and again (shuttle, wander).
    """

    static: torch.Tensor = _tensor("N", dtype="bool", fill=False)
    reached: torch.Tensor = _tensor("N", dtype="bool", fill=False)
    done: torch.Tensor = _tensor(dtype="bool", fill=True)
    seed: torch.Tensor = _tensor(dtype="int64")
    needs_reset: torch.Tensor = _tensor(dtype="bool", fill=True)
    # The equipment's routes (casn_marl.world.equipment).
    equipment_speed: torch.Tensor = _tensor("Q")
    equipment_loop: torch.Tensor = _tensor("Q", fill=1)
    equipment_phase: torch.Tensor = _tensor("Q")
    equipment_leg_start: torch.Tensor = _tensor("Q", "L", 2)
    equipment_leg: torch.Tensor = _tensor("Q", "L", 2)
    equipment_leg_arc: torch.Tensor = _tensor("Q", "L", fill=float("inf"))
    waypoints: torch.Tensor = _tensor("N", "W", 2, optional=True)
    waypoint_count: torch.Tensor = _tensor("N", dtype="int64", optional=True)
    waypoint_index: torch.Tensor = _tensor("N", dtype="int64", optional=True)
    waypoint_loop: torch.Tensor = _tensor("N", dtype="bool", fill=False, optional=True)

    @classmethod
    def allocate(
        cls,
        batch_size: int,
        config,
        dtype,
        device,
        plan_width: int = 0,
        layouts=(),
    ) -> CrowdWorldState:
        """The initial state of ``batch_size`` envs of ``config`` (float fields ``dtype``;
        plans of ``plan_width`` points; equipment slots for the most vehicles of its layout
        and ``layouts``, :func:`~casn_marl.world.equipment.equipment_slots`)."""
        from .equipment import equipment_slots  # late: it reads this module

        q, legs = equipment_slots(config, layouts)  # the most vehicles of any layout
        sizes = {"N": config.max_humans, "W": plan_width, "Q": q, "L": legs}
        tensors = {}
        for f in fields(cls):
            if "shape" not in f.metadata:
                continue
            spec = f.metadata
            shape = (batch_size, *(sizes.get(d, d) for d in spec["shape"]))
            fill = spec["fill"]
            fill = getattr(config, fill) if isinstance(fill, str) else fill
            kind = _DTYPES[spec["dtype"]] or dtype
            tensors[f.name] = torch.full(shape, fill, dtype=kind, device=device)
        return cls(**tensors)


def _tensor_fields(cls) -> tuple[str, ...]:
    """The tensor fields of ``cls`` (the obstacles are not one of them)."""
    return tuple(f.name for f in fields(cls) if "shape" in f.metadata)


#: Every state tensor of a world, in ``state_dict`` order.
STATE_FIELDS = _tensor_fields(CrowdWorldState)
#: The fields an older ``state_dict`` may lack (loaded at their initial values).
OPTIONAL_STATE_FIELDS = tuple(
    f.name for f in fields(CrowdWorldState) if f.metadata.get("optional", False)
)
#: The tensor fields of :class:`WorldState` (positional, in order).
WORLD_STATE_FIELDS = _tensor_fields(WorldState)
#: The running episode sums (:class:`~casn_marl.metrics.EpisodeAccumulator`), saved under
#: ``episode.<name>`` in a world's ``state_dict``.
EPISODE_FIELDS = EPISODE_SUMS
#: The ``state_dict`` entries a world saved before the equipment lacks: a world without
#: equipment loads them as their initial values.
EQUIPMENT_STATE_KEYS = (
    *(f.name for f in fields(CrowdWorldState) if f.name.startswith("equipment_")),
    *(f"episode.{k}" for k in EPISODE_FIELDS if k.endswith("_equipment")),
)
