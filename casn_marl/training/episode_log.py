"""The episode log: every finished training episode into ``episodes.csv``, and a rolling
summary for the logger and the progress bar."""

from __future__ import annotations

import csv
import time

from ..checkpoint import CheckpointError
from ..curriculum import EpisodeWindow
from ..metrics import EPISODE_KEYS
from .base import TrainConfig
from .rundir import RunDir

__all__ = ["EpisodeLog"]


class EpisodeLog:
    """Finished episodes of each batch into ``episodes.csv`` and a rolling summary.

    Every finished episode (``("next", "done")``) becomes one row: its index, wall time,
    curriculum stage, worker count, episode seed and the per-episode entries of
    ``("next", "robot", "episode")``. :meth:`summary` is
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
    )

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
        if state is not None:
            self.episodes = int(state["episodes"])
            self.frames = int(state["frames"])
            self.elapsed = float(state["elapsed"])
            self._window.load_state_dict(state["recent"])
            self._truncate(self.episodes)
        else:
            with open(self.file, "w", newline="") as fh:
                csv.writer(fh).writerow(self.COLUMNS)
        self._t0 = time.time() - self.elapsed
        self._bar = None
        if progress:
            from tqdm.auto import tqdm

            self._bar = tqdm(total=total, initial=self.episodes, unit="ep")

    def _truncate(self, rows: int) -> None:
        """Keep the header and the first ``rows`` complete rows of ``episodes.csv``."""
        if not self.file.exists():
            raise CheckpointError(f"{self.file}: missing; cannot resume this run's episode log")
        lines = self.file.read_text().splitlines(keepends=True)
        complete = [line for line in lines if line.endswith("\n")]
        if len(complete) < rows + 1:
            raise CheckpointError(
                f"{self.file}: {len(complete) - 1} rows, the checkpoint needs {rows}"
            )
        tmp = self.file.with_name(self.file.name + ".tmp")
        tmp.write_text("".join(complete[: rows + 1]))
        tmp.replace(self.file)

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
