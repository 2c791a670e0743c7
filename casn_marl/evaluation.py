"""Batched evaluation on CrowdNav's test cases (seeds 1000-1499) into the paper's row."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass

import torch

from .config import CrowdConfig
from .layouts import layout_beside
from .metrics import COLLISION_KEYS, EPISODE_KEYS, EQUIPMENT_EPISODE_KEYS, summarize
from .scenarios import crowd_sizes, given_crowds
from .seeds import TEST_SEED_OFFSET, TRAIN_SEED_OFFSET, VALIDATION_SEED_OFFSET, case_seeds
from .world import CrowdWorld, HostCrowdWorld, StepResult

__all__ = [
    "TEST_SEED_OFFSET",
    "VALIDATION_SEED_OFFSET",
    "TRAIN_SEED_OFFSET",
    "EvalResult",
    "rollout",
    "evaluate",
    "evaluate_policy",
    "episode_records",
    "load_crowds",
    "load_crowd_file",
]


@dataclass
class EvalResult:
    """Attributes:
    summary: :func:`~casn_marl.metrics.summarize` of the episodes.
    episodes: per-episode tensors ``[E]`` / ``[E, 3]`` keyed by ``EPISODE_KEYS``,
        plus ``seed`` ``[E]``.
    """

    summary: dict
    episodes: dict


def rollout(world: CrowdWorld, act: Callable) -> Iterator[StepResult]:
    """Step a reset world with a robot policy until every env is done.

    Args:
        world: a :class:`~casn_marl.world.world.CrowdWorld` just reset.
        act: maps the world (B envs) to robot actions (``[B]`` indices or ``[B, 2]``), or
            to ``(actions, worker_velocities [B, N, 2])`` when it already ran the human
            policy (a lookahead does), so the step does not run it twice.

    Yields:
        Each step's :class:`~casn_marl.world.world.StepResult`, the world already advanced.
    """
    while not bool(world.done.all()):
        action = act(world)
        if isinstance(action, tuple):
            yield world.step(action[0], worker_velocity=action[1])
        else:
            yield world.step(action)


@torch.no_grad()
def evaluate(
    act: Callable[[CrowdWorld], torch.Tensor],
    *,
    n_humans: int = 5,
    episodes: int = 500,
    first_seed: int = TEST_SEED_OFFSET,
    batch_size: int | None = None,
    device="cpu",
    human_policy="orca",
    config: CrowdConfig | None = None,
    crowds: list | None = None,
    **overrides,
) -> EvalResult:
    """Run ``episodes`` test cases, all in parallel, and summarise them.

    Args:
        act: a robot policy, as :func:`rollout` takes.
        n_humans: workers per episode.
        episodes: number of test cases; case ``i`` uses seed ``first_seed + i``.
        first_seed: 1000 for CrowdNav's test split, 0 for validation.
        batch_size: envs per batch (default: all episodes at once, in batches of at most
            2**24 worker pairs, envs x max_humans**2).
        device: torch device.
        human_policy: the workers' policy.
        config: a base config; ``overrides`` apply on top (``n_humans`` always wins).
        crowds: given crowds to play instead of sampled ones (dicts as
            :func:`~casn_marl.scenarios.given_crowds` takes, validated there): episode
            ``i`` plays ``crowds[i]`` with seed ``first_seed + i``; ``episodes`` is then
            ``len(crowds)`` and the slots fit the largest crowd.

    Returns:
        An :class:`EvalResult`.
    """
    base = config if config is not None else CrowdConfig()
    largest = 0
    if crowds is not None:
        if not isinstance(crowds, list) or not crowds:
            raise ValueError("crowds: expected a non-empty list of crowd dicts")
        episodes = len(crowds)
        largest = max(crowd_sizes(crowds))  # checked before any slot is allocated
    cfg = base.replace(
        **overrides,
        n_humans=n_humans,
        max_humans=max(n_humans, largest, base.max_humans if config else n_humans),
    )
    if batch_size is None:
        batch_size = max(1, min(episodes, _MAX_PAIRS // max(1, cfg.max_humans) ** 2))
    store: dict[str, list] = {k: [] for k in (*EPISODE_KEYS, *EQUIPMENT_EPISODE_KEYS, "seed")}
    world = None
    for first in range(0, episodes, batch_size):
        b = min(batch_size, episodes - first)
        if world is None or world.batch_size != b:
            # The views' world: the same episodes, its accelerators (the workers' obstacle
            # ORCA compiled, a lone env on numpy) pinned to CrowdWorld's bits by the tests.
            world = HostCrowdWorld(cfg, b, device=device, human_policy=human_policy)
        seeds = case_seeds(first_seed, first, b, device)
        if crowds is None:
            world.reset(seeds)
        else:
            world.reset_with_crowds(crowds[first : first + b], seeds)
        result = {}
        for step in rollout(world, act):
            done = step.done
            for k, v in step.episode.items():
                result.setdefault(k, torch.zeros_like(v))
                result[k][done] = v[done]
        for k in (*EPISODE_KEYS, *EQUIPMENT_EPISODE_KEYS):
            if k in result:  # the equipment's sums only in a world with equipment
                store[k].append(result[k].cpu())
        store["seed"].append(seeds.cpu())
    out = {k: torch.cat(v) for k, v in store.items() if v}
    return EvalResult(summarize(out), out)


def evaluate_policy(
    spec,
    n_humans: int,
    episodes: int,
    human_policy="orca",
    device="cpu",
    first_seed: int = 1000,
    crowds: list | None = None,
    result: list | None = None,
    layout=None,
    world: dict | None = None,
):
    """Evaluate a policy spec (``"orca"``, a run directory, a ``policy.pt``,
    ``"pretrained:NAME"``, or a :class:`~casn_marl.robot_policies.RobotPolicy`) in the world it
    needs; what ``casn evaluate``, ``casn train`` and ``casn compare`` run. ``crowds``
    plays given crowds (see :func:`evaluate`); ``result``, a list, receives the
    :class:`EvalResult`; ``layout`` (a layout name or file) replaces the layout the policy
    trained in (None keeps it: ``"open"`` for a policy from before layouts); ``world``,
    ``CrowdConfig`` fields, replaces those of its trained world too (e.g.
    ``{"robot_action_mask_steps": 2}``: the same weights with the two-step mask).

    Returns:
        ``(policy, summary, seconds)``.
    """
    import time

    from .robot_policies import resolve_policy

    policy = resolve_policy(spec) if isinstance(spec, str) else spec
    world = {**policy.trained_world(), **(world or {})}
    if layout is not None:
        world["layout"] = layout
    t0 = time.time()
    res = evaluate(
        policy,
        n_humans=n_humans,
        episodes=episodes,
        first_seed=first_seed,
        human_policy=human_policy,
        device=device,
        crowds=crowds,
        **world,
    )
    if result is not None:
        result.append(res)
    return policy, res.summary, time.time() - t0


#: The largest crowd file :func:`load_crowds` reads (bytes): 10,000 crowds of 20 workers
#: fit within it.
MAX_CROWD_FILE_BYTES = 16 * 2**20
#: Episodes play in batches of at most this many worker pairs (envs x slots**2) unless a
#: batch size is given: a large crowd (or many given small ones beside one large one)
#: does not allocate every env's pairs at once.
_MAX_PAIRS = 2**24


def load_crowds(path) -> list:
    """The list of crowds of the crowd file ``path`` (:func:`load_crowd_file`)."""
    return load_crowd_file(path)[0]


def load_crowd_file(path) -> tuple[list, str]:
    """The crowds of the JSON file ``path`` and the layout they are for.

    The file holds a list of crowds (the open world's), or ``{"layout": NAME_OR_FILE,
    "crowds": [...]}`` (a layout file's relative path is read beside the crowd file). It
    must be a regular file of at most :data:`MAX_CROWD_FILE_BYTES`, UTF-8, with at most
    :data:`~casn_marl.scenarios.MAX_CROWDS` crowds of at most 1024 workers each; every
    crowd's fields are checked, against the layout too (no start inside an obstacle), as
    :func:`~casn_marl.scenarios.given_crowds` checks them where they are played.

    Returns:
        ``(crowds, layout)``: the list of crowd dicts, and the layout spec (``"open"``
        for a plain list).

    Raises:
        ValueError: naming the file and the limit, key or field.
    """
    import json
    import os

    try:
        info = os.stat(path)
        if not os.path.isfile(path):
            raise ValueError(f"{path}: not a regular file")
        if info.st_size > MAX_CROWD_FILE_BYTES:
            raise ValueError(
                f"{path}: {info.st_size} bytes, above the limit of {MAX_CROWD_FILE_BYTES} "
                f"for a crowd file"
            )
        with open(path, "rb") as f:
            data = f.read(MAX_CROWD_FILE_BYTES + 1)  # a file grown since the stat stops here
    except OSError as exc:
        raise ValueError(f"{path}: cannot read ({exc.strerror or exc})") from None
    if len(data) > MAX_CROWD_FILE_BYTES:
        raise ValueError(f"{path}: above the limit of {MAX_CROWD_FILE_BYTES} bytes")
    try:
        crowds = json.loads(data.decode("utf-8"))
    except UnicodeDecodeError as exc:
        raise ValueError(f"{path}: not UTF-8 text ({exc.reason} at byte {exc.start})") from None
    except RecursionError:
        raise ValueError(f"{path}: not JSON a crowd file can hold (nested too deeply)") from None
    except ValueError as exc:  # JSONDecodeError, or an integer of over 4300 digits
        raise ValueError(f"{path}: not JSON ({exc})") from None
    layout = "open"
    if isinstance(crowds, dict):  # {"layout": ..., "crowds": [...]}
        unknown = sorted(map(str, set(crowds) - {"layout", "crowds"}))
        if unknown or "crowds" not in crowds:
            raise ValueError(
                f"{path}: expected a non-empty JSON list of crowds, or an object of 'layout' "
                f"and 'crowds'; got the keys {sorted(map(str, crowds))}"
            )
        layout = crowds.get("layout", layout)
        try:
            layout = layout_beside(layout, path)
        except ValueError as exc:
            raise ValueError(f"{path}: layout: {exc}") from None
        crowds = crowds["crowds"]
    if not isinstance(crowds, list) or not crowds:
        raise ValueError(f"{path}: expected a non-empty JSON list of crowds")
    try:  # every field, with the default config's slots: the error names the file
        given_crowds(
            CrowdConfig(n_humans=0, max_humans=max(crowd_sizes(crowds)), layout=layout),
            crowds,
            torch.zeros(len(crowds), dtype=torch.int64),
        )
    except ValueError as exc:
        raise ValueError(f"{path}: {exc}") from None
    return crowds, layout


def episode_records(episodes: dict) -> list[dict]:
    """One JSON-ready dict per episode of :attr:`EvalResult.episodes`, in order:
    ``outcome`` (``"success" | "collision" | "timeout"``), ``nav_time`` (s), ``steps``,
    ``violation_steps_{small,medium,large}`` (steps inside each zone),
    ``violation_separation_sum_{...}``, ``discounted_return``, ``seed``, what a collision
    hit (``collision_worker``, ``collision_equipment``, ``collision_obstacle``, bools) and,
    in a world with moving equipment, its zone's ``violation_steps_equipment`` and
    ``violation_separation_sum_equipment``. An entry that ``episodes`` lacks (a dict of
    older episodes) is left out."""
    from .worker_types import ZONE_NAMES

    outcome = torch.full_like(episodes["steps"], 2)  # timeout unless it ended otherwise
    outcome = torch.where(episodes["collision"].bool(), 1, outcome)
    outcome = torch.where(episodes["success"].bool(), 0, outcome)
    columns = {
        "outcome": [("success", "collision", "timeout")[i] for i in outcome.tolist()],
        "nav_time": episodes["nav_time"].tolist(),
        "steps": episodes["steps"].tolist(),
        "discounted_return": episodes["discounted_return"].tolist(),
        "seed": episodes["seed"].tolist(),
    }
    for z, zone in enumerate(ZONE_NAMES):
        columns[f"violation_steps_{zone}"] = episodes["violation_steps"][:, z].tolist()
        columns[f"violation_separation_sum_{zone}"] = episodes["violation_separation_sum"][
            :, z
        ].tolist()
    for k in COLLISION_KEYS:
        if k in episodes:
            columns[k] = episodes[k].bool().tolist()
    for k in EQUIPMENT_EPISODE_KEYS:
        if k in episodes:
            columns[k] = episodes[k].reshape(-1).tolist()
    return [dict(zip(columns, row, strict=True)) for row in zip(*columns.values(), strict=True)]
