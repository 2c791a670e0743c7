"""Schedules of the off-policy learners: exploration over episodes, updates over frames."""

from __future__ import annotations

__all__ = ["epsilon_at", "UpdateCounter", "EpisodePeriod", "schedule_state"]


def epsilon_at(episodes: int, start: float, end: float, decay_episodes: int) -> float:
    """Epsilon after ``episodes`` finished episodes: linear from ``start`` to ``end`` over
    ``decay_episodes``, then ``end``."""
    frac = min(1.0, episodes / max(1, decay_episodes))
    return start + frac * (end - start)


class UpdateCounter:
    """Gradient steps per batch at ``updates_per_frame``, the fraction carried over to
    the next batch (``carry``, checkpointed)."""

    def __init__(self, updates_per_frame: float, carry: float = 0.0):
        self.rate, self.carry = updates_per_frame, carry

    def __call__(self, frames: int) -> int:
        """Gradient steps due for ``frames`` newly collected frames."""
        due = self.carry + frames * self.rate
        steps = int(due)
        self.carry = due - steps
        return steps


class EpisodePeriod:
    """A period in finished episodes (a target network's hard copy): :meth:`due` once each
    time the episode count crosses a multiple of ``period``.

    Attributes:
        last: the episode count at the last time it was due (checkpointed).
    """

    def __init__(self, period: int, last: int = 0):
        self.period, self.last = period, last

    def due(self, episodes: int) -> bool:
        """Whether ``episodes`` finished episodes crossed a multiple since :attr:`last`."""
        if episodes // self.period > self.last // self.period:
            self.last = episodes
            return True
        return False


def schedule_state(updates: UpdateCounter, copies: EpisodePeriod, eps: float) -> dict:
    """The off-policy schedules' part of a checkpoint (``update_carry``, ``copied_at``,
    ``eps``: the exploration probability now)."""
    return {"update_carry": updates.carry, "copied_at": copies.last, "eps": eps}
