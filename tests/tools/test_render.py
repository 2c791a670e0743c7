"""Rendering: rgb_array frames, the human window headless, and save_video."""

from __future__ import annotations

import importlib.util

import numpy as np
import pytest
import torch
from pettingzoo.test import render_test

import casn_marl
from casn_marl.pettingzoo_env import ROBOT
from casn_marl.render import save_video

WHITE = 255


def _red_pixels(frame: np.ndarray) -> int:
    r, g, b = (frame[..., c].astype(int) for c in range(3))
    return int(((r > 200) & (g < 60) & (b < 60)).sum())


def test_rgb_array_frame():
    env = casn_marl.parallel_env(render_mode="rgb_array")
    env.reset(seed=0)
    env.step({ROBOT: 3})
    frame = env.render()
    assert isinstance(frame, np.ndarray) and frame.dtype == np.uint8
    assert frame.ndim == 3 and frame.shape[2] == 3
    assert (frame != WHITE).any(axis=2).mean() > 0.01  # something was drawn
    assert env.robot_path().shape == (2, 2)
    again = env.render()
    assert again.shape == frame.shape  # one reused figure, one size
    env.close()


def test_violation_is_highlighted():
    env = casn_marl.parallel_env(render_mode="rgb_array", human_policy="static", n_humans=1)
    env.reset(seed=0)
    w = env.world
    w.position[0, 0] = torch.tensor([3.0, 3.0])
    calm = env.render()
    w.position[0, 0] = w.robot_position[0] + torch.tensor([0.7, 0.0])  # inside every zone
    env.step({ROBOT: 0})
    assert env._history[-1].violated[0]
    alarmed = env.render()
    # The goal star and the legend are red in both; the violated zone adds a red ring.
    assert _red_pixels(alarmed) > _red_pixels(calm) + 50


def test_pettingzoo_render_test():
    def env_fn(render_mode=None):
        aec = casn_marl.env(render_mode="rgb_array")
        aec.metadata = {**aec.metadata, "render_modes": ["rgb_array"]}  # no windows in tests
        return aec

    render_test(env_fn)


def test_render_without_mode_or_reset():
    env = casn_marl.parallel_env()
    env.reset(seed=0)
    with pytest.warns(UserWarning, match="render_mode"):
        assert env.render() is None
    with pytest.raises(RuntimeError, match="reset"):
        casn_marl.parallel_env(render_mode="rgb_array").render()


def test_human_mode_headless():
    import matplotlib.pyplot as plt

    backend = plt.get_backend()
    plt.switch_backend("agg")
    try:
        env = casn_marl.parallel_env(render_mode="human", n_humans=2)
        env.reset(seed=0)
        env.step({ROBOT: 1})
        assert env.render() is None
        env.close()
    finally:
        plt.switch_backend(backend)


def test_save_video_gif(tmp_path):
    import imageio.v3 as iio

    env = casn_marl.parallel_env(render_mode="rgb_array", n_humans=3)
    env.reset(seed=1)
    for _ in range(3):
        env.step({ROBOT: 7})
    path = save_video(env, tmp_path / "episode.gif", fps=4)
    frames = iio.imread(path, index=None)
    assert frames.shape[0] == 4 and frames.shape[-1] in (3, 4)  # reset + 3 steps

    frame = env.render()
    path = save_video([frame, 255 - frame], tmp_path / "frames.gif")  # Pillow merges repeats
    assert iio.imread(path, index=None).shape[0] == 2


def test_save_video_errors(tmp_path):
    frame = np.zeros((8, 8, 3), dtype=np.uint8)
    with pytest.raises(ValueError, match=".avi"):
        save_video([frame], tmp_path / "x.avi")
    with pytest.raises(ValueError, match="frames"):
        save_video([], tmp_path / "x.gif")
    if importlib.util.find_spec("imageio_ffmpeg") is None:
        with pytest.raises(RuntimeError, match="imageio-ffmpeg"):
            save_video([frame], tmp_path / "x.mp4")


def test_render_episode_writes_an_mp4_of_a_whole_episode(tmp_path):
    pytest.importorskip("imageio_ffmpeg")
    import imageio.v3 as iio

    from casn_marl.render import render_episode

    path = render_episode("orca", seed=1000, n_humans=5, out=tmp_path / "ep.mp4", size_px=160)
    frames = iio.imread(path, index=None, plugin="FFMPEG")
    assert frames.ndim == 4 and frames.shape[0] > 5 and frames.shape[-1] == 3
    assert frames.std() > 0  # not a blank video


def test_casn_render_mp4_without_imageio_ffmpeg_is_a_user_error(tmp_path, monkeypatch, capsys):
    from casn_marl.cli import main

    real = importlib.util.find_spec
    monkeypatch.setattr(  # as if imageio-ffmpeg were not installed
        importlib.util,
        "find_spec",
        lambda name, *a: None if name == "imageio_ffmpeg" else real(name, *a),
    )
    assert main(["render", "--policy", "orca", "--out", str(tmp_path / "ep.mp4")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("casn: error: --out: writing .mp4 needs the imageio-ffmpeg package")
    assert not (tmp_path / "ep.mp4").exists()


# -- sites: obstacles, regions, equipment ------------------------------------------------


def _colour_pixels(frame: np.ndarray, colour: str, tol: int = 12) -> int:
    from matplotlib.colors import to_rgb

    target = np.array([round(255 * c) for c in to_rgb(colour)])
    return int((np.abs(frame.astype(int) - target).max(-1) <= tol).sum())


def _site_frame(layout: str, **kwargs) -> np.ndarray:
    env = casn_marl.parallel_env(render_mode="rgb_array", layout=layout, n_humans=4, **kwargs)
    env.reset(seed=3)
    env.step({ROBOT: 3})
    return env.render()


def test_site_frame_draws_each_obstacle_kind():
    from casn_marl.render import KIND_COLORS

    site, open_world = _site_frame("site"), _site_frame("open")
    assert site.shape == open_world.shape
    for kind in ("work_face", "stack", "column"):  # site.toml's kinds, none in the open world
        # (grey text and edges have a few pixels of a kind's colour in any frame)
        assert (
            _colour_pixels(site, KIND_COLORS[kind])
            > _colour_pixels(open_world, KIND_COLORS[kind]) + 100
        ), kind
    corridor = _site_frame("corridor")
    walls = _colour_pixels(corridor, KIND_COLORS["wall"])
    assert walls > _colour_pixels(open_world, KIND_COLORS["wall"]) + 1000  # two 11 m walls


def test_draw_layout_adds_an_artist_per_obstacle_and_region():
    from matplotlib.figure import Figure
    from matplotlib.lines import Line2D
    from matplotlib.patches import Polygon

    from casn_marl.layouts import layout_from_dict, load_layout
    from casn_marl.render import draw_layout, layout_limits

    site = load_layout("site")
    ax = Figure().add_subplot()
    bare = draw_layout(ax, site, regions=False)
    assert len(bare) == len(site.polygons) == 9
    assert all(isinstance(a, Polygon) for a in bare)
    n_regions = 2 + sum(len(r.spawn) + len(r.goal) for rs in site.routes.values() for r in rs)
    n_waypoints = sum(1 for rs in site.routes.values() for r in rs if r.waypoints)
    n_loops = len(getattr(site, "equipment", ()))  # each vehicle's loop, where it has any
    drawn = draw_layout(Figure().add_subplot(), "site")
    assert len(drawn) == 9 + n_regions + n_waypoints + n_loops
    assert layout_limits("site") == site.bounds

    thin = layout_from_dict(
        {
            "obstacle": [
                {"kind": "wall", "vertices": [[0, 0], [2, 0]]},
                {"kind": "block", "vertices": [[0, 1], [1, 1], [1, 2]]},
            ]
        }  # fmt: skip
    )
    wall, block = draw_layout(Figure().add_subplot(), thin)
    assert isinstance(wall, Line2D) and isinstance(block, Polygon)
    x0, y0, x1, y1 = layout_limits(thin, margin=0.5)  # no bounds: the polygons' box
    assert (x0, y0, x1, y1) == (-0.5, -0.5, 2.5, 2.5)


def test_renderer_regions_option_shades_the_spawn_regions():
    from casn_marl.render import Renderer, snapshot

    env = casn_marl.parallel_env(layout="site", n_humans=2)
    env.reset(seed=0)
    frame = snapshot(env.world)
    assert frame.layout is not None and frame.layout.name == "site"
    plain = Renderer(env.config).draw(frame)
    shaded = Renderer(env.config, regions=True).draw(frame)
    assert (np.abs(plain.astype(int) - shaded).max(-1) > 0).mean() > 0.05
    open_frame = snapshot(casn_marl.parallel_env(n_humans=2).world, layout="open")
    assert open_frame.layout is None


def _with_equipment(world, x: float, y: float) -> None:
    """Give env 0 of ``world`` one vehicle at ``(x, y)`` (as the world's equipment state)."""
    world.equipment_position = torch.tensor([[[x, y]]])
    world.equipment_velocity = torch.tensor([[[0.5, 0.0]]])
    world.equipment_radius = torch.tensor([[0.5]])
    world.equipment_active = torch.tensor([[True]])


def test_equipment_is_drawn_with_its_zone_and_violation():
    from casn_marl.render import EQUIPMENT_COLOR, Renderer, snapshot

    env = casn_marl.parallel_env(n_humans=1, human_policy="static")
    env.reset(seed=0)
    w = env.world
    w.position[0, 0] = torch.tensor([3.5, 3.5])
    renderer = Renderer(env.config)
    none = renderer.draw(snapshot(w))
    assert snapshot(w).equipment_position.shape == (0, 2)
    _with_equipment(w, -2.0, 2.0)
    far = snapshot(w)
    assert far.equipment_zone.tolist() == [1.0] and not far.equipment_violated.any()
    far_px = renderer.draw(far)
    assert _colour_pixels(far_px, EQUIPMENT_COLOR) > 200
    assert _colour_pixels(none, EQUIPMENT_COLOR) == 0
    robot = w.robot_position[0]
    _with_equipment(w, float(robot[0]) + 1.2, float(robot[1]))  # gap 0.4 m < the 1 m zone
    near = snapshot(w)
    assert near.equipment_violated.all()
    assert _red_pixels(renderer.draw(near)) > _red_pixels(far_px) + 50


def test_episode_record_keeps_each_steps_equipment(tmp_path):
    import imageio.v3 as iio

    env = casn_marl.parallel_env(render_mode="rgb_array", layout="corridor", n_humans=2)
    env.reset(seed=0)
    for k in range(3):
        _with_equipment(env.world, 0.0, 2.0 - k)  # the world moves it; here by hand
        env.step({ROBOT: 3})
    frames = env._history
    assert [f.equipment_position.shape for f in frames] == [(0, 2)] + [(1, 2)] * 3
    assert [float(f.equipment_position[0, 1]) for f in frames[1:]] == [2.0, 1.0, 0.0]
    assert all(f.layout.name == "corridor" for f in frames)
    path = save_video(env, tmp_path / "corridor.gif")
    assert iio.imread(path, index=None).shape[0] == 4


@pytest.mark.slow
def test_render_episode_on_a_layout(tmp_path):
    import imageio.v3 as iio

    from casn_marl.render import KIND_COLORS, render_episode

    walls = {}
    for layout in ("open", "corridor"):
        path = render_episode("orca", seed=1000, n_humans=2, layout=layout,
                              out=tmp_path / f"{layout}.gif", size_px=160)  # fmt: skip
        frames = iio.imread(path, index=None)
        assert frames.shape[0] > 5
        walls[layout] = _colour_pixels(frames[0][..., :3], KIND_COLORS["wall"], tol=20)
    assert walls["corridor"] > walls["open"] + 200  # the corridor's walls, in 160 px frames


def test_layout_spec_follows_each_envs_layout():
    from types import SimpleNamespace

    from casn_marl.render import layout_spec

    config = SimpleNamespace(layout="open")
    assert layout_spec(SimpleNamespace(config=config)) == "open"
    table = SimpleNamespace(names=["open", "corridor"], index=torch.tensor([0, 1, 1]))
    world = SimpleNamespace(config=config, obstacles=table)  # a world whose resets differ
    assert [layout_spec(world, env) for env in range(3)] == ["open", "corridor", "corridor"]
    world.env_layout = lambda env: "room"  # a world that names each env's layout wins
    assert layout_spec(world, 0) == "room"
    assert layout_spec(casn_marl.parallel_env(layout="site").world) == "site"
