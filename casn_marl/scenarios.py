"""CrowdNav's scenarios, vectorised over environments and driven by per-env seeds.

Each environment's crowd is a pure function of its episode seed (see :mod:`casn_marl.rng`),
so a seed reproduces the whole crowd in any batch and on any device.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from .config import CrowdConfig
from .rng import uniform

__all__ = ["Crowd", "sample_crowd", "MAX_ATTEMPTS"]

#: Rejection-sampling attempts per worker before the scenario is declared infeasible.
MAX_ATTEMPTS = 1024
# Attempts drawn at once; vectorising the retries keeps the per-env sequential semantics.
_ATTEMPTS_PER_ROUND = 16

# Stream ids keep the random numbers of different purposes independent.
_S_COUNT, _S_TYPE, _S_ATTR, _S_SIDE, _S_START = range(1, 6)
# CrowdNav's discomfort distance, used as the spacing margin of its rejection sampling.
_SPACING = 0.2


@dataclass
class Crowd:
    """A freshly sampled crowd for ``E`` environments and ``N`` worker slots.

    Attributes:
        position: ``[E, N, 2]`` starts.
        goal: ``[E, N, 2]`` goals (a static worker's goal is its work spot).
        radius: ``[E, N]``.
        v_pref: ``[E, N]`` preferred speeds.
        worker_type: ``[E, N]`` int64 :class:`~casn_marl.types.WorkerType` values.
        static: ``[E, N]`` bool, workers that stay at their work spot.
        active: ``[E, N]`` bool, the first ``n_humans`` slots.
    """

    position: torch.Tensor
    goal: torch.Tensor
    radius: torch.Tensor
    v_pref: torch.Tensor
    worker_type: torch.Tensor
    static: torch.Tensor
    active: torch.Tensor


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
        A :class:`Crowd` with ``N = config.max_humans`` slots.

    Raises:
        ValueError: a count above ``max_humans``, or a crowd that rejection sampling
            cannot place (too many workers for the scenario's space).
    """
    seeds = seeds.to(torch.int64)
    device, e, n = seeds.device, seeds.shape[0], config.max_humans
    if n_humans is None:
        n_humans = _draw_counts(config, seeds)
    n_humans = torch.as_tensor(n_humans, device=device).to(torch.int64).expand(e)
    if e and int(n_humans.max()) > n:
        raise ValueError(f"n_humans: {int(n_humans.max())} exceeds max_humans={n}")
    slots = torch.arange(n, device=device)
    active = slots[None, :] < n_humans[:, None]
    worker_type = _draw_types(config, seeds, n)
    static = (worker_type == 2) & active if config.static_in_activity else torch.zeros_like(active)

    if config.randomize_attributes:
        v_pref = 0.5 + uniform(seeds[:, None], _S_ATTR, slots[None, :], 0, dtype=dtype)
        radius = 0.3 + 0.2 * uniform(seeds[:, None], _S_ATTR, slots[None, :], 1, dtype=dtype)
    else:
        v_pref = torch.full((e, n), config.human_v_pref, dtype=dtype, device=device)
        radius = torch.full((e, n), config.human_radius, dtype=dtype, device=device)

    position = torch.zeros(e, n, 2, dtype=dtype, device=device)
    goal = torch.zeros(e, n, 2, dtype=dtype, device=device)
    # The robot occupies its start and goal first, as in CrowdNav.
    placed_start = torch.tensor(config.robot_start, dtype=dtype, device=device).expand(e, 1, 2)
    placed_goal = torch.tensor(config.robot_goal, dtype=dtype, device=device).expand(e, 1, 2)
    placed_radius = torch.full((e, 1), config.robot_radius, dtype=dtype, device=device)
    side = torch.where(uniform(seeds, _S_SIDE, slots[:, None]).T > 0.5, -1.0, 1.0).to(dtype)

    for i in range(n):  # workers are placed one after another: each depends on the earlier ones
        todo = active[:, i].clone()
        start_i = torch.zeros(e, 2, dtype=dtype, device=device)
        goal_i = torch.zeros(e, 2, dtype=dtype, device=device)
        for first in range(0, MAX_ATTEMPTS, _ATTEMPTS_PER_ROUND):
            if not bool(todo.any()):
                break
            idx = todo.nonzero().squeeze(1)
            attempts = torch.arange(first, first + _ATTEMPTS_PER_ROUND, device=device)
            s, g = _candidates(
                config, seeds[idx], i, attempts, v_pref[idx, i], side[idx, i], static[idx, i], dtype
            )  # [E', A, 2]
            min_dist = (radius[idx, i, None] + placed_radius[idx] + _SPACING)[:, None]
            d_start = torch.linalg.vector_norm(s[:, :, None] - placed_start[idx, None], dim=-1)
            if config.scenario == "circle_crossing":
                d_goal = torch.linalg.vector_norm(s[:, :, None] - placed_goal[idx, None], dim=-1)
            else:  # square_crossing checks starts against starts and goals against goals
                d_goal = torch.linalg.vector_norm(g[:, :, None] - placed_goal[idx, None], dim=-1)
            ok = ((d_start >= min_dist) & (d_goal >= min_dist)).all(dim=2)  # [E', A]
            # The first acceptable attempt wins, exactly as a sequential retry loop.
            found = ok.any(dim=1)
            pick = ok.to(torch.int8).argmax(dim=1)
            rows = torch.arange(idx.shape[0], device=device)
            start_i[idx[found]] = s[rows, pick][found]
            goal_i[idx[found]] = g[rows, pick][found]
            todo[idx[found]] = False
        if bool(todo.any()):
            raise ValueError(
                f"n_humans: could not place worker {i} in {config.scenario!r} after "
                f"{MAX_ATTEMPTS} attempts; the crowd is too dense for the scenario"
            )
        position[:, i] = start_i
        goal[:, i] = goal_i
        # Inactive slots are placed nowhere: a far-away, unreachable radius keeps them out.
        r_i = torch.where(active[:, i], radius[:, i], torch.full_like(radius[:, i], -1e6))
        placed_start = torch.cat([placed_start, start_i[:, None]], dim=1)
        placed_goal = torch.cat([placed_goal, goal_i[:, None]], dim=1)
        placed_radius = torch.cat([placed_radius, r_i[:, None]], dim=1)

    return Crowd(position, goal, radius, v_pref, worker_type, static, active)


def _candidates(config, seeds, slot, attempts, v_pref, side, static, dtype):
    """Candidate starts and goals ``[E', A, 2]`` for one slot and attempts ``[A]``."""
    u = uniform(
        seeds[:, None, None],
        _S_START,
        slot,
        attempts[None, :, None],
        torch.arange(7, device=seeds.device)[None, None, :],
        dtype=dtype,
    )  # [E', A, 7]
    v_pref, side, static = v_pref[:, None], side[:, None], static[:, None, None]
    if config.scenario == "circle_crossing":
        angle = u[..., 0] * (2 * math.pi)
        noise = torch.stack([(u[..., 1] - 0.5) * v_pref, (u[..., 2] - 0.5) * v_pref], dim=-1)
        start = config.circle_radius * torch.stack([angle.cos(), angle.sin()], dim=-1) + noise
        goal = -start
        # A static worker's work spot lies inside the crossing area: start == goal.
        spot_r = 0.75 * config.circle_radius * u[..., 5].sqrt()
        spot_a = u[..., 6] * (2 * math.pi)
        spot = spot_r[..., None] * torch.stack([spot_a.cos(), spot_a.sin()], dim=-1)
    else:
        w = config.square_width
        start = torch.stack([u[..., 1] * w * 0.5 * side, (u[..., 2] - 0.5) * w], dim=-1)
        goal = torch.stack([u[..., 3] * w * 0.5 * -side, (u[..., 4] - 0.5) * w], dim=-1)
        spot = (u[..., 5:7] - 0.5) * (0.75 * w)
    start = torch.where(static, spot, start)
    goal = torch.where(static, spot, goal)
    return start, goal
