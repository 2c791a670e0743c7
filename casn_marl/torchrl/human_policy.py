"""The scripted workers as a TensorDict module: :class:`HumanPolicyModule`, what
:meth:`CASNEnv.human_policy_module <casn_marl.torchrl.CASNEnv.human_policy_module>` gives."""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

from ..config import CrowdConfig
from ..humans import CrowdState
from ..world import WORKER_OWN_DIM, read_worker_own

__all__ = ["HumanPolicyModule"]


# The CrowdState fields of a site, read from the world (each env's own).
_SITE_FIELDS = (
    "obstacles",
    "polygons",
    "equipment_position",
    "equipment_velocity",
    "equipment_radius",
    "equipment_active",
)

# What the module reads, under the workers' group.
_READ = (
    ("observation", "own"),
    ("observation", "others"),
    ("observation", "others_mask"),
    ("mask",),
)


class HumanPolicyModule(TensorDictModuleBase):
    """A scripted :class:`~casn_marl.humans.HumanPolicy` as a TensorDict module.

    Reads ``("worker", "observation", "own" [*, N, 12] | "others" [*, N, N + 1, 5] |
    "others_mask" [*, N, N + 1])`` and ``("worker", "mask") [*, N]``; writes
    ``("worker", "action") [*, N, 2]``. The crowd state is rebuilt from the observation
    exactly (positions, velocities, goals, radii, v_pref, types; the robot from the
    workers' "others" rows), so the velocities equal those the env computes inside
    ``_step``. On a site (a ``world`` with obstacles or equipment) the state also takes
    each env's own obstacles and vehicles from the world as they are now (the layout its
    episode started in, not the config's), as the world's own policy call does; the
    tensordict's rows must then be the world's ``[B]`` envs. Policies with per-episode
    state (``reset``) are not supported here.

    Args:
        policy: a :class:`~casn_marl.humans.HumanPolicy`.
        config: the env's :class:`~casn_marl.config.CrowdConfig`.
        group: the workers' group name (the env's ``worker_group``; ``"worker"`` above).
        world: the env's :class:`~casn_marl.world.CrowdWorld`, whose per-env obstacles
            and equipment the policy sees; None: none (the policy's own or the config
            layout's obstacles, :func:`~casn_marl.humans.policies.policy_polygons`).
    """

    in_keys = [
        ("worker", "observation", "own"),
        ("worker", "observation", "others"),
        ("worker", "observation", "others_mask"),
        ("worker", "mask"),
    ]
    out_keys = [("worker", "action")]

    def __init__(self, policy, config: CrowdConfig, group: str = "worker", world=None):
        super().__init__()
        if policy is None:
            raise ValueError("human_policy_module: the env has no scripted human policy")
        self.policy = policy
        self.config = config
        self.group = group
        self.world = world
        if group != "worker":  # the class's keys, renamed for this instance
            self.in_keys = [(group, *key) for key in _READ]
            self.out_keys = [(group, "action")]

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        own = tensordict.get((self.group, "observation", "own"))
        others = tensordict.get((self.group, "observation", "others"))
        seen = tensordict.get((self.group, "observation", "others_mask"))
        active = tensordict.get((self.group, "mask"))
        lead = own.shape[:-2]
        n = own.shape[-2]
        own, others = own.reshape(-1, n, WORKER_OWN_DIM), others.reshape(-1, n, n + 1, 5)
        seen, active = seen.reshape(-1, n, n + 1), active.reshape(-1, n)
        # Every worker that sees the robot holds the same row of it: take the first one's.
        first = seen[:, :, n].to(torch.int8).argmax(dim=1)
        robot = others[torch.arange(own.shape[0], device=own.device), first, n]  # [B', 5]
        col = read_worker_own(own)
        state = CrowdState(
            position=col["position"],
            velocity=col["velocity"],
            goal=col["goal"],
            radius=col["radius"],
            v_pref=col["v_pref"],
            worker_type=col["worker_type"],
            active=active,
            static=torch.zeros_like(active),
            robot_position=robot[:, 0:2],
            robot_velocity=robot[:, 2:4],
            robot_radius=robot[:, 4],
            robot_visible=self.config.humans_see_robot,
            time_step=self.config.time_step,
            config=self.config,
            **self._site_fields(own.shape[0]),
        )
        action = self.policy(state).to(own.dtype)
        tensordict.set((self.group, "action"), action.reshape(*lead, n, 2))
        return tensordict

    def _site_fields(self, rows: int) -> dict:
        """The :class:`~casn_marl.humans.CrowdState` fields of each env's obstacles and
        equipment, from :attr:`world` (none in a world without either: the open world's
        state is unchanged). ``rows``: the tensordict's flattened batch, which must be the
        world's B envs."""
        world = self.world
        if world is None or (world.obstacles is None and world.equipment_radius.shape[1] == 0):
            return {}
        if rows != world.batch_size:
            raise ValueError(
                f"human_policy_module: on a site it reads each env's obstacles and equipment "
                f"from the world, so the tensordict must hold its {world.batch_size} envs "
                f"(got {rows} rows)"
            )
        crowd = world.crowd_state()
        return {k: getattr(crowd, k) for k in _SITE_FIELDS}
