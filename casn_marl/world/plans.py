"""The workers' plans in a world: written at a reset, advanced by the step's rule.

A worker on a site may follow a plan (:mod:`casn_marl.behaviours`): the goals it takes in
turn, ``waypoints [B, N, W, 2]`` with ``waypoint_count``, ``waypoint_index`` and
``waypoint_loop [B, N]`` (state fields of :class:`~casn_marl.world.state.CrowdWorldState`).
Each reset writes its envs' plans from that reset's crowd (its config's layout: a
curriculum stage may carry another one); the step advances them with
:func:`~casn_marl.world.rules.advance_waypoints`. The open world has no plans (W = 0) and
runs none of this.
"""

from __future__ import annotations

import torch

from ..config import CrowdConfig

__all__ = ["PLAN_FIELDS", "plan_width_of", "write_plans"]

#: The plans' state fields (optional in a ``state_dict``: the open world saves none).
PLAN_FIELDS = ("waypoints", "waypoint_count", "waypoint_index", "waypoint_loop")


def plan_width_of(config: CrowdConfig) -> int:
    """W, the plan points a world of ``config`` allocates (0 in the open world; a reset
    whose layout needs more grows them)."""
    if config.layout == "open":
        return 0
    from ..layout_sampling import plan_width
    from ..layouts import load_layout

    return plan_width(load_layout(config.layout))


def write_plans(world, env_ids: torch.Tensor, crowd) -> bool:
    """Write the plans of ``crowd`` (a :class:`~casn_marl.scenarios.Crowd` ``[E]``,
    without plans: none) into ``world``'s envs ``env_ids [E]``, growing its W when the
    crowd's plans are longer.

    Returns:
        whether ``world`` may now hold plans (the step then runs the rule).
    """
    had = world._plans
    if crowd.waypoints is None:
        if had:  # these envs' workers no longer follow plans
            world.waypoint_count[env_ids] = 0
            world.waypoint_index[env_ids] = 0
            world.waypoint_loop[env_ids] = False
        return had
    b, n, w = world.waypoints.shape[:3]
    e, _, wc = crowd.waypoints.shape[:3]
    if wc > w:  # a layout of longer plans than the world's: grow W, padding the others
        grown = world.waypoints.new_zeros(b, n, wc, 2)
        grown[:, :, :w] = world.waypoints
        world.waypoints, w = grown, wc
    plans = crowd.waypoints.to(world.waypoints.dtype)
    if wc < w:
        plans = torch.cat([plans, plans.new_zeros(e, n, w - wc, 2)], 2)
    world.waypoints[env_ids] = plans
    world.waypoint_count[env_ids] = crowd.waypoint_count
    world.waypoint_index[env_ids] = 0
    world.waypoint_loop[env_ids] = crowd.waypoint_loop
    return had or bool(crowd.waypoint_count.any())
