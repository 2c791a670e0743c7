"""The paper's metrics: per-step flags, per-episode sums, and the table row.

One implementation serves the PettingZoo infos, the TorchRL TensorDicts and
:func:`summarize`. Definitions follow CrowdNav's explorer:

* duration (``avg_duration_s``) is averaged over **successful** episodes only;
* a step violates zone *z* when some active worker of type *z* is closer than its zone
  radius, surface to surface, on a step that did not end in success, collision or timeout
  (CrowdNav counts "danger" only on such steps);
* violation frequency is violating steps over all steps of all episodes;
* violation distance is the mean, over violating steps, of the smallest separation to a
  worker of that type.
"""

from __future__ import annotations

import operator
from collections.abc import Mapping
from enum import IntEnum

import torch

from .arrays import TORCH, namespace

__all__ = [
    "Event",
    "SUMMARY_KEYS",
    "TABLE_KEYS",
    "COLLISION_KINDS",
    "COLLISION_KEYS",
    "COLLISION_RATE_KEYS",
    "SUMMARY_INPUT_KEYS",
    "EPISODE_KEYS",
    "EQUIPMENT_EPISODE_KEYS",
    "EQUIPMENT_SUMMARY_KEYS",
    "EPISODE_SUMS",
    "STEP_INFO_KEYS",
    "ZONE_KEYS",
    "step_metrics",
    "start_metrics",
    "EpisodeAccumulator",
    "summarize",
    "collision_line",
    "format_markdown_row",
]


class Event(IntEnum):
    """What a step ended in, in CrowdNav's order of precedence (timeout first)."""

    NONE = 0
    VIOLATION = 1
    SUCCESS = 2
    COLLISION = 3
    TIMEOUT = 4


#: The paper's table columns (:func:`format_markdown_row`), in its order.
TABLE_KEYS = (
    "avg_duration_s",
    "success_rate",
    "collision_rate",
    "timeout_rate",
    "violation_freq_small",
    "violation_freq_medium",
    "violation_freq_large",
    "violation_dist_small",
    "violation_dist_medium",
    "violation_dist_large",
    "episodes",
)

#: What a collision hit: each is a per-step info and episode key ``collision_<name>``
#: (bool; the step's ``collision`` is their OR) and a summary rate ``collision_rate_<name>``.
COLLISION_KINDS = ("worker", "equipment", "obstacle")
#: The per-step info and per-episode entries of :data:`COLLISION_KINDS`.
COLLISION_KEYS = tuple(f"collision_{k}" for k in COLLISION_KINDS)
#: The summary's collision rates by what was hit.
COLLISION_RATE_KEYS = tuple(f"collision_rate_{k}" for k in COLLISION_KINDS)

#: The moving equipment's zone (``equipment_zone``), counted as a worker type's zone is:
#: violating steps over all steps, and the mean smallest separation on them.
EQUIPMENT_SUMMARY_KEYS = ("violation_freq_equipment", "violation_dist_equipment")

#: The keys of :func:`summarize`: the table's (:data:`TABLE_KEYS`), then the collision
#: rates by what was hit, then the equipment zone's figures.
SUMMARY_KEYS = (*TABLE_KEYS, *COLLISION_RATE_KEYS, *EQUIPMENT_SUMMARY_KEYS)

#: The per-episode entries :func:`summarize` reads (all of ``EPISODE_KEYS`` but the return).
SUMMARY_INPUT_KEYS = (
    "success",
    "collision",
    "timeout",
    "nav_time",
    "steps",
    "violation_steps",
    "violation_separation_sum",
)

#: The per-episode entries written on the done step.
EPISODE_KEYS = (*SUMMARY_INPUT_KEYS, "discounted_return", *COLLISION_KEYS)
#: The per-episode entries of a world with moving equipment only (its ``Q > 0``): the
#: steps that violated a vehicle's zone, and the sum of their smallest separations.
#: :func:`summarize` reads them where given; without them its equipment figures are None.
EQUIPMENT_EPISODE_KEYS = ("violation_steps_equipment", "violation_separation_sum_equipment")


#: The per-step info of every view, in this order: :func:`step_metrics`'s entries, then
#: the step's outcome flags.
STEP_INFO_KEYS = (
    "min_separation",
    "violation",
    "violation_separation",
    "event",
    "violation_equipment",
    "violation_separation_equipment",
    "collision",
    "success",
    "timeout",
    *COLLISION_KEYS,
)
#: Entries with one column per work zone, ``[..., 3]`` (small, medium, large).
ZONE_KEYS = ("violation", "violation_separation", "violation_steps", "violation_separation_sum")


def step_metrics(
    separation: torch.Tensor,
    worker_type: torch.Tensor,
    active: torch.Tensor,
    zones: torch.Tensor,
    collision: torch.Tensor,
    success: torch.Tensor,
    timeout: torch.Tensor,
) -> dict[str, torch.Tensor]:
    """Per-step figures from the separations of one step.

    Torch tensors or numpy arrays (:mod:`casn_marl.arrays`).

    Args:
        separation: ``[B, N]`` from :func:`~casn_marl.geometry.separation_along_step`.
        worker_type: ``[B, N]`` int64.
        active: ``[B, N]`` bool.
        zones: ``[3]`` zone radii per type.
        collision, success, timeout: ``[B]`` bool outcomes of the step.

    Returns:
        ``min_separation [B]`` (inf without workers), ``violation [B, 3]`` bool,
        ``violation_separation [B, 3]`` (0 where not violated), ``event [B]`` int64.
    """
    xp = namespace(separation)
    sep = xp.where(active, separation, float("inf"))
    # inf for an env without workers (of a type)
    min_separation = xp.amin_inf(sep, 1)
    of_type = xp.one_hot(worker_type, 3) & active[..., None]  # [B, N, 3]
    per_type = xp.amin_inf(xp.where(of_type, sep[..., None], float("inf")), 1)
    ordinary = ~(collision | success | timeout)
    violation = (per_type < zones) & ordinary[:, None]
    violation_separation = xp.where(violation, per_type, 0.0)
    event = xp.where(xp.any(violation, 1), int(Event.VIOLATION), int(Event.NONE))
    event = xp.where(success, int(Event.SUCCESS), event)
    event = xp.where(collision, int(Event.COLLISION), event)
    event = xp.where(timeout, int(Event.TIMEOUT), event)
    return {
        "min_separation": min_separation,
        "violation": violation,
        "violation_separation": violation_separation,
        "event": event,
    }


def start_metrics(separation: torch.Tensor) -> dict[str, torch.Tensor]:
    """The per-step info (:data:`STEP_INFO_KEYS`) of envs that just started, before any
    step: the current distance as ``min_separation``, no violation, no event.

    Args:
        separation: ``[E, N]`` current surface-to-surface distances (inf when inactive;
            :meth:`CrowdWorld.separation_now <casn_marl.world.world.CrowdWorld.separation_now>`).
    """
    e = separation.shape[0]
    no = torch.zeros(e, dtype=torch.bool, device=separation.device)
    return {
        "min_separation": TORCH.amin_inf(separation, 1),  # inf without workers
        "violation": torch.zeros(e, 3, dtype=torch.bool, device=separation.device),
        "violation_separation": separation.new_zeros(e, 3),
        "event": torch.full((e,), int(Event.NONE), dtype=torch.int64, device=separation.device),
        "violation_equipment": no.clone(),
        "violation_separation_equipment": separation.new_zeros(e),
        "collision": no,
        "success": no.clone(),
        "timeout": no.clone(),
        **{k: no.clone() for k in COLLISION_KEYS},
    }


#: The running per-episode sums of :class:`EpisodeAccumulator`, in ``state_dict`` order.
EPISODE_SUMS = (
    "steps",
    "violation_steps",
    "violation_separation_sum",
    "discounted_return",
    "violation_steps_equipment",
    "violation_separation_sum_equipment",
)


class EpisodeAccumulator:
    """Running per-episode sums for ``B`` environments (on the world's device).

    Args:
        batch_size: B.
        device, dtype: of the float sums.
        discount_per_step: ``gamma ** (dt * v_pref)``, CrowdNav's per-step discount.
        equipment: a world with moving equipment (its episodes give its zone's sums).
    """

    def __init__(
        self, batch_size: int, device, dtype, discount_per_step: float, equipment: bool = False
    ):
        self.equipment = equipment  # whether episode() gives the EQUIPMENT_EPISODE_KEYS
        self.discount_per_step = discount_per_step
        z = lambda *s, dt=dtype: torch.zeros(batch_size, *s, dtype=dt, device=device)
        self.steps = z(dt=torch.int64)
        self.violation_steps = z(3, dt=torch.int64)
        self.violation_separation_sum = z(3)
        self.violation_steps_equipment = z(dt=torch.int64)
        self.violation_separation_sum_equipment = z()
        self.discounted_return = z()
        self._views = None  # (tensors, their numpy views), see sums

    def reset(self, env_ids: torch.Tensor) -> None:
        """Zero the sums of the environments ``env_ids`` ``[E]``."""
        for t in self._sum_tensors(self):
            t[env_ids] = 0

    _SUMS = EPISODE_SUMS
    _sum_tensors = staticmethod(operator.attrgetter(*_SUMS))  # the tuple, in one call

    def sums(self, xp=TORCH) -> dict:
        """The running sums, as tensors or (``xp`` :data:`~casn_marl.arrays.NUMPY`) as
        numpy views of the same memory, which in-place numpy operations update."""
        if xp is TORCH:
            return {k: getattr(self, k) for k in self._SUMS}
        tensors = self._sum_tensors(self)
        cached = self._views
        if cached is None or not all(map(operator.is_, cached[0], tensors)):
            cached = self._views = (tensors, {k: t.numpy() for k, t in zip(self._SUMS, tensors)})
        return cached[1]

    def add(self, reward, metrics: Mapping, live) -> None:
        """Add one step's ``reward [B]`` and ``metrics`` for the envs where ``live [B]``
        (tensors, or numpy arrays: :meth:`sums`)."""
        xp = namespace(reward)
        s = self.sums(xp)
        live_i = xp.int64(live)
        discount = xp.pow(self.discount_per_step, xp.like_float(s["steps"], s["discounted_return"]))
        s["discounted_return"] += xp.where(live, discount * reward, 0.0)
        s["violation_steps"] += xp.int64(metrics["violation"]) * live_i[:, None]
        s["violation_separation_sum"] += xp.where(
            live[:, None], metrics["violation_separation"], 0.0
        )
        s["violation_steps_equipment"] += xp.int64(metrics["violation_equipment"]) * live_i
        s["violation_separation_sum_equipment"] += xp.where(
            live, metrics["violation_separation_equipment"], 0.0
        )
        s["steps"] += live_i

    def episode(self, success, collision, timeout, time_step: float, split: Mapping) -> dict:
        """The per-episode entries (``EPISODE_KEYS``) for all B envs as of now, in the
        array type of ``success`` (``split``: the :data:`COLLISION_KEYS` of the step), and
        with ``equipment`` the :data:`EQUIPMENT_EPISODE_KEYS`."""
        xp = namespace(success)
        s = self.sums(xp)
        return {
            "success": xp.copy(success),
            "collision": xp.copy(collision),
            "timeout": xp.copy(timeout),
            "nav_time": xp.like_float(s["steps"], s["discounted_return"]) * time_step,
            "steps": xp.copy(s["steps"]),
            "violation_steps": xp.copy(s["violation_steps"]),
            "violation_separation_sum": xp.copy(s["violation_separation_sum"]),
            "discounted_return": xp.copy(s["discounted_return"]),
            **{k: xp.copy(split[k]) for k in COLLISION_KEYS},
            **{k: xp.copy(s[k]) for k in (EQUIPMENT_EPISODE_KEYS if self.equipment else ())},
        }


def _get(episodes, key):
    value = episodes[key]
    return torch.as_tensor(value)


def summarize(episodes) -> dict[str, float | int | None]:
    """Turn finished episodes into the paper's table row.

    Args:
        episodes: a mapping (dict or TensorDict) with the ``EPISODE_KEYS`` stacked over
            episodes: ``success/collision/timeout [E]``, ``nav_time [E]``, ``steps [E]``,
            ``violation_steps [E, 3]``, ``violation_separation_sum [E, 3]``.

    Returns:
        A dict with exactly ``SUMMARY_KEYS``. Rates are fractions of episodes; a figure
        with no episode to average over (no success, no violation) is ``None``.
        Episodes without the ``collision_<kind>`` entries (recorded before the world
        told what a collision hit, when only workers could be hit) count every
        collision as a worker's. The equipment zone's figures come from the
        :data:`EQUIPMENT_EPISODE_KEYS` where given (a site with vehicles), else None.
    """
    missing = [k for k in SUMMARY_INPUT_KEYS if k not in episodes]
    if missing:
        raise ValueError(f"summarize: episodes lack the key(s) {missing}")
    success = _get(episodes, "success").reshape(-1).bool()
    count = int(success.numel())
    out: dict[str, float | int | None] = {k: None for k in SUMMARY_KEYS}
    out["episodes"] = count
    if count == 0:
        return out
    collision = _get(episodes, "collision").reshape(-1).bool()
    timeout = _get(episodes, "timeout").reshape(-1).bool()
    nav_time = _get(episodes, "nav_time").reshape(-1).double()
    steps = _get(episodes, "steps").reshape(-1).double()
    v_steps = _get(episodes, "violation_steps").reshape(-1, 3).double()
    v_sum = _get(episodes, "violation_separation_sum").reshape(-1, 3).double()
    out["success_rate"] = float(success.double().mean())
    out["collision_rate"] = float(collision.double().mean())
    out["timeout_rate"] = float(timeout.double().mean())
    for key, rate in zip(COLLISION_KEYS, COLLISION_RATE_KEYS, strict=True):
        if key in episodes:
            out[rate] = float(_get(episodes, key).reshape(-1).double().mean())
        else:  # episodes from before the split: only workers could be hit
            out[rate] = out["collision_rate"] if key == "collision_worker" else 0.0
    out["avg_duration_s"] = float(nav_time[success].mean()) if bool(success.any()) else None
    total_steps = float(steps.sum())
    for z, name in enumerate(("small", "medium", "large")):
        n_v = float(v_steps[:, z].sum())
        out[f"violation_freq_{name}"] = n_v / total_steps if total_steps > 0 else None
        out[f"violation_dist_{name}"] = float(v_sum[:, z].sum()) / n_v if n_v > 0 else None
    if all(k in episodes for k in EQUIPMENT_EPISODE_KEYS):  # a site with vehicles
        n_v = float(_get(episodes, "violation_steps_equipment").double().sum())
        v_sum = float(_get(episodes, "violation_separation_sum_equipment").double().sum())
        out["violation_freq_equipment"] = n_v / total_steps if total_steps > 0 else None
        out["violation_dist_equipment"] = v_sum / n_v if n_v > 0 else None
    return out


def collision_line(summary: Mapping) -> str:
    """One line of a :func:`summarize` dict's collision rates by what was hit
    (:data:`COLLISION_RATE_KEYS`), e.g. ``collisions: workers 0.02, equipment 0.00,
    obstacles 0.01``."""
    fmt = lambda v: "—" if v is None else f"{v:.2f}"
    plural = {"worker": "workers", "equipment": "equipment", "obstacle": "obstacles"}
    parts = [
        f"{plural.get(k, k)} {fmt(summary.get(f'collision_rate_{k}'))}" for k in COLLISION_KINDS
    ]
    return "collisions: " + ", ".join(parts)


def format_markdown_row(name: str, summary: Mapping, header: bool = True) -> str:
    """Render a :func:`summarize` dict as a Markdown table of the paper's columns
    (:data:`TABLE_KEYS`; header optional)."""
    fmt = lambda v: "—" if v is None else (f"{v:.2f}" if isinstance(v, float) else str(v))
    lines = []
    if header:
        lines.append("| model | " + " | ".join(TABLE_KEYS) + " |")
        lines.append("|---" * (len(TABLE_KEYS) + 1) + "|")
    lines.append(f"| {name} | " + " | ".join(fmt(summary[k]) for k in TABLE_KEYS) + " |")
    return "\n".join(lines)
