"""What workers do on a site: cross it, shuttle loads, or work at a spot.

Each worker of a layout (:mod:`casn_marl.layouts`) follows one behaviour:

* ``"cross"``: walk to the goal, by the route's waypoints in order (today's crossing;
  without waypoints the world is unchanged). Done at the goal.
* ``"shuttle"``: walk the route's waypoints to the goal, back by the waypoints to the start,
  and again, for ever (a load carrier between a stack and the work face). Never done.
* ``"stand"``: stand still at the start (a work spot), as ``static_in_activity`` does.
* ``"wander"``: walk slowly (at most the route's ``wander_speed``) between a few points
  within ``wander_radius`` of the start (a work spot), for ever. Never done.

Which behaviour a worker follows: ``CrowdConfig.worker_behaviour[type]`` where given, else
its route's ``behaviour``, else its type's :data:`DEFAULT_BEHAVIOURS`. The plans
(:func:`~casn_marl.layout_sampling.worker_plans`) are a pure function of the episode seed
and the config: the crowd still ignores the robot.
"""

from __future__ import annotations

from collections.abc import Mapping

__all__ = [
    "BEHAVIOURS",
    "DEFAULT_BEHAVIOURS",
    "WANDER_POINTS",
    "WORK_SPOT_RADIUS",
    "check_worker_behaviour",
    "behaviour_codes",
]

#: The behaviours, in code order (``behaviour_codes``).
BEHAVIOURS = ("cross", "shuttle", "stand", "wander")
CROSS, SHUTTLE, STAND, WANDER = range(4)
#: The behaviour of each worker type where neither the config nor the route names one.
DEFAULT_BEHAVIOURS = {"normal": "cross", "load_carrying": "shuttle", "in_activity": "stand"}
#: Points a wandering worker walks between (besides its spot).
WANDER_POINTS = 3
#: A route's ``work_spots`` become spawn regions of this radius (m) around each spot.
WORK_SPOT_RADIUS = 0.2
#: Defaults of a route's ``wander_radius`` (m) and ``wander_speed`` (m/s).
WANDER_RADIUS = 0.5
WANDER_SPEED = 0.3
_TYPES = tuple(DEFAULT_BEHAVIOURS)


def check_worker_behaviour(name: str, value) -> dict[str, str]:
    """``CrowdConfig.worker_behaviour``: a mapping of worker type names to behaviours
    (``{"in_activity": "wander"}``), returned as a plain dict sorted by type.

    Raises:
        ValueError: naming ``name`` and the bad key or value.
    """
    if not isinstance(value, Mapping):
        raise ValueError(
            f"{name}: expected a table of worker type -> behaviour, e.g. "
            f'{{"in_activity": "wander"}}, got {value!r}'
        )
    out = {}
    for key, behaviour in value.items():
        if key not in _TYPES:
            raise ValueError(f"{name}.{key}: unknown worker type; choose one of {list(_TYPES)}")
        if behaviour not in BEHAVIOURS:
            raise ValueError(
                f"{name}.{key}: unknown behaviour {behaviour!r}; choose one of {list(BEHAVIOURS)}"
            )
        out[key] = behaviour
    return {k: out[k] for k in _TYPES if k in out}


def behaviour_codes(overrides: Mapping[str, str] | None) -> tuple[list[int], list[int]]:
    """``(override [3], default [3])``: per worker type (WorkerType order) the config's
    behaviour code (-1: none) and the default one."""
    overrides = overrides or {}
    override = [BEHAVIOURS.index(overrides[t]) if t in overrides else -1 for t in _TYPES]
    return override, [BEHAVIOURS.index(DEFAULT_BEHAVIOURS[t]) for t in _TYPES]


#: The keys a layout route may add for its behaviour.
ROUTE_BEHAVIOUR_KEYS = ("behaviour", "work_spots", "wander_radius", "wander_speed")


def parse_route_behaviour(f, raw: Mapping, where: str) -> dict:
    """A layout route's behaviour fields, checked (``f``: the layout's field checker,
    whose errors name the file and ``where.<key>``).

    Returns:
        ``behaviour`` (a name or None), ``work_spots`` (``((x, y), ...)``),
        ``wander_radius`` (m) and ``wander_speed`` (m/s).
    """
    behaviour = raw.get("behaviour")
    if behaviour is not None:
        behaviour = f.string(behaviour, f"{where}.behaviour")
        if behaviour not in BEHAVIOURS:
            f.fail(f"{where}.behaviour", f"unknown {behaviour!r}; choose one of {list(BEHAVIOURS)}")
    spots = raw.get("work_spots", [])
    if not isinstance(spots, list):
        f.fail(f"{where}.work_spots", f"expected a list of [x, y], got {spots!r}")
    spots = tuple(f.point(p, f"{where}.work_spots[{i}]") for i, p in enumerate(spots))
    out = {"behaviour": behaviour, "work_spots": spots}
    for key, default in (("wander_radius", WANDER_RADIUS), ("wander_speed", WANDER_SPEED)):
        value = f.number(raw.get(key, default), f"{where}.{key}")
        if not 0 < value <= 10.0:
            f.fail(f"{where}.{key}", f"expected a value in (0, 10], got {value}")
        out[key] = value
    return out
