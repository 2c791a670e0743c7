"""Worker types and their work zones (the paper's Table 1)."""

from __future__ import annotations

from enum import IntEnum

__all__ = ["WorkerType", "DEFAULT_ZONES", "ZONE_NAMES"]


class WorkerType(IntEnum):
    """A construction worker's type; its value indexes the zone vectors.

    The work zone is the surface-to-surface separation a robot must keep:
    NORMAL 0.2 m (small), LOAD_CARRYING 0.3 m (medium), IN_ACTIVITY 0.4 m (large).
    """

    NORMAL = 0
    LOAD_CARRYING = 1
    IN_ACTIVITY = 2

    @property
    def default_zone(self) -> float:
        """The paper's work-zone radius (m) for this type."""
        return DEFAULT_ZONES[int(self)]


#: Work-zone radii in metres, indexed by :class:`WorkerType` (Table 1).
DEFAULT_ZONES: tuple[float, float, float] = (0.2, 0.3, 0.4)

#: Zone names in WorkerType order, as the paper's table columns use them.
ZONE_NAMES: tuple[str, str, str] = ("small", "medium", "large")
