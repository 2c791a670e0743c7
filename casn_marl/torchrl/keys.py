"""The key layout of :class:`~casn_marl.torchrl.CASNEnv`: one table of (key, spec, getter).

:func:`key_table` lists every TensorDict key the env reads or writes for its options
(``observation_mode``, ``workers_as_agents``, ``robot_policy``, ``info_dtype``), each with
its unbatched spec and, for outputs, the getter that reads its value from a step's
:class:`Frame`. :class:`Layout` builds both the env's specs and every reset's and step's
output TensorDict from that one table, so a key cannot be declared in one and missed in
the other. The table is built once, at construction; a step calls one getter per key.

Spec shapes are unbatched (TorchRL expands them to ``[B]``): the ``"robot"`` group has an
agent dim of 1, the ``"worker"`` group one of N (``max_humans``), ``"curriculum"`` none.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import torch
from tensordict import TensorDict
from torchrl.data import Binary, Bounded, Categorical, Composite, TensorSpec, Unbounded

from ..actions import N_ACTIONS
from ..config import RANDOM_V_PREF
from ..metrics import COLLISION_KEYS, EPISODE_KEYS, STEP_INFO_KEYS
from ..observations import (
    WORKER_PARTS,
    flatten,
    robot_flat_dim,
    robot_part_shapes,
    robot_parts,
    worker_flat_dim,
)
from ..world import WORKER_OTHER_DIM, WORKER_OWN_DIM
from ..world.rules import WORKER_EVENT_KEYS

__all__ = ["Entry", "Frame", "Layout", "key_table"]

#: The spec kinds, one ``full_<kind>_spec`` each.
KINDS = ("observation", "action", "reward", "done")


@dataclass(frozen=True, slots=True)
class Entry:
    """One key of the layout.

    Attributes:
        key: the nested TensorDict key.
        kind: one of :data:`KINDS`: the spec it belongs to.
        spec: its unbatched leaf spec.
        get: ``frame -> tensor`` of the value with its ``[B, ...]`` dims, or None where
            it has no value in this frame (a reset's reward); None for the inputs
            (actions).
    """

    key: tuple[str, ...]
    kind: str
    spec: TensorSpec
    get: Callable[[Frame], torch.Tensor | None] | None = None


class Frame:
    """What the getters read: the world's outputs of one reset or step, already in the
    env's layout (``B`` envs, ``N`` worker slots).

    Attributes:
        obs: the world's robot observation parts (``[B, ...]`` each).
        wobs: the worker observation parts (``[B, N, ...]`` each) or None.
        done, terminated, truncated: ``[B]`` bool.
        reward: ``[B]`` or None (at reset); worker_reward: ``[B, N]`` or None.
        info: the ``("robot", "info")`` entries, ``[B, ...]`` each.
        episode: the ``("robot", "episode")`` entries, ``[B, ...]`` each.
        worker_info: the workers' per-step events (``StepResult.worker_info``,
            ``[B, N]`` bool each), or None (a reset: none happened).
        env: the :class:`~casn_marl.torchrl.CASNEnv` (its world and curriculum state).
    """

    __slots__ = (
        "obs",
        "wobs",
        "done",
        "terminated",
        "truncated",
        "reward",
        "worker_reward",
        "info",
        "episode",
        "worker_info",
        "env",
    )


class _Rows:
    """The table being built: its entries in output order and its groups' shapes."""

    def __init__(self, groups: dict[tuple[str, ...], tuple[int, ...]]):
        self.entries: list[Entry] = []
        self.groups = groups

    def add(self, key, kind, spec, get=None) -> None:
        self.entries.append(Entry(key, kind, spec, get))

    def each(self, prefix, kind, specs: dict, getter) -> None:
        """One entry per ``name -> spec`` of ``specs`` under ``prefix``, read by
        ``getter(name)``."""
        for name, spec in specs.items():
            self.add((*prefix, name), kind, spec, getter(name))


def _per_robot(field: str):
    """A getter factory: ``name -> (frame -> frame.<field>[name])`` with the robot
    group's agent dim (``[B, ...] -> [B, 1, ...]``)."""
    return lambda name: lambda fr: getattr(fr, field)[name].unsqueeze(1)


_DONE = ("done", "terminated", "truncated")


def key_table(env) -> tuple[list[Entry], dict[tuple[str, ...], tuple[int, ...]]]:
    """``(entries, groups)`` of ``env`` (a :class:`~casn_marl.torchrl.CASNEnv` whose
    ``config``, ``observation_mode``, ``workers_as_agents``, ``robot_policy``,
    ``info_dtype``, ``dtype``, ``num_envs`` and ``device`` are set): every key in output
    order, and the unbatched shape of every group (``("robot",) -> (1,)``, ...)."""
    cfg, b, dev, f = env.config, env.num_envs, env.device, env.dtype
    m = env.info_dtype
    one = (1,)  # the robot group: one agent

    def flag(*shape):
        return Categorical(2, shape=shape, dtype=torch.bool, device=dev)

    def real(*shape):
        return Unbounded(shape=shape, dtype=f, device=dev)

    def integer(*shape):
        return Unbounded(shape=shape, dtype=torch.int64, device=dev)

    def metric(default):  # every metric in one float dtype with info_dtype
        return default if m is None else (lambda *s: Unbounded(shape=s, dtype=m, device=dev))

    metric_flag, metric_int, metric_real = metric(flag), metric(integer), metric(real)
    rows = _Rows(
        {
            ("robot",): one,
            ("robot", "observation"): one,
            ("robot", "info"): one,
            ("robot", "episode"): one,
            ("curriculum",): (),
        }
    )
    rows.each(
        (),
        "done",
        {key: flag(*one) for key in _DONE},
        lambda key: lambda fr: getattr(fr, key).view(b, 1).clone(),
    )

    # -- the robot group ----------------------------------------------------------------
    robot = ("robot",)
    obstacles = env.world.obstacles is not None  # a site's obstacle parts too
    q = env.world.equipment_radius.shape[1]  # and its vehicles' rows (Q slots)
    if env.observation_mode == "flat":
        order = robot_parts(cfg, obstacles, q)
        rows.add(
            ("robot", "observation"),
            "observation",
            real(*one, robot_flat_dim(cfg, obstacles, q)),
            lambda fr: flatten(fr.obs, order, lead=1).unsqueeze(1),
        )
    else:
        parts = {
            name: (
                Binary(shape[0], shape=(*one, *shape), dtype=torch.bool, device=dev)
                if name.endswith("_mask")
                else real(*one, *shape)
            )
            for name, shape in robot_part_shapes(cfg, obstacles, q).items()
        }
        rows.each((*robot, "observation"), "observation", parts, _per_robot("obs"))
    info_specs = {
        "min_separation": metric_real(*one),
        "violation": metric_flag(*one, 3),
        "violation_separation": metric_real(*one, 3),
        "event": metric_int(*one),
        "violation_equipment": metric_flag(*one),
        "violation_separation_equipment": metric_real(*one),
        "collision": metric_flag(*one),
        "success": metric_flag(*one),
        "timeout": metric_flag(*one),
        **{key: metric_flag(*one) for key in COLLISION_KEYS},
    }
    assert tuple(info_specs) == STEP_INFO_KEYS
    worker_info = dict(info_specs) if m is not None else None
    if m is None:  # an int64 seed among the infos; a float could not hold every seed
        info_specs["episode_seed"] = integer(*one)
    rows.each((*robot, "info"), "observation", info_specs, _per_robot("info"))
    episode_specs = {
        "success": metric_flag(*one),
        "collision": metric_flag(*one),
        "timeout": metric_flag(*one),
        "nav_time": metric_real(*one),
        "steps": metric_int(*one),
        "violation_steps": metric_int(*one, 3),
        "violation_separation_sum": metric_real(*one, 3),
        "discounted_return": metric_real(*one),
        **{key: metric_flag(*one) for key in COLLISION_KEYS},
    }
    assert tuple(episode_specs) == EPISODE_KEYS
    if q:  # the equipment zone's sums, in a world with equipment only
        episode_specs["violation_steps_equipment"] = metric_int(*one)
        episode_specs["violation_separation_sum_equipment"] = metric_real(*one)
    rows.each((*robot, "episode"), "observation", episode_specs, _per_robot("episode"))
    rows.each(
        robot,
        "done",
        {key: flag(*one, 1) for key in _DONE},
        lambda key: lambda fr: getattr(fr, key).view(b, 1, 1),
    )
    if env.robot_policy is None:  # a scripted robot neither acts nor learns
        rows.add(("robot", "action"), "action", _robot_action_spec(cfg, f, dev))
        rows.add(
            ("robot", "reward"),
            "reward",
            real(*one, 1),
            lambda fr: None if fr.reward is None else fr.reward.view(b, 1, 1),
        )
    if m is not None:
        rows.add(
            ("robot", "episode_seed"),
            "observation",
            integer(*one),
            lambda fr: fr.env.world.seed.view(b, 1).clone(),
        )

    curriculum = {"stage": integer(), "n_humans": integer(), "replay": flag()}
    rows.each(
        ("curriculum",),
        "observation",
        curriculum,
        lambda name: lambda fr: getattr(fr.env, f"_{name}").clone(),
    )
    if env.workers_as_agents:
        _worker_rows(rows, env, worker_info)
    return rows.entries, rows.groups


def _robot_action_spec(cfg, f: torch.dtype, dev) -> TensorSpec:
    """``("robot", "action")``: one of 81 indices, or a velocity (speed and rotation for
    the unicycle) ``[1, 2]``."""
    one = (1,)
    if cfg.robot_action == "discrete":
        return Categorical(N_ACTIONS, shape=one, dtype=torch.int64, device=dev)
    if cfg.kinematics == "holonomic":
        v = cfg.robot_v_pref
        return Bounded(-v, v, shape=(*one, 2), dtype=f, device=dev)
    low = torch.tensor([0.0, -math.pi / 4]).expand(*one, 2)
    high = torch.tensor([cfg.robot_v_pref, math.pi / 4]).expand(*one, 2)
    return Bounded(low, high, shape=(*one, 2), dtype=f, device=dev)


def _worker_rows(rows: _Rows, env, info_specs) -> None:
    """The ``"worker"`` group's keys (``workers_as_agents``); ``info_specs``: the robot's
    info specs when they are repeated for every worker (``info_dtype``), else None."""
    cfg, n, b, dev, f = env.config, env.config.max_humans, env.num_envs, env.device, env.dtype
    wn = (n,)
    g = env.worker_group
    worker = (g,)
    rows.groups[worker] = rows.groups[(*worker, "observation")] = wn

    def flag(*shape):
        return Categorical(2, shape=shape, dtype=torch.bool, device=dev)

    def real(*shape):
        return Unbounded(shape=shape, dtype=f, device=dev)

    if env.observation_mode == "flat":
        rows.add(
            (g, "observation"),
            "observation",
            real(*wn, worker_flat_dim(cfg)),
            lambda fr: flatten(fr.wobs, WORKER_PARTS, lead=2),
        )
    else:
        parts = {
            "own": real(*wn, WORKER_OWN_DIM),
            "others": real(*wn, n + 1, WORKER_OTHER_DIM),
            "others_mask": Binary(n + 1, shape=(*wn, n + 1), dtype=torch.bool, device=dev),
        }
        rows.each(
            (*worker, "observation"), "observation", parts, lambda name: lambda fr: fr.wobs[name]
        )
    rows.add((g, "mask"), "observation", flag(*wn), lambda fr: fr.env.world.active.clone())
    # Randomized workers prefer up to RANDOM_V_PREF[1]; the world caps each at its own.
    v_max = RANDOM_V_PREF[1] if cfg.randomize_attributes else cfg.human_v_pref
    velocity = Bounded(-v_max, v_max, shape=(*wn, 2), dtype=f, device=dev)
    rows.add((g, "action"), "action", velocity)
    rows.each(worker, "done", {key: flag(*wn, 1) for key in _DONE}, _worker_done(env))
    rows.add(
        (g, "reward"),
        "reward",
        real(*wn, 1),
        lambda fr: None if fr.worker_reward is None else fr.worker_reward.unsqueeze(-1),
    )
    rows.groups[(*worker, "info")] = wn
    if info_specs is not None:  # the env's infos as every worker sees them
        # The robot's "collision_worker" and "collision_equipment" are not repeated: a
        # worker's own events of those names (its overlap with another worker, its hit by
        # a vehicle) are below.
        specs = {
            name: Unbounded(shape=(*wn, *spec.shape[1:]), dtype=spec.dtype, device=dev)
            for name, spec in info_specs.items()
            if name not in WORKER_EVENT_KEYS
        }

        def seen_by_every_worker(name):
            rest = specs[name].shape[1:]
            return lambda fr: fr.info[name].unsqueeze(1).expand(b, n, *rest).clone()

        rows.each((*worker, "info"), "observation", specs, seen_by_every_worker)
    # Each worker's own events of the step (a logger averages them: rates per worker-step).
    m = env.info_dtype
    event = (lambda: flag(*wn)) if m is None else (lambda: Unbounded(wn, dtype=m, device=dev))
    cast = (lambda t: t) if m is None else (lambda t: t.to(m))

    def own_event(name):
        def get(fr):
            if fr.worker_info is None:
                return cast(torch.zeros(b, n, dtype=torch.bool, device=dev))
            return cast(fr.worker_info[name].clone())

        return get

    names = (*WORKER_EVENT_KEYS, "ended")
    rows.each((*worker, "info"), "observation", {k: event() for k in names}, own_event)


def _worker_done(env):
    """The getter factory of the workers' ``done / terminated / truncated`` ``[B, N, 1]``:
    the env's flags for every worker (``episode_end="robot"``), or each worker's own
    (``"workers"``): terminated at its goal (inactive slots when the env terminates),
    truncated at the timeout if not terminated."""
    b, n = env.num_envs, env.config.max_humans
    if env.config.episode_end == "robot":
        return lambda key: lambda fr: getattr(fr, key).view(b, 1, 1).expand(b, n, 1).clone()

    def flags(fr):
        world = fr.env.world
        terminated = (world.reached & world.active) | fr.terminated[:, None]
        truncated = fr.truncated[:, None] & ~terminated
        return {"terminated": terminated, "truncated": truncated, "done": terminated | truncated}

    return lambda key: lambda fr: flags(fr)[key].unsqueeze(-1)


class Layout:
    """The specs and the outputs of one table (:func:`key_table`).

    Args:
        entries: the table, in output order.
        groups: the unbatched shape of every group key.
        batch_size: ``[B]``, the env batch.
        device: the env's device.
    """

    def __init__(self, entries, groups, batch_size: torch.Size, device):
        self.entries = tuple(entries)
        self.groups = dict(groups)
        self.batch_size = torch.Size(batch_size)
        self.device = device
        # The output tree: (batch size, [(name, getter or subtree)]), inputs left out.
        self._tree = self._subtree((), [e for e in self.entries if e.get is not None])

    def specs(self) -> dict[str, Composite]:
        """``kind -> Composite`` (unbatched) for every kind of :data:`KINDS`."""
        out = {}
        for kind in KINDS:
            root = Composite({}, shape=(), device=self.device)
            for entry in self.entries:
                if entry.kind != kind:
                    continue
                node = root
                for i in range(1, len(entry.key)):
                    prefix = entry.key[:i]
                    if prefix[-1] not in node.keys():
                        shape = self.groups[prefix]
                        node[prefix[-1]] = Composite({}, shape=shape, device=self.device)
                    node = node[prefix[-1]]
                node[entry.key[-1]] = entry.spec
            out[kind] = root
        return out

    def _subtree(self, prefix: tuple[str, ...], entries: list[Entry]):
        depth = len(prefix)
        children: dict[str, list[Entry] | Entry] = {}
        for entry in entries:
            name = entry.key[depth]
            if len(entry.key) == depth + 1:
                children[name] = entry
            else:
                children.setdefault(name, []).append(entry)
        shape = torch.Size((*self.batch_size, *self.groups.get(prefix, ())))
        return shape, [
            (name, c.get if isinstance(c, Entry) else self._subtree((*prefix, name), c))
            for name, c in children.items()
        ]

    def output(self, frame: Frame) -> TensorDict:
        """The output TensorDict ``[B]`` of ``frame``: every entry's getter, nested."""
        return self._build(self._tree, frame)

    def _build(self, tree, frame: Frame) -> TensorDict:
        shape, children = tree
        out = {}
        for name, child in children:
            if type(child) is tuple:
                out[name] = self._build(child, frame)
            else:
                value = child(frame)
                if value is not None:
                    out[name] = value
        # Tensors already on the device with the right leading dims: built without
        # TensorDict's per-entry checks.
        return TensorDict._new_unsafe(out, batch_size=shape, device=self.device)
