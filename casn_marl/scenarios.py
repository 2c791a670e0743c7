"""CrowdNav's scenarios, vectorised over environments and driven by per-env seeds.

``circle_crossing`` and ``square_crossing`` place ``n_humans`` workers by CrowdNav's rules;
``mixed`` is CrowdNav's third rule (its ``generate_random_human_position(rule="mixed")``):
each episode is *static* with probability 0.2, or *dynamic*, and draws its own worker count
from CrowdNav's tables (:data:`MIXED_STATIC_COUNTS`, :data:`MIXED_DYNAMIC_COUNTS`: 0 to 5
static workers, 1 to 5 dynamic ones). Static workers stand still in a 4 m x 8 m area
around the crossing (one side of x = 0 each, drawn as in square_crossing), clear of the
robot's start and of each other; a dynamic episode's first two workers cross the circle
and the others the square. Unlike CrowdNav, a static episode of 0 workers has none
(CrowdNav places one dummy worker at (0, -10) because its policies need a human).

Each environment's crowd is a pure function of its episode seed (see :mod:`casn_marl.rng`),
so a seed reproduces the whole crowd in any batch and on any device.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from .config import LIMITS, RANDOM_V_PREF, CrowdConfig
from .rng import uniform

__all__ = [
    "Crowd",
    "RobotStart",
    "sample_crowd",
    "given_crowds",
    "crowd_sizes",
    "MAX_CROWDS",
    "TYPE_NAMES",
    "MAX_ATTEMPTS",
    "MIXED_STATIC_PROBABILITY",
    "MIXED_STATIC_COUNTS",
    "MIXED_DYNAMIC_COUNTS",
    "MIXED_MAX_HUMANS",
]

#: Rejection-sampling attempts per worker before the scenario is declared infeasible.
MAX_ATTEMPTS = 1024
# Attempts drawn at once; vectorising the retries keeps the per-env sequential semantics.
_ATTEMPTS_PER_ROUND = 16
# Attempts per worker of the all-workers-at-once first pass (a multiple of the round): at 10
# circle-crossing workers ~1/2 of the envs need more than 16 for some worker, few more
# than 64.
_FIRST_PASS_ATTEMPTS = 32
# Above this many envs the first pass draws one round only (hashing volume dominates).
_FIRST_PASS_MAX_ENVS = 512

# Stream ids keep the random numbers of different purposes independent.
_S_COUNT, _S_TYPE, _S_ATTR, _S_SIDE, _S_START, _S_MIXED = range(1, 7)
# CrowdNav's discomfort distance, used as the spacing margin of its rejection sampling.
_SPACING = 0.2

#: ``mixed``: the probability that an episode is static (CrowdNav: 0.2).
MIXED_STATIC_PROBABILITY = 0.2
#: ``mixed``: probabilities of 0, 1, ..., 5 workers in a static episode (CrowdNav's table).
MIXED_STATIC_COUNTS = (0.05, 0.2, 0.2, 0.3, 0.1, 0.15)
#: ``mixed``: probabilities of 0, 1, ..., 5 workers in a dynamic episode (CrowdNav's table).
MIXED_DYNAMIC_COUNTS = (0.0, 0.3, 0.3, 0.2, 0.1, 0.1)
#: ``mixed``: the most workers an episode draws (the slots it needs).
MIXED_MAX_HUMANS = len(MIXED_STATIC_COUNTS) - 1
# mixed: the static workers' area (width along x, height along y, m), and how many of a
# dynamic episode's workers cross the circle (the rest cross the square).
_MIXED_AREA = (4.0, 8.0)
_MIXED_CIRCLE_WORKERS = 2
# Layouts of a worker slot: where its candidates come from and which rule accepts them.
_CIRCLE, _SQUARE, _AREA = 0, 1, 2


@dataclass
class Crowd:
    """A freshly sampled crowd for ``E`` environments and ``N`` worker slots.

    Attributes:
        position: ``[E, N, 2]`` starts.
        goal: ``[E, N, 2]`` goals (a static worker's goal is its work spot).
        radius: ``[E, N]``.
        v_pref: ``[E, N]`` preferred speeds.
        worker_type: ``[E, N]`` int64 :class:`~casn_marl.worker_types.WorkerType` values.
        static: ``[E, N]`` bool, workers that stay at their work spot.
        active: ``[E, N]`` bool, the first ``n_humans`` slots.
        waypoints: ``[E, N, W, 2]`` each worker's plan on a site, the goals it takes in
            turn (``goal`` is the first), or None without plans
            (:func:`~casn_marl.layout_sampling.worker_plans`).
        waypoint_count: ``[E, N]`` int64 plan lengths (0: no plan), or None.
        waypoint_loop: ``[E, N]`` bool, plans walked again and again, or None.
    """

    position: torch.Tensor
    goal: torch.Tensor
    radius: torch.Tensor
    v_pref: torch.Tensor
    worker_type: torch.Tensor
    static: torch.Tensor
    active: torch.Tensor
    waypoints: torch.Tensor | None = None
    waypoint_count: torch.Tensor | None = None
    waypoint_loop: torch.Tensor | None = None


def _draw_counts(config: CrowdConfig, seeds: torch.Tensor) -> torch.Tensor:
    counts = torch.tensor(config.human_counts, device=seeds.device)
    pick = (uniform(seeds, _S_COUNT) * len(counts)).long().clamp_max(len(counts) - 1)
    return counts[pick]


def _draw_types(config: CrowdConfig, seeds: torch.Tensor, n: int) -> torch.Tensor:
    slots = torch.arange(n, device=seeds.device)
    u = uniform(seeds[:, None], _S_TYPE, slots[None, :], dtype=torch.float64)
    cdf = torch.tensor(config.type_mix, dtype=torch.float64, device=seeds.device).cumsum(0)
    cdf[-1] = 1.0 + 1e-12
    return torch.searchsorted(cdf, u.contiguous(), right=True).clamp_max(2)


def _draw_mixed(seeds: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """``mixed``: ``still [E]`` bool (a static episode) and its count ``[E]`` int64,
    drawn by inverse CDF from CrowdNav's tables."""
    u = uniform(seeds[:, None], _S_MIXED, torch.arange(2, device=seeds.device), dtype=torch.float64)
    still = u[:, 0] < MIXED_STATIC_PROBABILITY
    tables = torch.tensor(
        [MIXED_DYNAMIC_COUNTS, MIXED_STATIC_COUNTS], dtype=torch.float64, device=seeds.device
    )
    cdf = tables.cumsum(1)[still.long()]  # [E, 6], each env's table
    cdf[:, -1] = 1.0 + 1e-12
    count = torch.searchsorted(cdf, u[:, 1:].contiguous(), right=True)[:, 0]
    return still, count.clamp_max(MIXED_MAX_HUMANS)


def _layout(config: CrowdConfig, still: torch.Tensor, n: int) -> torch.Tensor:
    """``[E, N]`` int64 layout of each slot (_CIRCLE, _SQUARE or _AREA)."""
    e, device = still.shape[0], still.device
    if config.scenario != "mixed":
        kind = _CIRCLE if config.scenario == "circle_crossing" else _SQUARE
        return torch.full((e, n), kind, dtype=torch.int64, device=device)
    slots = torch.arange(n, device=device)
    dynamic = torch.where(slots < _MIXED_CIRCLE_WORKERS, _CIRCLE, _SQUARE).expand(e, n)
    return torch.where(still[:, None], _AREA, dynamic)


def sample_crowd(
    config: CrowdConfig,
    seeds: torch.Tensor,
    n_humans: torch.Tensor | None = None,
    *,
    dtype: torch.dtype = torch.float32,
) -> Crowd:
    """Sample starts, goals, types and attributes of the workers of ``E`` environments.

    Args:
        config: the world configuration (scenario, radii, type mix...).
        seeds: ``[E]`` int64 episode seeds.
        n_humans: ``[E]`` worker counts; drawn from ``config.n_humans`` by seed if None.
        dtype: floating dtype of the result.

    Returns:
        A :class:`Crowd` with ``N = config.max_humans`` slots. On a site (``config.layout``
        not ``"open"``) the layout's routes place it instead of the scenario
        (:func:`~casn_marl.layout_sampling.sample_layout_crowd`), clear of the robot's
        start and goal of :func:`layout_robot` and, at time 0, of the layout's vehicles
        (:func:`~casn_marl.layout_sampling.vehicle_starts`).

    Raises:
        ValueError: a count above ``max_humans``, counts given to ``mixed`` (which draws
            its own), or a crowd that rejection sampling cannot place (too many workers
            for the scenario's space).
    """
    seeds = seeds.to(torch.int64)
    if config.layout != "open":  # a site: its regions and obstacles place the crowd
        from .layout_sampling import (
            behaviour_table,
            sample_layout_crowd,
            vehicle_starts,
            worker_plans,
        )
        from .layouts import load_layout

        layout = load_layout(config.layout)
        t = layout.cached_tensors(dtype, seeds.device)
        start, goal = layout_robot(t, config, seeds, dtype)
        placed = sample_layout_crowd(
            t, config, seeds, n_humans, robot_start=start, robot_goal=goal, dtype=dtype,
            behaviours=behaviour_table(layout, config, seeds.device),
            vehicles=vehicle_starts(config, seeds, dtype),
        )  # fmt: skip
        return worker_plans(layout, config, seeds, placed)  # what each worker does there
    active, worker_type, static, v_pref, radius, still = crowd_attributes(
        config, seeds, n_humans, dtype
    )
    n = config.max_humans
    side = _side_of(seeds, n, dtype)
    kind = _layout(config, still, n)
    position, goal = _place(config, seeds, active, radius, v_pref, side, static, kind, dtype)
    return Crowd(position, goal, radius, v_pref, worker_type, static, active)


def layout_robot(t, config: CrowdConfig, seeds: torch.Tensor, dtype):
    """The robot's start and goal ``[E, 2]`` in a layout (its tensors ``t``): drawn in its
    robot regions by seed, the start clear of the vehicles at time 0, or the config's
    where it has none."""
    from .layout_sampling import sample_robot, vehicle_starts

    if bool((t.region_role == 0).any()):
        vehicles = vehicle_starts(config, seeds, dtype)
        return sample_robot(t, seeds, config.robot_radius, dtype=dtype, vehicles=vehicles)
    e = seeds.shape[0]
    like = dict(dtype=dtype, device=seeds.device)
    start = torch.tensor(config.robot_start, **like).expand(e, 2)
    return start, torch.tensor(config.robot_goal, **like).expand(e, 2)


def layout_robot_start(config: CrowdConfig, seeds: torch.Tensor, dtype) -> RobotStart:
    """The robot of ``E`` episodes in the config's (non-open) layout, by seed: the start
    and goal :func:`sample_crowd` kept the workers clear of."""
    from .layouts import load_layout

    t = load_layout(config.layout).cached_tensors(dtype, seeds.device)
    start, goal = layout_robot(t, config, seeds.to(torch.int64), dtype)
    e = seeds.shape[0]
    like = dict(dtype=dtype, device=seeds.device)
    return RobotStart(
        start, goal, torch.full((e,), config.robot_v_pref, **like),
        torch.full((e,), config.robot_radius, **like),
    )  # fmt: skip


def crowd_attributes(config: CrowdConfig, seeds: torch.Tensor, n_humans, dtype):
    """Everything of :func:`sample_crowd` but the places, by seed: ``(active, worker_type,
    static, v_pref, radius)`` ``[E, N]`` each and ``still`` ``[E]`` (a static ``mixed``
    episode)."""
    device, e, n = seeds.device, seeds.shape[0], config.max_humans
    still = torch.zeros(e, dtype=torch.bool, device=device)
    if config.scenario == "mixed":
        if n_humans is not None:
            raise ValueError(
                "n_humans: scenario 'mixed' draws each episode's worker count (CrowdNav's "
                "rule); counts cannot be given (a curriculum of counts needs another scenario)"
            )
        still, n_humans = _draw_mixed(seeds)
    elif n_humans is None:
        n_humans = _draw_counts(config, seeds)
    n_humans = torch.as_tensor(n_humans, device=device).to(torch.int64).expand(e)
    if e and int(n_humans.max()) > n:
        raise ValueError(f"n_humans: {int(n_humans.max())} exceeds max_humans={n}")
    slots = torch.arange(n, device=device)
    active = slots[None, :] < n_humans[:, None]
    worker_type = _draw_types(config, seeds, n)
    static = (worker_type == 2) & active if config.static_in_activity else torch.zeros_like(active)
    static = static | (still[:, None] & active)  # mixed: a static episode's workers

    if config.randomize_attributes:
        v_low, v_high = RANDOM_V_PREF  # v_high - v_low is exactly 1.0: the bits of U(0, 1)
        u = uniform(seeds[:, None], _S_ATTR, slots[None, :], 0, dtype=dtype)
        v_pref = v_low + (v_high - v_low) * u
        radius = 0.3 + 0.2 * uniform(seeds[:, None], _S_ATTR, slots[None, :], 1, dtype=dtype)
    else:
        v_pref = torch.full((e, n), config.human_v_pref, dtype=dtype, device=device)
        radius = torch.full((e, n), config.human_radius, dtype=dtype, device=device)
    return active, worker_type, static, v_pref, radius, still


def _side_of(seeds, n, dtype):
    """``[E, N]`` +-1: the side of x = 0 each square_crossing worker starts on."""
    slots = torch.arange(n, device=seeds.device)
    return torch.where(uniform(seeds, _S_SIDE, slots[:, None]).T > 0.5, -1.0, 1.0).to(dtype)


def _robot_placed(config, e, dtype, device):
    """The robot's start, goal ``[E, 1, 2]`` and radius ``[E, 1]``, placed first (CrowdNav)."""
    start = torch.tensor(config.robot_start, dtype=dtype, device=device).expand(e, 1, 2)
    goal = torch.tensor(config.robot_goal, dtype=dtype, device=device).expand(e, 1, 2)
    return start, goal, torch.full((e, 1), config.robot_radius, dtype=dtype, device=device)


def _accept(s, g, r_i, kind_i, placed_start, placed_goal, placed_radius):
    """``[E', A]`` bool: candidates ``s, g [E', A, 2]`` of radius ``r_i [E']`` and layout
    ``kind_i [E']`` clear of the placed agents ``[E', P, 2]`` (radii ``[E', P]``) by
    CrowdNav's rule for the layout."""
    min_dist = (r_i[:, None] + placed_radius + _SPACING)[:, None]
    # circle_crossing checks the start against starts and goals; square_crossing checks
    # starts against starts and goals against goals; mixed's static area starts against
    # starts only. One norm call for all.
    other = torch.where((kind_i == _CIRCLE)[:, None, None], s, g)
    diff = torch.cat(
        [s[:, :, None] - placed_start[:, None], other[:, :, None] - placed_goal[:, None]], 2
    )
    d = torch.linalg.vector_norm(diff, dim=-1)  # [E', A, 2P]
    p = placed_radius.shape[1]
    clear = d >= min_dist.repeat(1, 1, 2)
    clear[..., p:] |= (kind_i == _AREA)[:, None, None]
    return clear.all(dim=2)


def _place(config, seeds, active, radius, v_pref, side, static, kind, dtype):
    """Starts and goals ``[E, N, 2]`` by CrowdNav's rejection sampling, per env exactly
    the sequential retry loop: worker after worker, the first acceptable attempt wins.

    The first attempts of every worker are drawn at once (64 for a few envs, 16 for many:
    hashing the candidates is most of the cost there); only the acceptance test is
    sequential over the N workers (each depends on the earlier ones). Where a worker finds
    nothing among them, further rounds of ``_ATTEMPTS_PER_ROUND`` run for those envs only.

    Raises:
        ValueError: a worker not placed after ``MAX_ATTEMPTS`` attempts.
    """
    e, n = active.shape
    device = seeds.device
    first = _FIRST_PASS_ATTEMPTS if e <= _FIRST_PASS_MAX_ENVS else _ATTEMPTS_PER_ROUND
    slots = torch.arange(n, device=device)
    s_all, g_all = _candidates(
        config, seeds, slots, torch.arange(first, device=device), v_pref, side, static, kind,
        dtype,
    )  # fmt: skip  # [E, N, A, 2]
    # The robot occupies its start and goal first, as in CrowdNav.
    start0, goal0, radius0 = _robot_placed(config, e, dtype, device)
    placed_start = torch.cat([start0, torch.zeros(e, n, 2, dtype=dtype, device=device)], 1)
    placed_goal = torch.cat([goal0, torch.zeros(e, n, 2, dtype=dtype, device=device)], 1)
    placed_radius = torch.cat([radius0, torch.zeros(e, n, dtype=dtype, device=device)], 1)
    rows = torch.arange(e, device=device)
    for i in range(n):
        p = i + 1  # agents placed so far: the robot and workers 0 .. i-1
        s, g = s_all[:, i], g_all[:, i]
        ok = _accept(
            s, g, radius[:, i], kind[:, i], placed_start[:, :p], placed_goal[:, :p],
            placed_radius[:, :p],
        )  # fmt: skip
        pick = ok.to(torch.int8).argmax(dim=1)
        here = active[:, i]
        start_i = torch.where(here[:, None], s[rows, pick], 0.0)
        goal_i = torch.where(here[:, None], g[rows, pick], 0.0)
        todo = here & ~ok.any(dim=1)
        for start in range(first, MAX_ATTEMPTS, _ATTEMPTS_PER_ROUND):
            if not bool(todo.any()):
                break
            idx = todo.nonzero().squeeze(1)
            attempts = torch.arange(start, start + _ATTEMPTS_PER_ROUND, device=device)
            s, g = _candidates(
                config, seeds[idx], slots[i : i + 1], attempts, v_pref[idx, i : i + 1],
                side[idx, i : i + 1], static[idx, i : i + 1], kind[idx, i : i + 1], dtype,
            )  # fmt: skip
            s, g = s[:, 0], g[:, 0]  # [E', A, 2]
            ok = _accept(
                s, g, radius[idx, i], kind[idx, i], placed_start[idx, :p], placed_goal[idx, :p],
                placed_radius[idx, :p],
            )  # fmt: skip
            found = ok.any(dim=1)
            pick = ok.to(torch.int8).argmax(dim=1)
            sub = torch.arange(idx.shape[0], device=device)
            start_i[idx[found]] = s[sub, pick][found]
            goal_i[idx[found]] = g[sub, pick][found]
            todo[idx[found]] = False
        if bool(todo.any()):
            raise ValueError(
                f"n_humans: could not place worker {i} in {config.scenario!r} after "
                f"{MAX_ATTEMPTS} attempts; the crowd is too dense for the scenario"
            )
        placed_start[:, p] = start_i
        placed_goal[:, p] = goal_i
        # Inactive slots are placed nowhere: a far-away, unreachable radius keeps them out.
        placed_radius[:, p] = torch.where(here, radius[:, i], -1e6)
    return placed_start[:, 1:].clone(), placed_goal[:, 1:].clone()


def _candidates(config, seeds, slots, attempts, v_pref, side, static, kind, dtype):
    """Candidate starts and goals ``[E', S, A, 2]`` for slots ``[S]`` and attempts ``[A]``
    of ``seeds [E']`` (``v_pref``, ``side``, ``static``, ``kind``: ``[E', S]``).

    Each attempt has 7 uniform components (a pure function of seed, slot, attempt and
    component); only those the scenario's layouts read are hashed, which is most of the
    cost. A slot takes the candidates of its layout (``kind``).
    """
    layouts = {"circle_crossing": (_CIRCLE,), "square_crossing": (_SQUARE,)}.get(
        config.scenario, (_CIRCLE, _SQUARE, _AREA)
    )
    spots = config.static_in_activity  # without static workers no work spot is read
    comps = {(_CIRCLE,): (0, 1, 2), (_SQUARE,): (1, 2, 3, 4)}.get(layouts, (0, 1, 2, 3, 4))
    comps = comps + ((5, 6) if spots else ())
    drawn = uniform(
        seeds[:, None, None, None],
        _S_START,
        slots[None, :, None, None],
        attempts[None, None, :, None],
        torch.tensor(comps, device=seeds.device)[None, None, None, :],
        dtype=dtype,
    )  # [E', S, A, len(comps)]
    u = dict(zip(comps, drawn.unbind(-1), strict=True))
    v_pref, side, static = v_pref[..., None], side[..., None], static[..., None, None]
    kind = kind[..., None, None]  # [E', S, 1, 1]
    start = goal = spot = None
    if _CIRCLE in layouts:
        angle = u[0] * (2 * math.pi)
        noise = torch.stack([(u[1] - 0.5) * v_pref, (u[2] - 0.5) * v_pref], dim=-1)
        start = config.circle_radius * torch.stack([angle.cos(), angle.sin()], dim=-1) + noise
        goal = -start
        if spots:  # a static worker's work spot lies inside the crossing area
            spot_r = 0.75 * config.circle_radius * u[5].sqrt()
            spot_a = u[6] * (2 * math.pi)
            spot = spot_r[..., None] * torch.stack([spot_a.cos(), spot_a.sin()], dim=-1)
    if _SQUARE in layouts:
        w = config.square_width
        square_start = torch.stack([u[1] * w * 0.5 * side, (u[2] - 0.5) * w], dim=-1)
        square_goal = torch.stack([u[3] * w * 0.5 * -side, (u[4] - 0.5) * w], dim=-1)
        square_spot = (torch.stack([u[5], u[6]], dim=-1) - 0.5) * (0.75 * w) if spots else None
        if start is None:
            start, goal, spot = square_start, square_goal, square_spot
        else:
            square = kind == _SQUARE
            start = torch.where(square, square_start, start)
            goal = torch.where(square, square_goal, goal)
            spot = torch.where(square, square_spot, spot) if spots else None
    if spots:  # start == goal == the work spot
        start = torch.where(static, spot, start)
        goal = torch.where(static, spot, goal)
    if _AREA in layouts:  # mixed's static workers: start == goal, in the 4 m x 8 m area
        width, height = _MIXED_AREA
        area = torch.stack([u[1] * width * 0.5 * side, (u[2] - 0.5) * height], dim=-1)
        start = torch.where(kind == _AREA, area, start)
        goal = torch.where(kind == _AREA, area, goal)
    return start, goal


# -- given crowds ----------------------------------------------------------------------------
#: A crowd's ``type`` names, in :class:`~casn_marl.worker_types.WorkerType` order.
TYPE_NAMES = ("normal", "load_carrying", "in_activity")


@dataclass
class RobotStart:
    """The robot of ``E`` given crowds: ``position``, ``goal`` ``[E, 2]``; ``v_pref``,
    ``radius`` ``[E]``."""

    position: torch.Tensor
    goal: torch.Tensor
    v_pref: torch.Tensor
    radius: torch.Tensor


#: The most crowds one call (or one crowd file) may give: each plays one episode at once.
MAX_CROWDS = 10_000


def _show(value) -> str:
    """``repr(value)``, cut to 80 characters (a 400-digit number stays one readable line)."""
    text = repr(value)
    return text if len(text) <= 80 else f"{text[:60]}...({len(text)} characters)"


def _number(value) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool)


def _point(where: str, value) -> list[float]:
    # Bounded before the float conversion: a 400-digit int is refused, not overflowed.
    bound = LIMITS["coordinate"]
    ok = isinstance(value, list | tuple) and len(value) == 2 and all(map(_number, value))
    if not ok or not all(-bound <= v <= bound for v in value):  # NaN fails too
        raise ValueError(
            f"{where}: expected [x, y], two finite numbers with |x|, |y| <= {bound:g} m, "
            f"got {_show(value)}"
        )
    return [float(v) for v in value]


def _positive(where: str, value, limit: str) -> float:
    bound = LIMITS[limit]
    if not _number(value) or not 0 < value <= bound:
        raise ValueError(
            f"{where}: expected a finite number > 0 and <= {bound:g}, got {_show(value)}"
        )
    return float(value)


def crowd_sizes(crowds, where: str = "crowds") -> list[int]:
    """Each crowd's number of workers, after checking the outer shape of ``crowds``: a
    list of at most :data:`MAX_CROWDS` dicts whose ``workers`` are lists of at
    most ``LIMITS["humans"]`` (1024) entries. What :func:`given_crowds` checks first, and
    what an evaluation sizes its worker slots from before any allocation.

    Raises:
        ValueError: naming ``where``, the crowd's index and the limit.
    """
    if not isinstance(crowds, list | tuple):
        raise ValueError(f"{where}: expected a list of crowd dicts, got {type(crowds).__name__}")
    if len(crowds) > MAX_CROWDS:
        raise ValueError(f"{where}: {len(crowds)} crowds, above the limit of {MAX_CROWDS}")
    sizes, most = [], LIMITS["humans"]
    for c, crowd in enumerate(crowds):
        rows = crowd.get("workers") if isinstance(crowd, dict) else None
        if not isinstance(rows, list | tuple):
            _fields(f"{where}[{c}]", crowd, ("robot", "workers"), ())  # names what is missing
            raise ValueError(f"{where}[{c}].workers: expected a list, got {type(rows).__name__}")
        if len(rows) > most:
            raise ValueError(
                f"{where}[{c}].workers: {len(rows)} workers, above the limit of {most} (max_humans)"
            )
        sizes.append(len(rows))
    return sizes


def _fields(where: str, spec, required: tuple[str, ...], optional: tuple[str, ...]) -> dict:
    if not isinstance(spec, dict):
        raise ValueError(f"{where}: expected a dict, got {type(spec).__name__}")
    missing = [k for k in required if k not in spec]
    if missing:
        raise ValueError(f"{where}: missing field(s) {missing}")
    unknown = sorted(set(spec) - set(required) - set(optional))
    if unknown:
        raise ValueError(f"{where}: unknown field(s) {unknown}; expected {[*required, *optional]}")
    return spec


def given_crowds(
    config: CrowdConfig, crowds, seeds: torch.Tensor, *, dtype=torch.float32
) -> tuple[Crowd, RobotStart]:
    """The :class:`Crowd` and :class:`RobotStart` of ``E`` given crowds, validated.

    Each crowd is ``{"robot": {"position": [x, y], "goal": [x, y], "v_pref": v,
    "radius": r}, "workers": [{"position", "goal", "v_pref", "radius", "type"?}, ...],
    "layout"?: name}`` (JSON's shape). ``v_pref`` and ``radius`` default to the config's;
    a worker's ``type`` (one of :data:`TYPE_NAMES`) is drawn from its env's seed as usual
    when absent. Workers fill slots ``0 .. len - 1``; ``in_activity`` workers stand still
    when ``config.static_in_activity``. A crowd's ``layout``, if given, must be the
    config's (the same file). On a layout with obstacles, no robot or worker may start
    with its disc overlapping an obstacle, nor have its goal inside one.

    Args:
        config: the world's configuration (``max_humans`` slots, defaults).
        crowds: a list of ``E`` crowd dicts.
        seeds: ``[E]`` int64 episode seeds (the types drawn where absent).
        dtype: floating dtype of the result.

    Raises:
        ValueError: naming the crowd's index and the field (``crowds[2].workers[0].goal``).
    """
    crowd_sizes(crowds)
    e, n, device = len(crowds), config.max_humans, seeds.device
    if seeds.shape != (e,):
        raise ValueError(f"seeds: expected shape [{e}], one per crowd, got {list(seeds.shape)}")
    robot = {"position": [], "goal": [], "v_pref": [], "radius": []}
    workers = {"position": [], "goal": [], "v_pref": [], "radius": [], "type": []}
    counts = []
    for c, crowd in enumerate(crowds):
        where = f"crowds[{c}]"
        _fields(where, crowd, ("robot", "workers"), ("layout",))
        if "layout" in crowd:
            _same_layout(f"{where}.layout", crowd["layout"], config.layout)
        r = _fields(f"{where}.robot", crowd["robot"], ("position", "goal"), ("v_pref", "radius"))
        robot["position"].append(_point(f"{where}.robot.position", r["position"]))
        robot["goal"].append(_point(f"{where}.robot.goal", r["goal"]))
        robot["v_pref"].append(
            _positive(f"{where}.robot.v_pref", r.get("v_pref", config.robot_v_pref), "speed")
        )
        robot["radius"].append(
            _positive(f"{where}.robot.radius", r.get("radius", config.robot_radius), "radius")
        )
        rows = crowd["workers"]
        if not isinstance(rows, list | tuple):
            raise ValueError(f"{where}.workers: expected a list, got {type(rows).__name__}")
        if len(rows) > n:
            raise ValueError(f"{where}.workers: {len(rows)} workers, above max_humans={n} slots")
        counts.append(len(rows))
        pad = [[0.0, 0.0]] * (n - len(rows))
        position, goal, v_pref, radius, kind = [], [], [], [], []
        for i, w in enumerate(rows):
            at = f"{where}.workers[{i}]"
            _fields(at, w, ("position", "goal"), ("v_pref", "radius", "type"))
            position.append(_point(f"{at}.position", w["position"]))
            goal.append(_point(f"{at}.goal", w["goal"]))
            v_pref.append(_positive(f"{at}.v_pref", w.get("v_pref", config.human_v_pref), "speed"))
            radius.append(_positive(f"{at}.radius", w.get("radius", config.human_radius), "radius"))
            t = w.get("type")
            if t is not None and not (isinstance(t, str) and t in TYPE_NAMES):
                raise ValueError(f"{at}.type: expected one of {list(TYPE_NAMES)}, got {_show(t)}")
            kind.append(-1 if t is None else TYPE_NAMES.index(t))
        workers["position"].append(position + pad)
        workers["goal"].append(goal + pad)
        workers["v_pref"].append(v_pref + [config.human_v_pref] * (n - len(rows)))
        workers["radius"].append(radius + [config.human_radius] * (n - len(rows)))
        workers["type"].append(kind + [-1] * (n - len(rows)))
    f = dict(dtype=dtype, device=device)
    shaped = lambda rows, *shape: torch.tensor(rows, **f).reshape(e, *shape)
    active = torch.arange(n, device=device)[None] < torch.tensor(counts, device=device)[:, None]
    given = torch.tensor(workers["type"], dtype=torch.int64, device=device).reshape(e, n)
    worker_type = torch.where(given >= 0, given, _draw_types(config, seeds, n))
    static = (worker_type == 2) & active if config.static_in_activity else torch.zeros_like(active)
    crowd = Crowd(
        position=shaped(workers["position"], n, 2),
        goal=shaped(workers["goal"], n, 2),
        radius=shaped(workers["radius"], n),
        v_pref=shaped(workers["v_pref"], n),
        worker_type=worker_type,
        static=static,
        active=active,
    )
    start = RobotStart(
        position=shaped(robot["position"], 2),
        goal=shaped(robot["goal"], 2),
        v_pref=shaped(robot["v_pref"]),
        radius=shaped(robot["radius"]),
    )
    # The bounds keep every value finite in float32; this holds them to it in ``dtype``.
    for name, value in (*vars(crowd).items(), *vars(start).items()):
        if value is None:  # a given crowd carries no plans
            continue
        if value.is_floating_point() and not bool(torch.isfinite(value).all()):
            raise ValueError(f"crowds: a {name} is not finite in {dtype}")
    if config.layout != "open":
        _clear_of_obstacles(config.layout, crowd, start)
    return crowd, start


def _same_layout(where: str, value, layout: str) -> None:
    """A given crowd's ``layout`` must name the world's."""
    from .layouts import same_layout

    if not isinstance(value, str) or not value:
        raise ValueError(f"{where}: expected a layout name or a TOML path, got {_show(value)}")
    try:
        same = same_layout(value, layout)
    except ValueError as exc:
        raise ValueError(f"{where}: {exc}") from None
    if not same:
        raise ValueError(f"{where}: the crowd is for layout {value!r}, the world's is {layout!r}")


def _clear_of_obstacles(layout: str, crowd: Crowd, robot: RobotStart) -> None:
    """Refuse a start whose disc overlaps an obstacle of ``layout``, or a goal inside
    one, naming the first such crowd and field (one clearance call for every point)."""
    from .layouts import clearance, load_layout

    t = load_layout(layout).cached_tensors(torch.float64)
    if t.vertices.shape[0] == 0:
        return
    e, n = crowd.active.shape
    points = torch.cat(  # [E, 1 + N, 2, 2]: (robot, workers) x (position, goal)
        [
            torch.stack((robot.position, robot.goal), 1)[:, None],
            torch.stack((crowd.position, crowd.goal), 2),
        ],
        1,
    ).double()
    radius = torch.cat((robot.radius[:, None], crowd.radius), 1).double().cpu()
    gap = clearance(t, points.cpu())  # [E, 1 + N, 2] m
    live = torch.cat((torch.ones(e, 1, dtype=torch.bool), crowd.active.cpu()), 1)
    bad = torch.stack((gap[..., 0] < radius, gap[..., 1] < 0), -1) & live[..., None]
    if not bool(bad.any()):
        return
    c, i, k = (int(v) for v in bad.nonzero()[0])
    who = f"crowds[{c}].robot" if i == 0 else f"crowds[{c}].workers[{i - 1}]"
    what = ("position", "goal")[k]
    point = [round(v, 6) for v in points[c, i, k].tolist()]
    if k == 0 and float(gap[c, i, 0]) >= 0:
        raise ValueError(
            f"{who}.{what}: {point} is {float(gap[c, i, 0]):.3f} m from an obstacle of layout "
            f"{layout!r}, closer than its radius {float(radius[c, i]):g} m"
        )
    raise ValueError(f"{who}.{what}: {point} lies inside an obstacle of layout {layout!r}")
