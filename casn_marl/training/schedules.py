"""Schedules of the off-policy learners: exploration over episodes, updates over frames."""

from __future__ import annotations

__all__ = ["epsilon_at", "UpdateCounter"]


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
