"""The RVO2 reference human policy on the ``pyrvo`` binding (``pip install casn-marl[rvo2]``).

It is the ground truth our batched ORCA is tested against, and an ablation choice.
It loops over environments and agents in Python by nature: one RVO2 simulator per env.
"""

from __future__ import annotations

import torch

try:
    import pyrvo
except ImportError as exc:  # pragma: no cover - exercised only without the extra
    raise ImportError("the 'rvo2' human policy needs pyrvo: pip install casn-marl[rvo2]") from exc

from ..orca_obstacles import TIME_HORIZON_OBST, shared_polygons
from .base import CrowdState, HumanPolicy, preferred_velocity
from .policies import RADIUS_INFLATION, _safety_space, _with_robot, policy_polygons

__all__ = ["RVO2Policy"]


class RVO2Policy(HumanPolicy):
    """CrowdNav's ORCA humans computed by RVO2 itself, one simulator per environment.

    Each call re-feeds every simulator with the current positions, velocities and preferred
    velocities (the world, not RVO2, integrates positions) and runs one ``do_step``.

    Args:
        config, safety_space: as :class:`~casn_marl.humans.ORCAPolicy`.
        obstacles: polygons every simulator holds (``add_obstacle`` each, then
            ``process_obstacles``), as :class:`~casn_marl.humans.ORCAPolicy` takes them
            (None: each env's own, :attr:`CrowdState.polygons
            <casn_marl.humans.CrowdState>`, in a world with obstacles, else the config's
            ``layout``'s).
        time_horizon_obst: RVO2's ``timeHorizonObst`` (s).
    """

    name = "rvo2"

    def __init__(
        self,
        config=None,
        *,
        safety_space: float | None = None,
        obstacles=None,
        time_horizon_obst: float = TIME_HORIZON_OBST,
    ):
        self.safety_space = _safety_space(config, safety_space)
        self.obstacles = None if obstacles is None else shared_polygons(obstacles)
        self.time_horizon_obst = float(time_horizon_obst)
        self._sims: dict[int, tuple[object, list[int]]] = {}

    def reset(self, state: CrowdState, env_ids: torch.Tensor) -> None:
        for b in env_ids.tolist():
            self._sims.pop(b, None)

    def _sim(self, state, b, slots):
        sim, known = self._sims.get(b, (None, None))
        if sim is None or known != slots:
            cfg = state.config
            sim = pyrvo.RVOSimulator(
                state.time_step,
                cfg.neighbor_dist,
                cfg.max_neighbors,
                cfg.time_horizon,
                self.time_horizon_obst,
                0.3,
                1.0,
            )
            if self.obstacles is None and state.polygons is not None:
                polygons = state.polygons[b]  # the env's own (the world's layouts)
            else:
                polygons = policy_polygons(self, cfg)
            for polygon in polygons:
                sim.add_obstacle(polygon)
            if polygons:
                sim.process_obstacles()
            for _ in slots:
                sim.add_agent((0.0, 0.0))
            self._sims[b] = (sim, slots)
        return sim

    def act(self, state):
        cfg = state.config
        pos, vel, radius, active = _with_robot(state)
        pref = preferred_velocity(state)
        n = state.position.shape[1]
        if state.robot_visible:
            pref = torch.cat([pref, state.robot_velocity[:, None]], dim=1)
        speed = (
            torch.cat([state.v_pref, state.robot_velocity.norm(dim=-1)[:, None]], dim=1)
            if state.robot_visible
            else state.v_pref
        )
        pos_c, vel_c, pref_c = (t.detach().cpu().double() for t in (pos, vel, pref))
        radius_c, speed_c = radius.detach().cpu().double(), speed.detach().cpu().double()
        out = torch.zeros(pos.shape[0], n, 2, dtype=torch.float64)
        for b in range(pos.shape[0]):
            slots = active[b].nonzero().squeeze(1).tolist()
            if not slots:
                continue
            sim = self._sim(state, b, slots)
            for k, i in enumerate(slots):
                sim.set_agent_position(k, tuple(pos_c[b, i].tolist()))
                sim.set_agent_velocity(k, tuple(vel_c[b, i].tolist()))
                sim.set_agent_pref_velocity(k, tuple(pref_c[b, i].tolist()))
                sim.set_agent_radius(
                    k, float(radius_c[b, i]) + RADIUS_INFLATION + self.safety_space
                )
                sim.set_agent_max_speed(k, float(speed_c[b, i]))
                sim.set_agent_neighbor_dist(k, cfg.neighbor_dist)
                sim.set_agent_max_neighbors(k, cfg.max_neighbors)
                sim.set_agent_time_horizon(k, cfg.time_horizon)
            sim.do_step()
            for k, i in enumerate(slots):
                if i < n:
                    v = sim.get_agent_velocity(k)
                    out[b, i, 0], out[b, i, 1] = v.x, v.y
        return out.to(dtype=state.position.dtype, device=state.position.device)
