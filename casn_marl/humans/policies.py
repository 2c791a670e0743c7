"""The built-in human policies, each one batched call over ``[B, N]`` workers."""

from __future__ import annotations

import torch

from ..orca_obstacles import TIME_HORIZON_OBST, ObstacleSet, build_obstacles, shared_polygons
from .base import CrowdState, HumanPolicy, preferred_velocity, register_human_policy

__all__ = [
    "ORCAPolicy",
    "SocialForcePolicy",
    "ConstantVelocityPolicy",
    "LinearPolicy",
    "StaticPolicy",
    "orca_agents",
]

# CrowdNav inflates ORCA radii by 0.01 m so agents keep a hair's breadth apart.
RADIUS_INFLATION = 0.01


def _with_robot(state: CrowdState):
    """Worker tensors, plus the robot as slot N when humans see it."""
    pos, vel, radius, active = state.position, state.velocity, state.radius, state.active
    if not state.robot_visible:
        return pos, vel, radius, active
    pos = torch.cat([pos, state.robot_position[:, None]], dim=1)
    vel = torch.cat([vel, state.robot_velocity[:, None]], dim=1)
    radius = torch.cat([radius, state.robot_radius[:, None]], dim=1)
    active = torch.cat([active, torch.ones_like(active[:, :1])], dim=1)
    return pos, vel, radius, active


def orca_agents(state: CrowdState):
    """The agents an ORCA-type policy sees: ``(position, velocity, pref, radius,
    max_speed, active)``, ``[B, N + M, ...]``: the workers (preferring their goal), then
    agents that only need to be seen, not solved (their rows of the result are discarded):
    the robot when humans see it, then the moving equipment, each preferring its own
    velocity at its own speed (as CrowdNav's ORCA sees the visible robot)."""
    pos, vel, radius, active = _with_robot(state)
    pref, max_speed = preferred_velocity(state), state.v_pref
    if state.robot_visible:
        pref = torch.cat([pref, state.robot_velocity[:, None]], dim=1)
        max_speed = torch.cat([max_speed, state.robot_velocity.norm(dim=-1)[:, None]], dim=1)
    if state.has_equipment:
        e_vel = state.equipment_velocity.to(vel.dtype)
        pos = torch.cat([pos, state.equipment_position.to(pos.dtype)], dim=1)
        vel = torch.cat([vel, e_vel], dim=1)
        pref = torch.cat([pref, e_vel], dim=1)
        radius = torch.cat([radius, state.equipment_radius.to(radius.dtype)], dim=1)
        max_speed = torch.cat([max_speed, e_vel.norm(dim=-1)], dim=1)
        active = torch.cat([active, state.equipment_active], dim=1)
    return pos, vel, pref, radius, max_speed, active


def _safety_space(config, given: float | None) -> float:
    """The ORCA radius margin: ``given``, else the config's ``orca_safety_space`` (0
    without a config)."""
    if given is not None:
        return given
    return config.orca_safety_space if config is not None else 0.0


def policy_polygons(policy, config) -> list | tuple:
    """The polygons an ORCA-type policy avoids: its own ``obstacles``, else those of the
    config's ``layout`` (none without a config or for ``open``)."""
    if policy.obstacles is not None:
        return policy.obstacles
    if config is None or getattr(config, "layout", "open") == "open":
        return ()
    from ..layouts import load_layout

    return load_layout(config.layout).polygons


@register_human_policy("orca")
class ORCAPolicy(HumanPolicy):
    """CrowdNav's ORCA humans on :func:`casn_marl.orca.orca_velocities`.

    Radii are inflated by 0.01 m plus ``safety_space``; the preferred velocity points to
    the goal, capped at v_pref; the robot is a neighbour only when it is visible.

    Args:
        config: the :class:`~casn_marl.config.CrowdConfig` (its ORCA safety space).
        safety_space: an explicit radius margin instead.
        compile: solve with the ``torch.compile``'d ORCA (the same bits; about 3x the
            eager rate at B = 4096). It pays for long runs at large B only: the first
            call compiles for minutes, later processes 20-60 s with inductor's on-disk
            cache (``TORCHINDUCTOR_CACHE_DIR``). Not with ``obstacles``.
        obstacles: static polygons every env's workers avoid, RVO2's way: a list of
            vertex lists ``[(x, y), ...]`` in metres, counter-clockwise (two vertices: a
            wall segment). None: each env's own where the state carries them
            (:attr:`CrowdState.obstacles <casn_marl.humans.CrowdState>`, a world with
            obstacles), else those of the config's ``layout`` (none for ``open``); empty:
            none. Without obstacles the solver is the one without.
        time_horizon_obst: RVO2's ``timeHorizonObst`` (s) for the obstacles.
        kernel: what solves the ORCA with obstacles, ``"torch"`` (the definition) or
            ``"numba"`` (compiled loops per agent: the same bits, several times faster;
            CPU and float32; see :func:`casn_marl.orca.orca_velocities`). The views'
            world picks ``"numba"`` for the policy it builds from the name ``"orca"``.
    """

    name = "orca"

    def __init__(
        self,
        config=None,
        *,
        safety_space: float | None = None,
        compile: bool = False,
        obstacles=None,
        time_horizon_obst: float = TIME_HORIZON_OBST,
        kernel: str = "torch",
    ):
        from ..orca import KERNELS

        if kernel not in KERNELS:
            raise ValueError(f"kernel: expected one of {KERNELS}, got {kernel!r}")
        self.kernel = kernel
        self.safety_space = _safety_space(config, safety_space)
        self.compile = bool(compile)
        self.obstacles = None if obstacles is None else shared_polygons(obstacles)
        self.time_horizon_obst = float(time_horizon_obst)
        if self.compile and policy_polygons(self, config):
            raise ValueError("compile: the compiled ORCA has no obstacles; use compile=False")
        self._built: dict = {}  # (polygons, dtype, device) -> the ObstacleSet of batch 1

    def obstacle_set(self, dtype: torch.dtype, device, config=None) -> ObstacleSet | None:
        """The obstacles (:func:`policy_polygons`) processed as RVO2 does, in ``dtype`` on
        ``device``; None without any."""
        polygons = policy_polygons(self, config)
        if not polygons:
            return None
        key = (id(polygons), dtype, str(device))
        if key not in self._built:
            built = build_obstacles([polygons], dtype=dtype, device=device, name="obstacles")
            self._built[key] = (polygons, built)  # keeps the polygons (and their id) alive
        return self._built[key][1]

    def act(self, state):
        from ..orca import orca_velocities

        cfg = state.config
        if self.obstacles is None and state.obstacles is not None:
            obstacles = state.obstacles  # each env's own (the world's layouts)
        else:
            obstacles = self.obstacle_set(state.position.dtype, state.position.device, cfg)
        pos, vel, pref, radius, max_speed, active = orca_agents(state)
        new_v = orca_velocities(
            pos,
            vel,
            pref,
            radius + RADIUS_INFLATION + self.safety_space,
            max_speed,
            active,
            time_step=state.time_step,
            neighbor_dist=cfg.neighbor_dist,
            max_neighbors=cfg.max_neighbors,
            time_horizon=cfg.time_horizon,
            compile=self.compile,
            obstacles=obstacles,
            time_horizon_obst=self.time_horizon_obst,
            solve=state.position.shape[1],  # the workers; the rest are only seen
            kernel=self.kernel,
        )
        # Contiguous, as RVO2's answer is: the world's velocity cap takes a 2-norm, whose
        # last bits torch computes otherwise for a strided operand (the rows of the seen
        # agents past the workers' would make this one strided).
        return new_v[:, : state.position.shape[1]].contiguous()


@register_human_policy("social_force")
class SocialForcePolicy(HumanPolicy):
    """Helbing & Molnar's social force model, integrated over one step.

    ``dv/dt = (v_pref * e_goal - v) / tau + sum_j A exp((r_ij - d_ij) / B) n_ij``,
    the speed capped at v_pref. Defaults (tau 0.5 s, A 2.1, B 0.3 m) are common in
    social-navigation simulators.
    """

    name = "social_force"

    def __init__(
        self, config=None, *, tau: float = 0.5, strength: float = 2.1, range_: float = 0.3
    ):
        self.tau, self.strength, self.range = tau, strength, range_

    def act(self, state):
        pos, vel, radius, active = _with_robot(state)
        n = state.position.shape[1]
        desired = (preferred_velocity(state) - state.velocity) / self.tau
        diff = pos[:, :n, None, :] - pos[:, None, :, :]  # [B, N, M, 2] from j to i
        dist = torch.linalg.vector_norm(diff, dim=-1)
        r_sum = radius[:, :n, None] + radius[:, None, :]
        seen = active[:, None, :] & active[:, :n, None]
        seen = seen & ~torch.eye(n, pos.shape[1], dtype=torch.bool, device=pos.device)[None]
        push = self.strength * torch.exp((r_sum - dist) / self.range)
        unit = diff / dist.clamp_min(1e-6)[..., None]
        repulsion = torch.where(seen[..., None], push[..., None] * unit, 0.0).sum(dim=2)
        new_v = state.velocity + (desired + repulsion) * state.time_step
        speed = torch.linalg.vector_norm(new_v, dim=-1, keepdim=True)
        cap = state.v_pref[..., None]
        return torch.where(speed > cap, new_v * cap / speed.clamp_min(1e-12), new_v)


@register_human_policy("constant_velocity")
class ConstantVelocityPolicy(HumanPolicy):
    """Keep the current velocity; a worker at rest starts with its preferred velocity."""

    name = "constant_velocity"

    def __init__(self, config=None):
        pass

    def act(self, state):
        moving = torch.linalg.vector_norm(state.velocity, dim=-1, keepdim=True) > 0
        return torch.where(moving, state.velocity, preferred_velocity(state))


@register_human_policy("linear")
class LinearPolicy(HumanPolicy):
    """Straight to the goal at v_pref, ignoring everyone (slowing to stop on it)."""

    name = "linear"

    def __init__(self, config=None):
        pass

    def act(self, state):
        return preferred_velocity(state)


@register_human_policy("static")
class StaticPolicy(HumanPolicy):
    """Nobody moves."""

    name = "static"

    def __init__(self, config=None):
        pass

    def act(self, state):
        return torch.zeros_like(state.velocity)
