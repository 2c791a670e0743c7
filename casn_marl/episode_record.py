"""The steps of one episode of a B = 1 view, kept for drawing it afterwards.

The PettingZoo (and so the Gymnasium) view records each step's moving parts (time, the
robot's and the workers' positions, the separations, the event) and the episode's fixed
parts once at reset; :class:`EpisodeRecord` turns them into
:class:`~casn_marl.render.Snapshot` s only when drawn (building them costs more than
recording a step). A record also keeps the name (or file) of the layout its episode plays
in (:attr:`EpisodeRecord.layout`).
"""

from __future__ import annotations

import copy

import numpy as np

from .render import snapshot

__all__ = ["EpisodeRecord"]


class EpisodeRecord:
    """The recorded steps of the current episode of env 0 of a world."""

    def __init__(self):
        # One (time, robot_position, position, separation, event) per step, tensors the
        # world replaces at every step (never edits in place), so no copy is needed.
        self.steps: list[tuple] = []
        self._constants: _EpisodeConstants | None = None

    def start(self, world, separation, event: int) -> None:
        """Start a new record at ``world``'s reset state (its fixed parts copied)."""
        self._constants = _EpisodeConstants(world)
        self.steps = []
        self.append(world, separation, event)

    def append(self, world, separation, event: int) -> None:
        """Record ``world``'s state after a step, its ``separation`` ``[1, N]`` and
        ``event`` (and its moving equipment, where it has any)."""
        equipment = _moving_equipment(world)
        self.steps.append(
            (world.time, world.robot_position, world.position, separation, event, equipment)
        )

    def __len__(self) -> int:
        return len(self.steps)

    @property
    def layout(self) -> str | None:
        """The layout of the recorded episode: its config's ``layout``, a shipped name or a
        layout file (None before the first :meth:`start`)."""
        return None if self._constants is None else self._constants.layout

    def robot_path(self) -> np.ndarray:
        """``[T, 2]`` the robot's positions since the reset (T = steps + 1)."""
        return (
            np.stack([h[1][0].cpu().numpy() for h in self.steps])
            if self.steps
            else np.zeros((0, 2), dtype=np.float32)
        )

    def snapshots(self, start: int = 0) -> list:
        """The :class:`~casn_marl.render.Snapshot` s of the recorded steps from ``start``
        on."""
        frames = []
        layout = self._constants.layout
        for time, robot_position, position, separation, event, equipment in self.steps[start:]:
            world = self._constants.at(time, robot_position, position, equipment)
            frames.append(snapshot(world, separation, event, layout=layout))
        return frames


# The equipment state a frame draws, copied each step (the world may update it in place).
_EQUIPMENT_FIELDS = (
    "equipment_position",
    "equipment_velocity",
    "equipment_radius",
    "equipment_active",
)


def _moving_equipment(world) -> dict:
    """``world``'s moving equipment state (empty without any)."""
    position = getattr(world, "equipment_position", None)
    if position is None or position.shape[-2] == 0:
        return {}
    return {k: getattr(world, k).clone() for k in _EQUIPMENT_FIELDS if hasattr(world, k)}


class _EpisodeConstants:
    """What render.snapshot reads of the world that stays fixed within an episode (copied
    at reset), with :meth:`at` supplying the moving parts of one recorded step."""

    def __init__(self, world):
        self.config = world.config
        self.layout = world.config.layout
        self.robot_goal = world.robot_goal.clone()
        self.robot_radius = world.robot_radius.clone()
        self.radius = world.radius.clone()
        self.worker_type = world.worker_type.clone()
        self.active = world.active.clone()
        self._zone = world.worker_zone().clone()

    def worker_zone(self):
        return self._zone

    def at(self, time, robot_position, position, equipment):
        frame = copy.copy(self)
        frame.time, frame.robot_position, frame.position = time, robot_position, position
        for k, v in equipment.items():
            setattr(frame, k, v)
        return frame
