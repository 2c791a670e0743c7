"""Drawing the crowd world with matplotlib, and writing episodes to GIF or MP4.

The views (:class:`~casn_marl.pettingzoo_env.CASNParallelEnv`, the Gymnasium env) keep one
small :class:`Snapshot` per step; a :class:`Renderer` draws a snapshot with the robot's
path so far. Each worker is a disc coloured by its type inside a ring showing its work
zone; a zone the robot is inside gets a red edge. On a site (:mod:`casn_marl.layouts`)
the frame also shows the layout's obstacles, coloured by kind (:func:`draw_layout`, usable
on its own axes), and each vehicle of moving equipment inside its equipment zone.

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
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from .config import CrowdConfig
from .layouts import WORKER_TYPE_NAMES, Layout, load_layout
from .metrics import Event
from .worker_types import WorkerType

__all__ = [
    "Snapshot",
    "snapshot",
    "Renderer",
    "render_frames",
    "save_video",
    "draw_frame",
    "draw_layout",
    "layout_limits",
    "layout_spec",
    "TYPE_COLORS",
    "KIND_COLORS",
    "EQUIPMENT_COLOR",
]

#: Fill colour of each worker type (indexed by :class:`~casn_marl.worker_types.WorkerType`).
TYPE_COLORS = ("tab:blue", "tab:orange", "tab:green")
_TYPE_LABELS = ("normal", "load-carrying", "in-activity")
_VIOLATION_COLOR = "red"
_ROBOT_COLOR = "gold"
#: Fill colour of each obstacle kind (:data:`~casn_marl.layouts.OBSTACLE_KINDS`).
KIND_COLORS = {
    "wall": "#4d4d4d",
    "column": "#8c8c8c",
    "stack": "#a0522d",
    "work_face": "#6b8e23",
    "block": "#2f4f4f",
}
#: Colour of moving equipment (the vehicle and its zone).
EQUIPMENT_COLOR = "tab:purple"
#: The equipment zone (m) where the config has none.
DEFAULT_EQUIPMENT_ZONE = 1.0
_EMPTY2 = np.zeros((0, 2), dtype=np.float32)
_EMPTY = np.zeros(0, dtype=np.float32)


@dataclass(frozen=True)
class Snapshot:
    """What one frame shows: one environment of a world at one instant (numpy, float32).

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
        layout: the env's :class:`~casn_marl.layouts.Layout`, or None in the open world.
        equipment_position, equipment_velocity: ``[Q, 2]`` moving equipment (Q = 0
            without any).
        equipment_radius, equipment_zone: ``[Q]`` body and zone radii (m).
        equipment_active, equipment_violated: ``[Q]`` bool: the vehicle is on the site;
            the robot is within its zone.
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
    layout: Layout | None = None
    equipment_position: np.ndarray = field(default_factory=lambda: _EMPTY2)
    equipment_velocity: np.ndarray = field(default_factory=lambda: _EMPTY2)
    equipment_radius: np.ndarray = field(default_factory=lambda: _EMPTY)
    equipment_zone: np.ndarray = field(default_factory=lambda: _EMPTY)
    equipment_active: np.ndarray = field(default_factory=lambda: _EMPTY.astype(bool))
    equipment_violated: np.ndarray = field(default_factory=lambda: _EMPTY.astype(bool))


def _numpy(t: torch.Tensor) -> np.ndarray:
    return t.detach().to("cpu", torch.float32).numpy()


def layout_spec(world, env: int = 0):
    """The layout env ``env`` of ``world`` was reset on, as its config names it (a name, a
    path or a :class:`~casn_marl.layouts.Layout`).

    That is ``world.env_layout(env)`` where the world has it; else the row of env ``env``
    in the world's obstacle table (``world.obstacles``: ``names`` and ``index [B]``), which
    follows each reset's config (a curriculum's stages may change the layout); else the
    world's config's.
    """
    per_env = getattr(world, "env_layout", None)
    if callable(per_env):
        return per_env(env)
    table = getattr(world, "obstacles", None)
    if hasattr(table, "names") and hasattr(table, "index"):
        return table.names[int(table.index[env])]
    return world.config.layout


def _site(spec) -> Layout | None:
    """A layout by name, path or as is; None for None or a layout without anything to draw."""
    if spec is None:
        return None
    layout = load_layout(spec)
    return None if layout.is_open else layout


def _equipment(world, env: int) -> dict:
    """The :class:`Snapshot` fields of env ``env``'s moving equipment (none without the
    world's ``equipment_*`` state)."""
    position = getattr(world, "equipment_position", None)
    if position is None or position.shape[-2] == 0:
        return {}
    position = position[env]
    radius = world.equipment_radius[env]
    active = world.equipment_active[env]
    velocity = getattr(world, "equipment_velocity", None)
    velocity = torch.zeros_like(position) if velocity is None else velocity[env]
    zone = getattr(world.config, "equipment_zone", DEFAULT_EQUIPMENT_ZONE)
    zone = torch.full_like(radius, float(zone))
    gap = (position - world.robot_position[env]).norm(dim=-1) - radius - world.robot_radius[env]
    return dict(
        equipment_position=_numpy(position),
        equipment_velocity=_numpy(velocity),
        equipment_radius=_numpy(radius),
        equipment_zone=_numpy(zone),
        equipment_active=active.cpu().numpy(),
        equipment_violated=(active & (gap < zone)).cpu().numpy(),
    )


def snapshot(
    world,
    separation: torch.Tensor | None = None,
    event: int = Event.NONE,
    env: int = 0,
    *,
    layout: Layout | None | str = "auto",
) -> Snapshot:
    """Capture environment ``env`` of a :class:`~casn_marl.world.world.CrowdWorld`.

    Args:
        world: the world, after a reset or a step.
        separation: ``[B, N]`` the last step's separations, or None (at reset) to use the
            current surface-to-surface distances.
        event: the last step's event code.
        env: which of the B environments.
        layout: the env's layout (a :class:`~casn_marl.layouts.Layout`, a name or a
            path; None: open), or ``"auto"`` for :func:`layout_spec`'s.
    """
    if separation is None:
        separation = world.separation_now()
    zone = world.worker_zone()[env]
    active = world.active[env]
    return Snapshot(
        time=float(world.time[env]),
        robot_position=_numpy(world.robot_position[env]),
        robot_goal=_numpy(world.robot_goal[env]),
        robot_radius=float(world.robot_radius[env]),
        position=_numpy(world.position[env]),
        radius=_numpy(world.radius[env]),
        zone=_numpy(zone),
        worker_type=world.worker_type[env].cpu().numpy(),
        active=active.cpu().numpy(),
        violated=(active & (separation[env] < zone)).cpu().numpy(),
        event=int(event),
        layout=_site(layout_spec(world, env) if layout == "auto" else layout),
        **_equipment(world, env),
    )


# --------------------------------------------------------------------------------------
# the site: obstacles, regions, equipment
# --------------------------------------------------------------------------------------


def layout_limits(layout, margin: float = 0.3) -> tuple[float, float, float, float]:
    """``(x0, y0, x1, y1)`` a frame of ``layout`` shows: its ``bounds``, or the box around
    its polygons and regions widened by ``margin`` (m)."""
    layout = load_layout(layout)
    if layout.bounds is not None:
        return layout.bounds
    points = [np.asarray(poly, dtype=np.float64) for poly in layout.polygons]
    for region in _regions(layout):
        points.append(region.probe().numpy())
    if not points:
        raise ValueError(f"layout: {layout.name!r} has no bounds, obstacles or regions")
    points = np.concatenate(points)
    (x0, y0), (x1, y1) = points.min(0) - margin, points.max(0) + margin
    return float(x0), float(y0), float(x1), float(y1)


def _regions(layout: Layout):
    """Every region of ``layout``: the robot's, then each route's spawns and goals."""
    yield from layout.robot_start
    yield from layout.robot_goal
    for routes in layout.routes.values():
        for route in routes:
            yield from route.spawn
            yield from route.goal


def _region_patch(region, colour, alpha: float):
    from matplotlib.colors import to_rgba
    from matplotlib.patches import Circle, Rectangle

    style = dict(facecolor=to_rgba(colour, alpha), edgecolor=to_rgba(colour, 0.5),
                 linewidth=0.6, linestyle=":", zorder=0.2)  # fmt: skip
    if region.kind == "rect":
        x0, y0, x1, y1 = region.params
        return Rectangle((x0, y0), x1 - x0, y1 - y0, **style)
    cx, cy, r = region.params
    return Circle((cx, cy), r, **style)


def draw_layout(ax, layout, *, regions: bool = True, legend: bool = False) -> list:
    """Draw a layout's obstacles (and, faintly, its regions) on matplotlib axes ``ax``.

    Polygons are filled in their kind's colour (:data:`KIND_COLORS`); a two-vertex wall
    is a thick line. With ``regions``, the robot's start and goal regions are drawn in its
    colour and each worker type's spawn and goal regions in the type's
    (:data:`TYPE_COLORS`), with the routes' waypoints as crosses, and each vehicle's loop
    (a layout's moving equipment) as a dashed line.

    Args:
        ax: matplotlib axes (their limits are left as they are: see
            :func:`layout_limits`).
        layout: a :class:`~casn_marl.layouts.Layout`, a shipped name or a TOML path.
        regions: also draw the spawn and goal regions, the waypoints and the vehicles'
            loops.
        legend: add a legend of the obstacle kinds drawn.

    Returns:
        The artists added (patches and lines), obstacles first.
    """
    from matplotlib.lines import Line2D
    from matplotlib.patches import Polygon

    layout = load_layout(layout)
    artists = []
    for vertices, kind in zip(layout.polygons, layout.kinds, strict=True):
        colour = KIND_COLORS[kind]
        points = np.asarray(vertices, dtype=np.float64)
        if len(points) == 2:  # a thin wall, seen from both sides
            line = Line2D(*points.T, color=colour, linewidth=3.0, solid_capstyle="butt", zorder=0.5)
            artists.append(ax.add_line(line))
        else:
            patch = Polygon(points, closed=True, facecolor=colour, edgecolor="black",
                            linewidth=0.5, zorder=0.5)  # fmt: skip
            artists.append(ax.add_patch(patch))
    if regions:
        for region in (*layout.robot_start, *layout.robot_goal):
            artists.append(ax.add_patch(_region_patch(region, _ROBOT_COLOR, 0.12)))
        for type_name, routes in layout.routes.items():
            colour = TYPE_COLORS[WORKER_TYPE_NAMES.index(type_name)]
            for route in routes:
                for region in (*route.spawn, *route.goal):
                    artists.append(ax.add_patch(_region_patch(region, colour, 0.05)))
                if route.waypoints:
                    x, y = np.asarray(route.waypoints).T
                    artists += ax.plot(x, y, marker="x", markersize=5, linestyle="none",
                                       color=colour, zorder=0.3)  # fmt: skip
        for vehicle in getattr(layout, "equipment", ()):  # each vehicle's closed loop
            x, y = np.asarray((*vehicle.route, vehicle.route[0])).T
            artists += ax.plot(x, y, color=EQUIPMENT_COLOR, alpha=0.4, linewidth=1.0,
                               linestyle="--", zorder=0.3)  # fmt: skip
    if legend:
        kinds = dict.fromkeys(layout.kinds)
        handles = [_kind_handle(kind) for kind in kinds]
        if handles:
            ax.legend(handles=handles, loc="upper right", fontsize=6, framealpha=0.8)
    return artists


def _kind_handle(kind: str):
    from matplotlib.patches import Patch

    return Patch(facecolor=KIND_COLORS[kind], edgecolor="black", linewidth=0.5,
                 label=kind.replace("_", " "))  # fmt: skip


def _draw_equipment(ax, frame: Snapshot) -> None:
    """Each active vehicle: a disc inside its zone ring, an arrow along its velocity."""
    from matplotlib.colors import to_rgba
    from matplotlib.patches import Circle

    for q in np.flatnonzero(frame.equipment_active):
        centre = tuple(frame.equipment_position[q])
        radius = float(frame.equipment_radius[q])
        violated = bool(frame.equipment_violated[q])
        ax.add_patch(
            Circle(
                centre,
                radius + float(frame.equipment_zone[q]),
                facecolor=to_rgba(EQUIPMENT_COLOR, 0.10),
                edgecolor=_VIOLATION_COLOR if violated else EQUIPMENT_COLOR,
                linewidth=2.5 if violated else 0.8,
                linestyle="-" if violated else "-.",
            )
        )
        ax.add_patch(Circle(centre, radius, facecolor=EQUIPMENT_COLOR, edgecolor="black",
                            linewidth=0.8))  # fmt: skip
        vx, vy = frame.equipment_velocity[q]
        speed = float(np.hypot(vx, vy))
        if speed > 0:
            dx, dy = vx / speed * radius, vy / speed * radius
            ax.annotate("", xy=(centre[0] + dx, centre[1] + dy), xytext=centre,
                        arrowprops=dict(arrowstyle="->", color="white", lw=1.2))  # fmt: skip


def _square(layout: Layout | None, extent: float) -> tuple[float, float, float, float]:
    """A frame's ``(x0, y0, x1, y1)``: the open world's ``extent`` square, or the square
    around ``layout``'s :func:`layout_limits` (every frame of a layout has one scale)."""
    if layout is None:
        return -extent, -extent, extent, extent
    x0, y0, x1, y1 = layout_limits(layout)
    cx, cy, half = (x0 + x1) / 2, (y0 + y1) / 2, max(x1 - x0, y1 - y0) / 2
    return cx - half, cy - half, cx + half, cy + half


def draw_frame(
    ax,
    frame: Snapshot,
    path: np.ndarray | None = None,
    *,
    limits: tuple[float, float, float, float] | None = None,
    regions: bool = False,
) -> None:
    """Draw a :class:`Snapshot` on matplotlib axes ``ax`` (cleared first).

    The layout's obstacles (:func:`draw_layout`) and its moving equipment, then each active
    worker (a disc coloured by type inside its dashed work-zone ring; red when the robot
    is inside), the robot's path, goal (a red star) and the robot (gold); a legend and a
    title with the time and the last step's event.

    Args:
        ax: matplotlib axes.
        frame: what to draw.
        path: ``[T, 2]`` the robot's positions so far, or None.
        limits: ``(x0, y0, x1, y1)`` in metres; default the square around the frame's
            layout, or a 5 m half-width square in the open world.
        regions: also draw the layout's spawn and goal regions and waypoints, faintly.
    """
    from matplotlib.colors import to_rgba
    from matplotlib.lines import Line2D
    from matplotlib.patches import Circle

    x0, y0, x1, y1 = _square(frame.layout, 5.0) if limits is None else limits
    ax.clear()
    ax.set_xlim(x0, x1)
    ax.set_ylim(y0, y1)
    ax.set_aspect("equal")
    ax.tick_params(labelsize=7)
    if frame.layout is not None:
        draw_layout(ax, frame.layout, regions=regions)
    _draw_equipment(ax, frame)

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
        Line2D([], [], marker="o", linestyle="none", color=TYPE_COLORS[t], label=_TYPE_LABELS[t])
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
    if frame.equipment_active.any():
        handles.append(Line2D([], [], marker="o", linestyle="none", color=EQUIPMENT_COLOR,
                              markeredgecolor="black", label="equipment"))  # fmt: skip
    if frame.layout is not None:
        handles += [_kind_handle(kind) for kind in dict.fromkeys(frame.layout.kinds)]
    ax.legend(handles=handles, loc="upper right", fontsize=6, framealpha=0.8)
    ax.set_title(f"t = {frame.time:5.2f} s   {Event(frame.event).name.lower()}", fontsize=9)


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

    The axes show the square around the scenario (the open world) or around the frame's
    layout (:func:`layout_limits`).

    Args:
        config: the world's configuration (fixes the open world's extent).
        mode: ``"rgb_array"`` (off-screen, :meth:`draw` returns an ``[H, W, 3]`` uint8
            array) or ``"human"`` (a pyplot window, :meth:`draw` returns None).
        size_px: the square image's side in pixels.
        regions: also draw a site's spawn and goal regions and waypoints, faintly.
    """

    def __init__(
        self,
        config: CrowdConfig,
        mode: str = "rgb_array",
        size_px: int = 480,
        *,
        regions: bool = False,
    ):
        if mode not in ("rgb_array", "human"):
            raise ValueError(f"render_mode: unknown {mode!r}; choose 'rgb_array' or 'human'")
        self.config = config
        self.mode = mode
        self.size_px = size_px
        self.regions = regions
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
        """Draw one frame (see :func:`draw_frame`).

        Args:
            frame: what to draw.
            path: ``[T, 2]`` the robot's positions so far (its trajectory), or None.

        Returns:
            ``[H, W, 3]`` uint8 in ``rgb_array`` mode, None in ``human`` mode.
        """
        self._ensure_figure()
        limits = _square(frame.layout, self.extent)
        draw_frame(self._axes, frame, path, limits=limits, regions=self.regions)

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
