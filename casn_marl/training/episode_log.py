"""The episode log: every finished training episode into ``episodes.csv``, and a rolling
summary for the logger and the progress bar."""

from __future__ import annotations

import csv
import math
import os
import stat
import time

import torch

from ..checkpoint import CheckpointError
from ..curriculum import EpisodeWindow
from ..metrics import COLLISION_KEYS, EPISODE_KEYS
from .base import TrainConfig
from .rundir import RunDir

__all__ = ["EpisodeLog", "MAX_ROW_BYTES"]

#: The longest line of ``episodes.csv`` a resume reads (a row is about 100 bytes).
MAX_ROW_BYTES = 4096


class EpisodeLog:
    """Finished episodes of each batch into ``episodes.csv`` and a rolling summary.

    Every finished episode (``("next", "done")``) becomes one row: its index, wall time,
    curriculum stage, worker count, episode seed and the per-episode entries of
    ``("next", "robot", "episode")``, the collision split (worker, equipment, obstacle)
    last. :meth:`summary` is
    :func:`~casn_marl.metrics.summarize` over the last ``window`` episodes (an
    :class:`~casn_marl.curriculum.EpisodeWindow`, as a curriculum stage judges). On
    resume the file is cut back to the checkpoint's episode count, so rows written after
    the last checkpoint (by a run that was killed) are neither lost nor doubled: the
    resumed run writes them again, identically.

    Args:
        run: the run directory.
        window: episodes in the rolling summary.
        total: episodes the run will train (the progress bar's length).
        progress: draw a tqdm bar over episodes.
        state: :meth:`state_dict` of the checkpoint being resumed, or None.
    """

    COLUMNS = (
        "episode",
        "wall_s",
        "stage",
        "n_humans",
        "episode_seed",
        "success",
        "collision",
        "timeout",
        "nav_time",
        "steps",
        "discounted_return",
        "violation_steps_small",
        "violation_steps_medium",
        "violation_steps_large",
        "violation_sep_small",
        "violation_sep_medium",
        "violation_sep_large",
        *COLLISION_KEYS,
    )
    #: The columns of the files written before the collision split: a resumed run keeps
    #: its file's columns, so its rows stay aligned with its header.
    COLUMNS_BEFORE_SPLIT = COLUMNS[: -len(COLLISION_KEYS)]

    def __init__(
        self,
        run: RunDir,
        window: int = 500,
        total: int | None = None,
        progress: bool = True,
        state: dict | None = None,
    ):
        self.file = run.path / "episodes.csv"
        self.episodes = 0
        self.frames = 0
        self.elapsed = 0.0
        self._window = EpisodeWindow(window)
        self.columns = self.COLUMNS
        if state is not None:
            self.episodes, self.frames, self.elapsed = _checked_counts(state)
            self._window.load_state_dict(state["recent"])
            self.columns = self._truncate(self.episodes)
        else:
            with open(self.file, "w", newline="") as fh:
                csv.writer(fh).writerow(self.COLUMNS)
        self._t0 = time.time() - self.elapsed
        self._bar = None
        if progress:
            from tqdm.auto import tqdm

            self._bar = tqdm(total=total, initial=self.episodes, unit="ep")

    def _truncate(self, rows: int) -> tuple[str, ...]:
        """Keep the header and the first ``rows`` complete rows of ``episodes.csv``;
        returns the header's columns (:attr:`COLUMNS`, or an older file's).

        The bytes are kept as written (CSV's CRLF line ends), so a resumed run's file is
        the uninterrupted run's. Only a regular file is read (a FIFO would block, a link
        to a device never end), and no more than its ``rows + 1`` lines of at most
        :data:`MAX_ROW_BYTES` each.
        """
        try:
            info = os.lstat(self.file)
        except FileNotFoundError:
            raise CheckpointError(
                f"{self.file}: missing; cannot resume this run's episode log"
            ) from None
        if not stat.S_ISREG(info.st_mode):
            raise CheckpointError(f"{self.file}: not a regular file; cannot resume this run")
        kept = []
        with open(self.file, "rb") as fh:
            while len(kept) < rows + 1:
                line = fh.readline(MAX_ROW_BYTES + 1)
                if not line.endswith(b"\n"):  # the end of the file, or a torn last row
                    if len(line) > MAX_ROW_BYTES:
                        raise CheckpointError(
                            f"{self.file}: line {len(kept) + 1} is over {MAX_ROW_BYTES} "
                            "bytes; not this run's episode log"
                        )
                    break
                kept.append(line)
        if len(kept) < rows + 1:
            raise CheckpointError(
                f"{self.file}: {max(len(kept) - 1, 0)} rows, the checkpoint needs {rows}"
            )
        header = tuple(kept[0].decode("utf-8", "replace").strip().split(","))
        if header not in (self.COLUMNS, self.COLUMNS_BEFORE_SPLIT):
            raise CheckpointError(
                f"{self.file}: header {','.join(header)[:200]!r} is not an episode log's; "
                "cannot resume this run"
            )
        tmp = self.file.with_name(self.file.name + ".tmp")
        tmp.write_bytes(b"".join(kept))
        tmp.replace(self.file)
        return header

    def add(self, batch) -> int:
        """Read a collected batch; returns how many episodes it finished."""
        mask = batch.get(("collector", "mask"), None)
        self.frames += int(mask.sum()) if mask is not None else batch.numel()
        done = batch.get(("next", "done"))[..., 0]
        if mask is not None:
            done = done & mask
        finished = batch.get(("next", "robot", "episode"))[done]
        n = finished.shape[0]
        if n:
            flat = {k: finished.get(k).reshape(n, -1).cpu() for k in EPISODE_KEYS}
            self._write(
                flat,
                batch.get(("next", "curriculum", "stage"))[done].cpu(),
                batch.get(("curriculum", "n_humans"))[done].cpu(),
                batch.get(("next", "robot", "info", "episode_seed"))[done].reshape(n).cpu(),
            )
            self._window.add(flat)
            self.episodes += n
        if self._bar is not None:
            self._bar.update(n)
            self._bar.set_postfix(self._postfix(batch), refresh=False)
        return n

    def _postfix(self, batch) -> dict:
        post = {"stage": int(batch.get(("next", "curriculum", "stage")).max())}
        post["humans"] = f"{float(batch.get(('curriculum', 'n_humans')).double().mean()):.1f}"
        s = self.summary()
        if s is not None:
            post["success"] = f"{s['success_rate']:.2f}"
            post["collision"] = f"{s['collision_rate']:.2f}"
            post["viol s/m/l"] = "/".join(
                f"{s[f'violation_freq_{z}']:.3f}" for z in ("small", "medium", "large")
            )
        return post

    def summary(self) -> dict | None:
        """:func:`~casn_marl.metrics.summarize` of the last ``window`` finished episodes
        (None before any)."""
        return self._window.summary()

    def scalars(self) -> dict[str, float]:
        """``episodes``, ``frames`` and the rolling summary as ``train/<key>``."""
        out = {"episodes": float(self.episodes), "frames": float(self.frames)}
        for k, v in (self.summary() or {}).items():
            if v is not None and k != "episodes":
                out[f"train/{k}"] = float(v)
        return out

    def done(self, cfg: TrainConfig) -> bool:
        """Whether the run's budget (episodes, or frames) is spent."""
        return self.episodes >= cfg.episodes or (
            cfg.frames is not None and self.frames >= cfg.frames
        )

    def _write(self, flat, stage, n_humans, seeds) -> None:
        self.elapsed = time.time() - self._t0
        vs = flat["violation_steps"].tolist()
        vsep = flat["violation_separation_sum"].tolist()
        kinds = self.columns[len(self.COLUMNS_BEFORE_SPLIT) :]  # the header's split, if any
        if kinds:
            split = torch.stack([flat[k].reshape(-1) for k in kinds], 1).int().tolist()
        else:
            split = [[]] * stage.shape[0]
        with open(self.file, "a", newline="") as fh:
            w = csv.writer(fh)
            for i in range(stage.shape[0]):
                w.writerow(
                    [
                        self.episodes + i,
                        f"{self.elapsed:.1f}",
                        int(stage[i]),
                        int(n_humans[i]),
                        int(seeds[i]),
                        int(flat["success"][i]),
                        int(flat["collision"][i]),
                        int(flat["timeout"][i]),
                        f"{float(flat['nav_time'][i]):.2f}",
                        int(flat["steps"][i]),
                        f"{float(flat['discounted_return'][i]):.5f}",
                        *vs[i],
                        *(f"{x:.5f}" for x in vsep[i]),
                        *split[i],
                    ]
                )

    def state_dict(self) -> dict:
        return {
            "episodes": self.episodes,
            "frames": self.frames,
            "elapsed": time.time() - self._t0,
            "recent": self._window.state_dict(),
        }

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()


def _checked_counts(state) -> tuple[int, int, float]:
    """The episode log's ``(episodes, frames, elapsed)`` of a checkpoint's ``"log"``,
    checked: counts are non-negative ints, the wall time a finite non-negative float.

    Raises:
        CheckpointError: naming the entry (``log.episodes``, ...).
    """
    if not isinstance(state, dict):
        raise CheckpointError(f"checkpoint: log is {type(state).__name__}, not a dict")
    out = []
    for key, kind in (("episodes", int), ("frames", int), ("elapsed", float)):
        value = state.get(key)
        if isinstance(value, torch.Tensor) and value.numel() == 1:
            value = value.item()
        ok = isinstance(value, (int, float)) and not isinstance(value, bool)
        ok = ok and math.isfinite(value) and value >= 0 and (kind is float or value == int(value))
        if not ok:
            raise CheckpointError(
                f"checkpoint: log.{key} = {value!r}; expected a non-negative "
                f"{'number' if kind is float else 'integer'}"
            )
        out.append(kind(value))
    return tuple(out)
