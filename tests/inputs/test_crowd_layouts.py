"""Given crowds and their layout: crowd files that name it, crowds checked against the
world's obstacles, and a crowd's own ``layout`` checked against the world's, in every
path that takes crowds (files, ``reset(options={"crowd": ...})``, ``reset_with_crowds``)."""

from __future__ import annotations

import json

import pytest
import torch

import casn_marl
from casn_marl.config import CrowdConfig
from casn_marl.evaluation import load_crowd_file, load_crowds
from casn_marl.layouts import load_layout
from casn_marl.scenarios import given_crowds
from casn_marl.torchrl import CASNEnv

ROBOT = {"position": [0.0, -4.0], "goal": [0.0, 4.0]}
#: A corridor crowd: two workers walking its length.
CROWD = {
    "robot": ROBOT,
    "workers": [
        {"position": [0.4, 3.0], "goal": [0.4, -3.0]},
        {"position": [-0.4, -2.0], "goal": [-0.4, 2.5], "type": "normal"},
    ],
}


def _with(**changes) -> dict:
    """``CROWD`` with ``robot.<k>`` / ``workers[i].<k>`` / top-level fields changed."""
    crowd = json.loads(json.dumps(CROWD))
    for key, value in changes.items():
        if key.startswith("robot_"):
            crowd["robot"][key[6:]] = value
        elif key.startswith("w1_"):
            crowd["workers"][1][key[3:]] = value
        else:
            crowd[key] = value
    return crowd


def _given(layout: str, crowds):
    cfg = CrowdConfig(n_humans=0, max_humans=4, layout=layout)
    return given_crowds(cfg, crowds, torch.arange(len(crowds)))


# -- against the obstacles ----------------------------------------------------------------------
def test_crowds_clear_of_the_obstacles_play_as_given():
    crowd, robot = _given("corridor", [CROWD, CROWD])
    assert robot.position.tolist() == [[0.0, -4.0]] * 2
    expected = torch.tensor([[0.4, 3.0], [-0.4, -2.0]])
    assert torch.equal(crowd.position[0, :2], expected)


@pytest.mark.parametrize(
    "changes, message",
    [
        (
            {"robot_position": [1.4, -4.0]},
            r"crowds\[1\]\.robot\.position: \[1\.4, -4\.0\] lies inside",
        ),
        (
            {"robot_position": [1.0, -4.0]},
            r"crowds\[1\]\.robot\.position: \[1\.0, -4\.0\] is 0\.250 m from an obstacle of "
            r"layout 'corridor', closer than its radius 0\.3 m",
        ),
        ({"w1_position": [-1.4, 0.4]}, r"crowds\[1\]\.workers\[1\]\.position: .* lies inside"),
        ({"w1_goal": [1.5, 2.8]}, r"crowds\[1\]\.workers\[1\]\.goal: \[1\.5, 2\.8\] lies inside"),
        ({"robot_goal": [-1.4, 4.0]}, r"crowds\[1\]\.robot\.goal: .* lies inside"),
    ],
)
def test_a_start_or_goal_in_an_obstacle_is_refused_naming_crowd_and_field(changes, message):
    with pytest.raises(ValueError, match=message):
        _given("corridor", [CROWD, _with(**changes)])
    _given("open", [CROWD, _with(**changes)])  # no obstacles: the same crowd plays


def test_a_goal_near_a_wall_is_fine_a_start_must_keep_its_disc_clear():
    """A goal only has to be outside the obstacles (the robot succeeds within its radius
    of it); a start's whole disc must be."""
    _given("corridor", [_with(robot_goal=[1.1, 4.0])])
    with pytest.raises(ValueError, match=r"robot\.position"):
        _given("corridor", [_with(robot_position=[1.1, -4.0])])
    # A larger worker radius makes the same start too close.
    _given("corridor", [_with(w1_position=[-0.8, -2.8])])
    with pytest.raises(ValueError, match=r"workers\[1\]\.position: .*closer than its radius 0\.5"):
        _given("corridor", [_with(w1_position=[-0.8, -2.8], w1_radius=0.5)])


# -- a crowd's own layout --------------------------------------------------------------------------
def test_a_crowds_layout_must_name_the_worlds():
    _given("corridor", [_with(layout="corridor"), _with(layout="layouts/corridor.toml")])
    with pytest.raises(
        ValueError,
        match=r"crowds\[1\]\.layout: the crowd is for layout 'room', the world's is 'corridor'",
    ):
        _given("corridor", [CROWD, _with(layout="room")])
    with pytest.raises(ValueError, match=r"crowds\[0\]\.layout: .*'atrium' is neither"):
        _given("corridor", [_with(layout="atrium")])
    with pytest.raises(ValueError, match=r"crowds\[0\]\.layout: expected a layout name"):
        _given("open", [_with(layout=7)])
    with pytest.raises(ValueError, match=r"crowds\[0\]: unknown field\(s\) \['site'\]"):
        _given("open", [_with(site="x")])


# -- crowd files ------------------------------------------------------------------------------------
def _file(tmp_path, data, name="crowds.json"):
    path = tmp_path / name
    path.write_text(json.dumps(data))
    return path


def test_crowd_files_carry_their_layout(tmp_path):
    plain = _file(tmp_path, [CROWD], "plain.json")
    assert load_crowd_file(plain) == ([CROWD], "open")
    assert load_crowds(plain) == [CROWD]
    site = _file(tmp_path, {"layout": "corridor", "crowds": [CROWD, CROWD]})
    assert load_crowd_file(site) == ([CROWD, CROWD], "corridor")
    assert load_crowds(site) == [CROWD, CROWD]
    # A layout file's relative path is read beside the crowd file.
    folder = tmp_path / "cases"
    folder.mkdir()
    (folder / "hall.toml").write_text(open(load_layout("corridor").source).read())
    beside = _file(folder, {"layout": "hall.toml", "crowds": [CROWD]})
    crowds, layout = load_crowd_file(beside)
    assert layout == str((folder / "hall.toml").resolve()) and crowds == [CROWD]


@pytest.mark.parametrize(
    "data, message",
    [
        (
            {"crowds": [CROWD], "sites": 1},
            r"expected a non-empty JSON list of crowds, or an object of 'layout'",
        ),
        (
            {"layout": "corridor"},
            r"expected a non-empty JSON list of crowds, or an object of 'layout'",
        ),
        ({"layout": "atrium", "crowds": [CROWD]}, r"layout: 'atrium' is neither"),
        ({"layout": 3, "crowds": [CROWD]}, r"layout: expected a layout name"),
        ({"layout": "corridor", "crowds": []}, r"expected a non-empty JSON list"),
        (
            {"layout": "corridor", "crowds": [_with(robot_position=[1.4, -4.0])]},
            r"crowds\[0\]\.robot\.position: \[1\.4, -4\.0\] lies inside an obstacle",
        ),
        (
            {"layout": "corridor", "crowds": [_with(layout="room")]},
            r"crowds\[0\]\.layout: the crowd is for layout 'room'",
        ),
    ],
)
def test_a_bad_crowd_file_is_refused_naming_the_file(tmp_path, data, message):
    path = _file(tmp_path, data)
    with pytest.raises(ValueError, match=str(path).replace(".", r"\.") + ": " + message):
        load_crowd_file(path)


# -- the views ---------------------------------------------------------------------------------------
def test_parallel_env_checks_a_given_crowd_against_its_layout():
    env = casn_marl.parallel_env(n_humans=2, layout="corridor")
    env.reset(seed=1, options={"crowd": CROWD})
    assert env.world.robot_position[0].tolist() == [0.0, -4.0]
    before = env.world.state_dict()
    for bad in (_with(w1_position=[1.4, -0.4]), _with(layout="open")):
        with pytest.raises(ValueError, match=r"crowds\[0\]\.(workers\[1\]\.position|layout)"):
            env.reset(seed=2, options={"crowd": bad})
    after = env.world.state_dict()
    assert all(torch.equal(before[k], after[k]) for k in before)  # nothing changed
    assert env.episode_seed == 1


def test_casn_env_checks_given_crowds_against_its_layout():
    env = CASNEnv(2, n_humans=2, max_humans=4, seed=0, layout="corridor")
    env.reset_with_crowds([CROWD, _with(layout="corridor")])
    assert torch.equal(env.world.position[1, :2], torch.tensor([[0.4, 3.0], [-0.4, -2.0]]))
    with pytest.raises(ValueError, match=r"crowds\[1\]\.robot\.position: .* lies inside"):
        env.reset_with_crowds([CROWD, _with(robot_position=[-1.4, -4.6])])
    open_env = CASNEnv(1, n_humans=2, max_humans=4, seed=0)
    with pytest.raises(
        ValueError, match=r"crowds\[0\]\.layout: the crowd is for layout 'corridor'"
    ):
        open_env.reset_with_crowds([_with(layout="corridor")])
