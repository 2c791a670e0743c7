"""Drawing the crowd world with matplotlib, and writing episodes to GIF or MP4.

The views (:class:`~casn_marl.pettingzoo_env.CASNParallelEnv`, the Gymnasium env) keep one
small :class:`Snapshot` per step; a :class:`Renderer` draws a snapshot with the robot's
path so far. Each worker is a disc coloured by its type inside a ring showing its work
zone; a zone the robot is inside gets a red edge.

``rgb_array`` rendering uses an off-screen Agg canvas (no pyplot, no window, whatever the
session's backend); ``human`` rendering uses one pyplot window updated with
``plt.pause``. Each renderer reuses one figure: only the artists are redrawn.

Example:
    >>> env = casn_marl.parallel_env(render_mode="rgb_array")
    >>> env.reset(seed=0)
    >>> while env.agents:
    ...     env.step({a: env.action_space(a).sample() for a in env.agents})
    >>> save_video(env, "episode.gif")  # every step of the episode just played
"""

from __future__ import annotations

import warnings
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from .config import CrowdConfig
from .metrics import Event
from .worker_types import WorkerType

__all__ = ["Snapshot", "snapshot", "Renderer", "render_frames", "save_video", "TYPE_COLORS"]

#: Fill colour of each worker type (indexed by :class:`~casn_marl.worker_types.WorkerType`).
TYPE_COLORS = ("tab:blue", "tab:orange", "tab:green")
_TYPE_LABELS = ("normal", "load-carrying", "in-activity")
_VIOLATION_COLOR = "red"
_ROBOT_COLOR = "gold"


@dataclass(frozen=True)
class Snapshot:
    """What one frame shows: environment 0 of a world at one instant (numpy, float32).

    Attributes:
        time: seconds since the reset.
        robot_position, robot_goal: ``[2]``.
        robot_radius: metres.
        position: ``[N, 2]`` worker positions.
        radius, zone: ``[N]`` body and work-zone radii.
        worker_type: ``[N]`` int64.
        active: ``[N]`` bool.
        violated: ``[N]`` bool, the robot came within the worker's zone on the last step.
        event: the last step's :class:`~casn_marl.metrics.Event` code.
    """

    time: float
    robot_position: np.ndarray
    robot_goal: np.ndarray
    robot_radius: float
    position: np.ndarray
    radius: np.ndarray
    zone: np.ndarray
    worker_type: np.ndarray
    active: np.ndarray
    violated: np.ndarray
    event: int


def snapshot(
    world, separation: torch.Tensor | None = None, event: int = Event.NONE, env: int = 0
) -> Snapshot:
    """Capture environment ``env`` of a :class:`~casn_marl.world.world.CrowdWorld`.

    Args:
        world: the world, after a reset or a step.
        separation: ``[B, N]`` the last step's separations, or None (at reset) to use the
            current surface-to-surface distances.
        event: the last step's event code.
        env: which of the B environments.
    """
    if separation is None:
        separation = world.separation_now()
    zone = world.worker_zone()[env]
    active = world.active[env]
    numpy = lambda t: t.detach().to("cpu", torch.float32).numpy()
    return Snapshot(
        time=float(world.time[env]),
        robot_position=numpy(world.robot_position[env]),
        robot_goal=numpy(world.robot_goal[env]),
        robot_radius=float(world.robot_radius[env]),
        position=numpy(world.position[env]),
        radius=numpy(world.radius[env]),
        zone=numpy(zone),
        worker_type=world.worker_type[env].cpu().numpy(),
        active=active.cpu().numpy(),
        violated=(active & (separation[env] < zone)).cpu().numpy(),
        event=int(event),
    )


def _extent(config: CrowdConfig) -> float:
    """Half-width of the square the scenario lives in, with a margin."""
    half = (
        config.circle_radius + 1.0
        if config.scenario == "circle_crossing"
        else config.square_width / 2 + 0.5
    )
    corners = np.abs(np.array([config.robot_start, config.robot_goal])).max()
    return float(max(half, corners + 1.0))


class Renderer:
    """Draws :class:`Snapshot` frames on one reused matplotlib figure.

    Args:
        config: the world's configuration (fixes the axes' extent).
        mode: ``"rgb_array"`` (off-screen, :meth:`draw` returns an ``[H, W, 3]`` uint8
            array) or ``"human"`` (a pyplot window, :meth:`draw` returns None).
        size_px: the square image's side in pixels.
    """

    def __init__(self, config: CrowdConfig, mode: str = "rgb_array", size_px: int = 480):
        if mode not in ("rgb_array", "human"):
            raise ValueError(f"render_mode: unknown {mode!r}; choose 'rgb_array' or 'human'")
        self.config = config
        self.mode = mode
        self.size_px = size_px
        self.extent = _extent(config)
        self._figure = None
        self._axes = None

    def _ensure_figure(self):
        if self._figure is not None:
            return
        dpi = 100
        size = (self.size_px / dpi, self.size_px / dpi)
        if self.mode == "human":
            import matplotlib.pyplot as plt

            self._figure = plt.figure(figsize=size, dpi=dpi)
        else:
            # An off-screen canvas: no pyplot state, no window, independent of the backend.
            from matplotlib.backends.backend_agg import FigureCanvasAgg
            from matplotlib.figure import Figure

            self._figure = Figure(figsize=size, dpi=dpi)
            FigureCanvasAgg(self._figure)
        self._axes = self._figure.add_axes((0.08, 0.06, 0.9, 0.88))

    def draw(self, frame: Snapshot, path: np.ndarray | None = None) -> np.ndarray | None:
        """Draw one frame.

        Args:
            frame: what to draw.
            path: ``[T, 2]`` the robot's positions so far (its trajectory), or None.

        Returns:
            ``[H, W, 3]`` uint8 in ``rgb_array`` mode, None in ``human`` mode.
        """
        from matplotlib.colors import to_rgba
        from matplotlib.lines import Line2D
        from matplotlib.patches import Circle

        self._ensure_figure()
        ax = self._axes
        ax.clear()
        ax.set_xlim(-self.extent, self.extent)
        ax.set_ylim(-self.extent, self.extent)
        ax.set_aspect("equal")
        ax.tick_params(labelsize=7)

        for i in np.flatnonzero(frame.active):
            colour = TYPE_COLORS[int(frame.worker_type[i])]
            centre = tuple(frame.position[i])
            violated = bool(frame.violated[i])
            ax.add_patch(
                Circle(
                    centre,
                    frame.radius[i] + frame.zone[i],
                    facecolor=to_rgba(colour, 0.15),  # a faint zone, a solid edge
                    edgecolor=_VIOLATION_COLOR if violated else colour,
                    linewidth=2.5 if violated else 0.8,
                    linestyle="-" if violated else "--",
                )
            )
            ax.add_patch(
                Circle(centre, frame.radius[i], facecolor=colour, edgecolor="black", linewidth=0.6)
            )
            ax.text(*centre, str(i), fontsize=7, ha="center", va="center")

        if path is not None and len(path) > 1:
            ax.plot(path[:, 0], path[:, 1], color="black", linewidth=1.0, linestyle=":")
        ax.plot(*frame.robot_goal, marker="*", markersize=14, color="red", linestyle="none")
        ax.add_patch(
            Circle(
                tuple(frame.robot_position),
                frame.robot_radius,
                facecolor=_ROBOT_COLOR,
                edgecolor="black",
                linewidth=1.2,
            )
        )

        handles = [
            Line2D(
                [], [], marker="o", linestyle="none", color=TYPE_COLORS[t], label=_TYPE_LABELS[t]
            )
            for t in WorkerType
        ]
        handles += [
            Line2D(
                [],
                [],
                marker="o",
                linestyle="none",
                color=_ROBOT_COLOR,
                markeredgecolor="black",
                label="robot",
            ),
            Line2D([], [], color=_VIOLATION_COLOR, label="zone violated"),
        ]
        ax.legend(handles=handles, loc="upper right", fontsize=6, framealpha=0.8)
        ax.set_title(f"t = {frame.time:5.2f} s   {Event(frame.event).name.lower()}", fontsize=9)

        if self.mode == "human":
            import matplotlib.pyplot as plt

            self._figure.canvas.draw_idle()
            with warnings.catch_warnings():
                # Headless (Agg) sessions: plt.pause cannot show a window; that is fine.
                warnings.simplefilter("ignore", UserWarning)
                plt.pause(1e-3)
            return None
        canvas = self._figure.canvas
        canvas.draw()
        return np.asarray(canvas.buffer_rgba())[..., :3].copy()

    def close(self) -> None:
        """Release the figure."""
        if self._figure is not None and self.mode == "human":
            import matplotlib.pyplot as plt

            plt.close(self._figure)
        self._figure = None
        self._axes = None


def render_frames(
    history: Iterable[Snapshot], config: CrowdConfig, size_px: int = 480
) -> list[np.ndarray]:
    """Draw every snapshot of an episode, each with the robot's path up to it.

    Returns:
        A list of ``[H, W, 3]`` uint8 frames.
    """
    history = list(history)
    renderer = Renderer(config, "rgb_array", size_px)
    path = np.stack([s.robot_position for s in history]) if history else None
    frames = [renderer.draw(s, path[: t + 1]) for t, s in enumerate(history)]
    renderer.close()
    return frames


def save_video(env_or_frames, path, fps: int = 4) -> Path:
    """Write an episode to ``path`` (``.gif`` or ``.mp4``).

    Args:
        env_or_frames: an environment with ``episode_frames()`` (the PettingZoo or
            Gymnasium view, wrapped or not: every step of its current or last episode is
            drawn), or an iterable of ``[H, W, 3]`` uint8 frames.
        path: the output file; its suffix picks the format.
        fps: frames per second (the default shows CrowdNav's 0.25 s steps in real time).

    Returns:
        The path written.

    Raises:
        ValueError: no frames, frames of different shapes, or an unknown suffix.
        RuntimeError: ``.mp4`` without the ``imageio-ffmpeg`` package.
    """
    import imageio.v3 as iio

    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in (".gif", ".mp4"):
        raise ValueError(f"path: unknown video format {path.suffix!r}; use .gif or .mp4")
    if not isinstance(fps, int | float) or fps <= 0:
        raise ValueError(f"fps: expected a positive number, got {fps!r}")
    source = getattr(env_or_frames, "unwrapped", env_or_frames)
    if hasattr(source, "episode_frames"):
        frames = source.episode_frames()
    else:
        frames = [np.asarray(f) for f in env_or_frames]
    if not frames:
        raise ValueError("env_or_frames: no frames to write")
    shapes = {f.shape for f in frames}
    if len(shapes) != 1 or len(frames[0].shape) != 3 or frames[0].shape[2] != 3:
        raise ValueError(f"env_or_frames: expected frames of one shape [H, W, 3], got {shapes}")
    stack = np.stack(frames).astype(np.uint8)
    if suffix == ".gif":
        iio.imwrite(path, stack, extension=".gif", duration=1000 / fps, loop=0)
    else:
        try:
            import imageio_ffmpeg  # noqa: F401
        except ImportError as exc:
            raise RuntimeError(
                "save_video: writing .mp4 needs the imageio-ffmpeg package "
                "(pip install imageio-ffmpeg); save a .gif instead"
            ) from exc
        iio.imwrite(path, stack, plugin="FFMPEG", fps=fps)
    return path


def render_episode(
    policy="orca",
    *,
    seed: int = 1000,
    n_humans: int = 5,
    out="episode.gif",
    human_policy="orca",
    fps: int = 4,
    size_px: int = 480,
    device="cpu",
    layout=None,
) -> Path:
    """Play one episode with a robot policy and write it as a video (``casn render``).

    Args:
        policy: ``"orca"``, a run directory, a ``policy.pt`` or ``"pretrained:NAME"``
            (see :func:`casn_marl.robot_policies.resolve_policy`), or a resolved RobotPolicy.
        seed: the episode seed (CrowdNav's test cases are 1000-1499).
        n_humans: workers.
        out: ``.gif`` or ``.mp4`` path.
        human_policy: the workers' policy.
        device: torch device of the world (the frames are drawn on the CPU).
        layout: a layout name or file replacing the one the policy trained in (None
            keeps it).

    Returns:
        The path written.
    """
    from .evaluation import rollout
    from .robot_policies import resolve_policy
    from .world import CrowdWorld

    robot = resolve_policy(policy) if isinstance(policy, str) else policy
    trained = robot.trained_world()
    if layout is not None:
        trained["layout"] = layout
    world = CrowdWorld(
        None, 1, device=device, human_policy=human_policy, n_humans=n_humans, **trained
    )
    world.reset(torch.tensor([seed]))
    history = [snapshot(world)]
    for step in rollout(world, robot):
        history.append(snapshot(world, step.separation, int(step.info["event"][0])))
    return save_video(render_frames(history, world.config, size_px), out, fps=fps)
