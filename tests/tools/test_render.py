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
