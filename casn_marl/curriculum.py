"""Density curricula: stages of worker counts, promoted on the paper's metrics.

A curriculum is a list of stages, read from TOML (the shipped ones are
``casn_marl/data/curricula/*.toml``, linked from the repository's ``curricula/``):

```toml
name = "density_5_to_10"

[defaults]                    # any stage key but name / n_humans / replay_from
window = 500                  # finished episodes the rule is judged over
min_frames = 100_000          # frames in the stage before the rule may promote
max_frames = 2_000_000        # promote anyway after this many frames
replay = 0.2                  # share of resets drawing from an earlier stage
promote = { success_rate = ">= 0.9", collision_rate = "<= 0.05" }

[[stage]]
name = "5 workers"
n_humans = 5                  # or [5, 6] (uniform), { min = 5, max = 7 },
                              # or { counts = [5, 6], weights = [0.7, 0.3] }
type_mix = { normal = 0.5, load_carrying = 0.3, in_activity = 0.2 }   # optional
scenario = "circle_crossing"  # optional
layout = "corridor"           # optional: a shipped layout or a layout TOML file
replay_from = ["4 workers"]   # optional: the earlier stages a replay draws from (all)
```

A stage's ``layout`` (:mod:`casn_marl.layouts`) is a shipped name (``open``, ``corridor``,
``room``, ``site``) or a path: relative to the curriculum file's folder if a file is
there, else as :func:`~casn_marl.layouts.load_layout` finds it (the working directory,
then the package's ``layouts/``). It is read and validated when the curriculum is; like
the count, it applies at each env's next reset, and a replay plays its source stage's
layout, so the earlier layouts stay in the mix.

A rule's keys are :func:`~casn_marl.metrics.summarize` keys (``success_rate``,
``collision_rate``, ``timeout_rate``, ``avg_duration_s``, ``violation_freq_*``,
``violation_dist_*``), each compared with ``>=``, ``<=``, ``>``, ``<`` or ``==``; all
must hold, over the last ``window`` finished episodes of the stage (episodes that started
in the stage and were not replays), once ``min_frames`` frames were collected in it. A
figure :func:`~casn_marl.metrics.summarize` leaves None (no success yet) fails its rule.
A stage's own ``promote`` table replaces the default one. The last stage never ends.

Where the decision lives: in the trainer process. :meth:`DensityCurriculum.update` reads
the episode metrics of a collected batch and advances; :meth:`DensityCurriculum.sync`
tells the env(s) the stage: directly for an env or a ``Collector`` (whose env may share
the very same curriculum object), and through ``map_fn("env.set_curriculum_stage", ...)``
for the worker processes of ``MultiSyncCollector`` / ``MultiAsyncCollector``, independent
of policy-weight updates. An env applies the stage at each env's next reset, so running
episodes finish as they started. The training loops call both with each batch
(:func:`casn_marl.training.common.advance_curriculum`).

Each reset's count is a pure function of the episode seed and the stage, so runs repeat.
"""

from __future__ import annotations

import re
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from os import PathLike
from pathlib import Path
from typing import Any

import torch

from .checks import Count, is_int, is_real
from .config import SCENARIOS
from .metrics import COLLISION_KEYS, SUMMARY_INPUT_KEYS, SUMMARY_KEYS, summarize
from .rng import uniform
from .shipped import shipped_file

__all__ = ["Rule", "Stage", "DensityCurriculum", "EpisodeWindow", "RULE_METRICS"]

#: Metrics a promotion rule may name (the :func:`~casn_marl.metrics.summarize` figures).
RULE_METRICS = tuple(k for k in SUMMARY_KEYS if k != "episodes")
#: Default rolling window of finished episodes.
DEFAULT_WINDOW = 100
#: The most counts a ``{min, max}`` range may span when no ``max_humans`` bounds it.
MAX_RANGE_COUNTS = 10_000

_TOP_KEYS = ("name", "description", "defaults", "stage")
_STAGE_KEYS = (
    "name",
    "n_humans",
    "type_mix",
    "scenario",
    "layout",
    "promote",
    "window",
    "min_frames",
    "max_frames",
    "replay",
    "replay_from",
)
_TYPE_NAMES = ("normal", "load_carrying", "in_activity")
_OPS = {
    ">=": float.__ge__,
    "<=": float.__le__,
    ">": float.__gt__,
    "<": float.__lt__,
    "==": float.__eq__,
}
_RULE = re.compile(r"^\s*(>=|<=|==|>|<)\s*([-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?)\s*$")
# Random streams of the count draws, apart from the scenario's (1-5).
_S_REPLAY, _S_SOURCE, _S_COUNT = 101, 102, 103


class EpisodeWindow:
    """The last ``size`` finished episodes, summarised by
    :func:`~casn_marl.metrics.summarize`: what a promotion rule is judged over, and the
    training log's rolling figures.

    Keeps the entries ``summarize`` reads (``SUMMARY_INPUT_KEYS``, and the collision
    split ``COLLISION_KEYS`` where every episode has it), on the CPU: ``[E]`` for the
    flags, times and counts, ``[E, 3]`` for the per-zone ones, ``E <= size``.
    """

    def __init__(self, size: int):
        self.size = size
        self.episodes: dict[str, torch.Tensor] = {}

    def add(self, finished) -> None:
        """Append finished episodes (a TensorDict ``[n]`` of ``("robot", "episode")``
        entries, or a dict of ``[n]`` / ``[n, 1]`` / ``[n, 3]`` tensors); the oldest drop out."""
        keys = SUMMARY_INPUT_KEYS
        # What a collision hit, where given: kept only while every episode held has it.
        present = finished.keys()
        if all(k in present for k in COLLISION_KEYS) and (
            not self.episodes or COLLISION_KEYS[0] in self.episodes
        ):
            keys = (*keys, *COLLISION_KEYS)
        else:
            for k in COLLISION_KEYS:
                self.episodes.pop(k, None)
        for k in keys:
            v = finished.get(k)
            new = v.reshape(v.shape[0], -1).squeeze(-1).cpu()
            old = self.episodes.get(k)
            self.episodes[k] = (new if old is None else torch.cat([old, new]))[-self.size :]

    def __len__(self) -> int:
        return 0 if not self.episodes else int(self.episodes["success"].shape[0])

    def summary(self) -> dict[str, Any] | None:
        """:func:`~casn_marl.metrics.summarize` of the window (None while empty)."""
        return summarize(self.episodes) if len(self) else None

    def state_dict(self) -> dict[str, torch.Tensor]:
        return {k: v.clone() for k, v in self.episodes.items()}

    def load_state_dict(self, state: Mapping[str, torch.Tensor]) -> None:
        """Restore :meth:`state_dict` output; also reads the older layouts (the training
        log's ``[E, 1]`` columns with the return, a curriculum's empty ``[0]`` ones)."""
        self.episodes = {}
        if all(k in state and state[k].numel() for k in SUMMARY_INPUT_KEYS):
            self.add(state)


@dataclass(frozen=True)
class Rule:
    """One promotion condition, ``metric op threshold`` (e.g. ``success_rate >= 0.9``)."""

    metric: str
    op: str
    threshold: float

    def holds(self, summary: Mapping[str, Any]) -> bool:
        """Whether the :func:`~casn_marl.metrics.summarize` dict meets the rule."""
        value = summary.get(self.metric)
        return value is not None and _OPS[self.op](float(value), self.threshold)

    def __str__(self) -> str:
        return f"{self.metric} {self.op} {self.threshold:g}"


@dataclass(frozen=True)
class Stage:
    """One curriculum stage.

    Attributes:
        name: for logs.
        counts: worker counts the stage draws from.
        weights: their probabilities (summing to 1).
        type_mix: NORMAL, LOAD_CARRYING, IN_ACTIVITY probabilities, or None (the env's).
        scenario: a scenario name, or None (the env's).
        promote: the rules that must all hold to advance (empty: only ``max_frames``).
        window: finished episodes the rules are judged over.
        min_frames: frames in the stage before the rules are judged.
        max_frames: frames after which the stage ends anyway (None: never).
        replay: share of resets that draw their count from an earlier stage.
        layout: a layout name or file (:mod:`casn_marl.layouts`), or None (the env's).
        replay_from: the indices of the earlier stages a replay draws from, uniformly;
            None for all of them. A last stage that replays only the hardest earlier
            stages keeps each of them in the mix at a known share, where a replay over
            every stage gives each a thin slice.
    """

    name: str
    counts: tuple[int, ...]
    weights: tuple[float, ...]
    type_mix: tuple[float, float, float] | None = None
    scenario: str | None = None
    promote: tuple[Rule, ...] = ()
    window: int = DEFAULT_WINDOW
    min_frames: int = 0
    max_frames: int | None = None
    replay: float = 0.0
    layout: str | None = None
    replay_from: tuple[int, ...] | None = None

    @property
    def config_overrides(self) -> dict[str, Any]:
        """The :class:`~casn_marl.config.CrowdConfig` fields this stage changes."""
        out = {}
        if self.type_mix is not None:
            out["type_mix"] = self.type_mix
        if self.scenario is not None:
            out["scenario"] = self.scenario
        if self.layout is not None:
            out["layout"] = self.layout
        return out

    @property
    def mean_count(self) -> float:
        """The expected worker count of the stage."""
        return float(sum(c * w for c, w in zip(self.counts, self.weights)))


class DensityCurriculum:
    """Stages of worker counts and the state of a run through them.

    Args:
        stages: at least one :class:`Stage`.
        name: for logs.
        max_humans: if given, every count must fit in it.

    The trainer-side state (``stage``, ``frames_in_stage``, ``total_frames``, the window
    of finished episodes, the promotion ``history``) is saved by :meth:`state_dict`.
    """

    def __init__(
        self, stages: Sequence[Stage], *, name: str = "curriculum", max_humans: int | None = None
    ):
        stages = tuple(stages)
        if not stages:
            raise ValueError(f"{name}: stage: expected at least one stage")
        if max_humans is not None:
            for i, s in enumerate(stages):
                if max(s.counts) > max_humans:
                    raise ValueError(
                        f"{name}: stage {i} ({s.name!r}): n_humans: "
                        f"{max(s.counts)} exceeds max_humans={max_humans}"
                    )
        for i, s in enumerate(stages):
            if s.replay_from is not None and (
                not s.replay_from or not all(0 <= j < i for j in s.replay_from)
            ):
                raise ValueError(
                    f"{name}: stage {i} ({s.name!r}): replay_from: expected earlier stages "
                    f"(indices 0..{i - 1}), got {list(s.replay_from)}"
                )
        self.stages = stages
        self.name = name
        self._tables: dict[str, tuple[torch.Tensor, torch.Tensor]] = {}
        self._reset_state(0)
        self.total_frames = 0
        self.history: list[dict[str, Any]] = []
        self._batch_n_humans: float | None = None

    # -- construction -----------------------------------------------------------------------
    @classmethod
    def from_file(cls, path: str | PathLike, max_humans: int = 10) -> DensityCurriculum:
        """Read and validate a TOML curriculum (``path`` may name a shipped one,
        ``curricula/density_5_to_10.toml``, from any directory).

        Raises:
            ValueError: naming the file, the stage and the key, for an unknown key, an
                empty stage list, a count above ``max_humans``, a rule over an unknown
                metric or any other invalid value.
        """
        path = shipped_file(path)
        try:
            with path.open("rb") as f:
                data = tomllib.load(f)
        except tomllib.TOMLDecodeError as exc:
            raise ValueError(f"{path}: invalid TOML: {exc}") from exc
        return cls.from_dict(data, max_humans=max_humans, source=str(path))

    @classmethod
    def from_dict(
        cls, data: Mapping[str, Any], max_humans: int = 10, source: str = "<curriculum>"
    ) -> DensityCurriculum:
        """Build from the parsed TOML structure (see the module docstring)."""
        unknown = sorted(set(data) - set(_TOP_KEYS))
        if unknown:
            raise ValueError(f"{source}: {unknown[0]}: unknown key; expected {list(_TOP_KEYS)}")
        defaults = data.get("defaults", {})
        if not isinstance(defaults, Mapping):
            raise ValueError(f"{source}: defaults: expected a table")
        own = ("name", "n_humans", "replay_from")  # each stage's own
        for key in defaults:
            if key not in _STAGE_KEYS or key in own:
                raise ValueError(
                    f"{source}: defaults.{key}: unknown key; expected one of "
                    f"{[k for k in _STAGE_KEYS if k not in own]}"
                )
        raw = data.get("stage", [])
        if not isinstance(raw, list) or not raw:
            raise ValueError(f"{source}: stage: expected at least one [[stage]]")
        stages: list[Stage] = []
        for i, s in enumerate(raw):
            s = dict(defaults, **s) if isinstance(s, Mapping) else s
            earlier = [stage.name for stage in stages]
            stages.append(_parse_stage(s, i, len(raw), max_humans, source, earlier))
        return cls(stages, name=str(data.get("name", Path(source).stem)), max_humans=max_humans)

    @classmethod
    def fixed(cls, n_humans: int | Sequence[int]) -> DensityCurriculum:
        """A one-stage curriculum (no promotion) drawing from ``n_humans``."""
        counts = (n_humans,) if isinstance(n_humans, int) else tuple(n_humans)
        stage = Stage(f"{counts}", counts, (1 / len(counts),) * len(counts))
        return cls([stage], name="fixed")

    # -- what the env reads -----------------------------------------------------------------
    @property
    def current(self) -> Stage:
        """The current :class:`Stage`."""
        return self.stages[self.stage]

    @property
    def max_count(self) -> int:
        """The largest worker count of any stage."""
        return max(max(s.counts) for s in self.stages)

    @property
    def has_config_overrides(self) -> bool:
        """Whether some stage changes the scenario, the type mix or the layout."""
        return any(s.config_overrides for s in self.stages)

    def layouts(self, default: str = "open") -> tuple[str, ...]:
        """Each stage's layout (``default``, the env's, where a stage names none)."""
        return tuple(default if s.layout is None else s.layout for s in self.stages)

    def draw(self, seeds: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Worker counts for new episodes at the current stage.

        Args:
            seeds: ``[E]`` int64 episode seeds.

        Returns:
            ``counts [E]`` int64, ``source [E]`` int64 (the stage each count was drawn
            from: the current one, or an earlier one for a replay), ``replay [E]`` bool.
        """
        k = self.stage
        counts_table, cdf = self._table(seeds.device)
        replay = (uniform(seeds, _S_REPLAY, dtype=torch.float64) < self.current.replay) & (k > 0)
        choices = self.current.replay_from
        n_choices = max(k, 1) if choices is None else len(choices)
        earlier = (uniform(seeds, _S_SOURCE, dtype=torch.float64) * n_choices).long()
        earlier = earlier.clamp_max(max(n_choices - 1, 0))
        if choices is not None:
            earlier = torch.tensor(choices, device=seeds.device)[earlier]
        source = torch.where(replay, earlier, torch.full_like(seeds, k))
        u = uniform(seeds, _S_COUNT, dtype=torch.float64)
        pick = (u[:, None] >= cdf[source]).sum(1).clamp_max(cdf.shape[1] - 1)
        return counts_table[source, pick], source, replay

    def _table(self, device) -> tuple[torch.Tensor, torch.Tensor]:
        """Padded ``counts [S, C]`` and cumulative ``weights [S, C]`` tables on ``device``."""
        key = str(device)
        if key not in self._tables:
            width = max(len(s.counts) for s in self.stages)
            counts = torch.zeros(len(self.stages), width, dtype=torch.int64)
            cdf = torch.full((len(self.stages), width), 2.0, dtype=torch.float64)
            for i, s in enumerate(self.stages):
                counts[i, : len(s.counts)] = torch.tensor(s.counts)
                counts[i, len(s.counts) :] = s.counts[-1]
                cdf[i, : len(s.counts)] = torch.tensor(s.weights, dtype=torch.float64).cumsum(0)
                cdf[i, len(s.counts) - 1] = 2.0  # u < 1 always lands on a listed count
            self._tables[key] = counts.to(device), cdf.to(device)
        return self._tables[key]

    def set_stage(self, stage: int) -> None:
        """Go to ``stage`` (a no-op if already there); clears the stage's counters."""
        stage = int(stage)
        if not 0 <= stage < len(self.stages):
            raise ValueError(f"stage: expected 0 <= stage < {len(self.stages)}, got {stage}")
        if stage != self.stage:
            self._reset_state(stage)

    def _reset_state(self, stage: int) -> None:
        self.stage = stage
        self.frames_in_stage = 0
        self.episodes_in_stage = 0
        self.window = EpisodeWindow(self.current.window)

    # -- what the trainer does --------------------------------------------------------------
    def update(self, batch) -> bool:
        """Consume a collected batch; advance the stage when its rule holds.

        Args:
            batch: a TensorDict collected from :class:`~casn_marl.torchrl.CASNEnv` (any
                batch shape), with ``("next", "done")``, ``("next", "robot", "episode")``
                and ``("next", "curriculum", ...)``; ``("collector", "mask")`` is honoured.

        Returns:
            Whether the stage changed (then :meth:`sync` the env).
        """
        try:
            done = batch.get(("next", "done"))[..., 0]
            episodes = batch.get(("next", "robot", "episode"))
            stage = batch.get(("next", "curriculum", "stage"))
            replay = batch.get(("next", "curriculum", "replay"))
            n_humans = batch.get(("curriculum", "n_humans"))
        except KeyError as exc:
            raise KeyError(
                f"{self.name}: update() needs a batch collected from CASNEnv: {exc}"
            ) from exc
        mask = batch.get(("collector", "mask"), None)
        if mask is not None:
            done = done & mask
            frames = int(mask.sum())
            self._batch_n_humans = float(n_humans[mask].double().mean()) if frames else None
        else:
            frames = batch.numel()
            self._batch_n_humans = float(n_humans.double().mean()) if frames else None
        self.frames_in_stage += frames
        self.total_frames += frames
        ours = done & (stage == self.stage) & ~replay
        if bool(ours.any()):
            self.window.add(episodes[ours])
            self.episodes_in_stage += int(ours.sum())
        return self._maybe_advance()

    def window_summary(self) -> dict[str, Any] | None:
        """:func:`~casn_marl.metrics.summarize` of the stage's window (None while empty)."""
        return self.window.summary()

    def _maybe_advance(self) -> bool:
        stage = self.current
        summary = self.window_summary()
        if self.stage == len(self.stages) - 1:
            return False
        ready = (
            summary is not None
            and summary["episodes"] >= stage.window
            and self.frames_in_stage >= stage.min_frames
        )
        promoted = bool(stage.promote) and ready and all(r.holds(summary) for r in stage.promote)
        forced = stage.max_frames is not None and self.frames_in_stage >= stage.max_frames
        if not (promoted or forced):
            return False
        self.history.append(
            {
                "stage": self.stage + 1,
                "total_frames": self.total_frames,
                "frames_in_stage": self.frames_in_stage,
                "reason": "rule" if promoted else "max_frames",
            }
        )
        self._reset_state(self.stage + 1)
        return True

    def sync(self, target) -> None:
        """Tell ``target`` the current stage (applied at each env's next reset).

        Args:
            target: a :class:`~casn_marl.torchrl.CASNEnv` (or a TorchRL env wrapping one),
                a ``Collector`` (its ``env``), or a multi-process collector
                (``MultiSyncCollector``, ``MultiAsyncCollector``), reached through
                ``map_fn`` in each worker between batches.
        """
        if hasattr(target, "set_curriculum_stage"):
            target.set_curriculum_stage(self.stage)
        elif hasattr(target, "map_fn") and hasattr(target, "num_workers"):
            target.map_fn(
                "env.set_curriculum_stage", list_of_args=[(self.stage,)] * target.num_workers
            )
        elif getattr(target, "env", None) is not None:
            self.sync(target.env)
        else:
            raise TypeError(f"sync: cannot reach a CASNEnv through {type(target).__name__}")

    def log_dict(self) -> dict[str, float]:
        """Scalars for a logger: stage, counts, frames and the window's rule metrics."""
        out = {
            "curriculum/stage": float(self.stage),
            "curriculum/n_humans": self.current.mean_count,
            "curriculum/frames_in_stage": float(self.frames_in_stage),
            "curriculum/episodes_in_stage": float(self.episodes_in_stage),
            "curriculum/total_frames": float(self.total_frames),
        }
        if self._batch_n_humans is not None:
            out["curriculum/batch_n_humans"] = self._batch_n_humans
        summary = self.window_summary() or {}
        for rule in self.current.promote:
            value = summary.get(rule.metric)
            if value is not None:
                out[f"curriculum/window_{rule.metric}"] = float(value)
        return out

    def state_dict(self) -> dict[str, Any]:
        """The run's state: stage, frame and episode counters, window, history."""
        return {
            "name": self.name,
            "num_stages": len(self.stages),
            "stage": self.stage,
            "frames_in_stage": self.frames_in_stage,
            "episodes_in_stage": self.episodes_in_stage,
            "total_frames": self.total_frames,
            "window": self.window.state_dict(),
            "history": [dict(h) for h in self.history],
        }

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        """Restore :meth:`state_dict` output (the stage list must have the same length)."""
        if state["num_stages"] != len(self.stages):
            raise ValueError(
                f"load_state_dict: {state['num_stages']} stages saved, "
                f"{len(self.stages)} in {self.name!r}"
            )
        self._reset_state(int(state["stage"]))
        self.frames_in_stage = int(state["frames_in_stage"])
        self.episodes_in_stage = int(state["episodes_in_stage"])
        self.total_frames = int(state["total_frames"])
        self.window.load_state_dict(state["window"])
        self.history = [dict(h) for h in state["history"]]

    def __repr__(self) -> str:
        return (
            f"DensityCurriculum({self.name!r}, stage={self.stage}/{len(self.stages)}, "
            f"n_humans={self.current.counts})"
        )


# -- parsing ----------------------------------------------------------------------------------
def _parse_stage(
    raw, index: int, total: int, max_humans: int | None, source: str, earlier: Sequence[str]
) -> Stage:
    if not isinstance(raw, Mapping):
        raise ValueError(f"{source}: stage {index}: expected a table")
    name = str(raw.get("name", f"stage {index}"))
    where = f"{source}: stage {index} ({name!r})"

    def fail(key, msg):
        raise ValueError(f"{where}: {key}: {msg}")

    for key in raw:
        if key not in _STAGE_KEYS:
            fail(key, f"unknown key; expected one of {list(_STAGE_KEYS)}")
    if "n_humans" not in raw:
        fail("n_humans", "missing")
    counts, weights = _parse_counts(raw["n_humans"], lambda msg: fail("n_humans", msg), max_humans)
    if max_humans is not None and max(counts) > max_humans:
        fail("n_humans", f"{max(counts)} exceeds max_humans={max_humans}")

    type_mix = raw.get("type_mix")
    if type_mix is not None:
        if isinstance(type_mix, Mapping):
            bad = sorted(set(type_mix) - set(_TYPE_NAMES))
            if bad:
                fail(f"type_mix.{bad[0]}", f"unknown worker type; expected {list(_TYPE_NAMES)}")
            type_mix = [type_mix.get(t, 0.0) for t in _TYPE_NAMES]
        if (
            not isinstance(type_mix, list)
            or len(type_mix) != 3
            or not all(is_real(p) and p >= 0 for p in type_mix)
        ):
            fail(
                "type_mix",
                "expected 3 non-negative probabilities (normal, load_carrying, in_activity)",
            )
        if abs(sum(type_mix) - 1.0) > 1e-6:
            fail("type_mix", f"probabilities must sum to 1, got {sum(type_mix):g}")
        type_mix = tuple(float(p) for p in type_mix)

    scenario = raw.get("scenario")
    if scenario is not None and scenario not in SCENARIOS:
        fail("scenario", f"unknown {scenario!r}; choose one of {list(SCENARIOS)}")
    layout = raw.get("layout")
    if layout is not None:
        try:
            layout = _stage_layout(layout, source)
        except ValueError as exc:
            fail("layout", str(exc))

    promote = raw.get("promote", {})
    if not isinstance(promote, Mapping):
        fail("promote", 'expected a table of metric = "op value"')
    rules = []
    for metric, expr in promote.items():
        if metric not in RULE_METRICS:
            fail(f"promote.{metric}", f"unknown metric; choose from {list(RULE_METRICS)}")
        match = _RULE.match(expr) if isinstance(expr, str) else None
        if match is None:
            fail(
                f"promote.{metric}",
                f'expected "<op> <number>" with op in {list(_OPS)}, got {expr!r}',
            )
        rules.append(Rule(metric, match.group(1), float(match.group(2))))

    try:
        window = Count(low=1)("window", raw.get("window", DEFAULT_WINDOW))
        min_frames = Count()("min_frames", raw.get("min_frames", 0))
    except ValueError as exc:
        raise ValueError(f"{where}: {exc}") from None
    max_frames = raw.get("max_frames")
    if max_frames is not None and (not is_int(max_frames) or max_frames < min_frames):
        fail("max_frames", f"expected an int >= min_frames ({min_frames}), got {max_frames!r}")
    replay = raw.get("replay", 0.0)
    if not is_real(replay) or not 0 <= replay < 1:
        fail("replay", f"expected a share in [0, 1), got {replay!r}")
    replay_from = raw.get("replay_from")
    if replay_from is not None:
        if not isinstance(replay_from, list) or not replay_from:
            fail("replay_from", f"expected a list of earlier stage names, got {replay_from!r}")
        for other in replay_from:
            if other not in earlier:
                fail("replay_from", f"{other!r} is not an earlier stage; those are {list(earlier)}")
        replay_from = tuple(list(earlier).index(other) for other in replay_from)
    if index < total - 1 and not rules and max_frames is None:
        fail("promote", "the stage can never end: give a promote rule or max_frames")
    return Stage(
        name,
        counts,
        weights,
        type_mix,
        scenario,
        tuple(rules),
        int(window),
        int(min_frames),
        None if max_frames is None else int(max_frames),
        float(replay),
        layout,
        replay_from,
    )


def _stage_layout(value, source: str) -> str:
    """A stage's ``layout`` (:func:`~casn_marl.layouts.layout_beside` the curriculum
    file ``source``), loaded once to check it."""
    from .layouts import layout_beside, load_layout

    value = layout_beside(value, source)
    load_layout(value)  # errors name the layout file and its field
    return value


def _parse_counts(
    value, fail, max_humans: int | None = None
) -> tuple[tuple[int, ...], tuple[float, ...]]:
    """``n_humans`` as an int, a list, ``{min, max}`` or ``{counts, weights}``.

    A ``{min, max}`` range is checked against ``max_humans`` (or, without one, against
    :data:`MAX_RANGE_COUNTS` counts) before it is expanded into its counts.
    """
    weights = None
    if is_int(value):
        counts = [value]
    elif isinstance(value, list):
        counts = value
    elif isinstance(value, Mapping) and set(value) <= {"min", "max"} and len(value) == 2:
        lo, hi = value["min"], value["max"]
        if not (is_int(lo) and is_int(hi)) or lo > hi:
            fail(f"expected integers min <= max, got {dict(value)}")
        if lo < 0:
            fail(f"expected non-negative integer counts, got min = {lo}")
        if max_humans is not None and hi > max_humans:
            fail(f"{hi} exceeds max_humans={max_humans}")
        if hi - lo >= MAX_RANGE_COUNTS:
            fail(f"{{min = {lo}, max = {hi}}} spans more than {MAX_RANGE_COUNTS} counts")
        counts = list(range(lo, hi + 1))
    elif isinstance(value, Mapping) and "counts" in value and set(value) <= {"counts", "weights"}:
        counts, weights = value["counts"], value.get("weights")
    else:
        fail(f"expected an int, a list of ints, {{min, max}} or {{counts, weights}}, got {value!r}")
    if not isinstance(counts, list) or not counts or not all(is_int(c) and c >= 0 for c in counts):
        fail(f"expected non-negative integer counts, got {counts!r}")
    if weights is None:
        weights = [1.0] * len(counts)
    if (
        not isinstance(weights, list)
        or len(weights) != len(counts)
        or not all(is_real(w) and w >= 0 for w in weights)
        or not sum(weights) > 0
    ):
        fail(
            f"weights: expected {len(counts)} non-negative numbers with a positive sum, "
            f"got {weights!r}"
        )
    total = float(sum(weights))
    return tuple(int(c) for c in counts), tuple(float(w) / total for w in weights)
