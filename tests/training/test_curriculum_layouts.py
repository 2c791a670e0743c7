"""Curriculum stages that change the layout: the ``layout`` key, its checks on load, the
shipped ``curricula/sites.toml``, the stage configs the env resets from, and the layout
each env's episode records."""

from __future__ import annotations

import pytest
import torch
from site_helpers import in_regions

from casn_marl.curriculum import DensityCurriculum
from casn_marl.layouts import load_layout
from casn_marl.metrics import STEP_INFO_KEYS
from casn_marl.shipped import DATA_DIR
from casn_marl.torchrl import CASNEnv

SITES = DATA_DIR / "curricula" / "sites.toml"

#: A test of the world's per-env obstacles (helper A's change to casn_marl/world): it runs
#: once the world reports obstacle collisions, i.e. after that change is merged.
needs_per_env_obstacles = pytest.mark.skipif(
    "collision_obstacle" not in STEP_INFO_KEYS,
    reason="needs the world's per-env obstacles (collision_obstacle); runs once merged",
)


def _two_stages(first: str, second: str, replay: float = 0.0, n_humans: int = 0):
    return DensityCurriculum.from_dict(
        {
            "defaults": {"max_frames": 1, "replay": replay},
            "stage": [
                {"name": first, "layout": first, "n_humans": n_humans},
                {"name": second, "layout": second, "n_humans": n_humans},
            ],
        },
        max_humans=10,
    )


# -- the shipped file -------------------------------------------------------------------------
def test_sites_curriculum_goes_from_the_open_circle_to_the_site():
    cur = DensityCurriculum.from_file("curricula/sites.toml", max_humans=10)
    assert cur.layouts() == ("open", "corridor", "corridor", "room", "room", "site", "site")
    assert [s.counts for s in cur.stages] == [(5,), (5,), (10,), (5,), (10,), (5,), (10,)]
    assert all(s.replay == 0.3 for s in cur.stages[:-1])
    assert all(s.config_overrides == {"layout": s.layout} for s in cur.stages)
    assert all(s.promote and s.max_frames for s in cur.stages[:-1])  # every stage ends
    # An earlier stage replays every stage before it, with its layout.
    cur.set_stage(5)
    _, source, replay = cur.draw(torch.arange(4000))
    assert replay.double().mean() == pytest.approx(0.3, abs=0.03)
    assert set(source[replay].tolist()) == set(range(5))
    # The last one plays corridor, room and site at 10 workers, a third each.
    cur.set_stage(6)
    counts, source, replay = cur.draw(torch.arange(6000))
    assert (counts == 10).all() and set(source[replay].tolist()) == {2, 4}
    layouts = [cur.layouts()[i] for i in source.tolist()]
    for layout in ("corridor", "room", "site"):
        assert layouts.count(layout) / 6000 == pytest.approx(1 / 3, abs=0.03)


# -- validation ---------------------------------------------------------------------------------
def test_a_stage_layout_is_checked_on_load_naming_the_file_and_the_stage(tmp_path):
    path = tmp_path / "c.toml"
    path.write_text("[[stage]]\nname = 'hall'\nn_humans = 5\nlayout = 'atrium'\n")
    where = str(path).replace(".", r"\.") + r": stage 0 \('hall'\): layout: "
    with pytest.raises(ValueError, match=where + r"layout: 'atrium' is neither a shipped"):
        DensityCurriculum.from_file(path)
    path.write_text("[[stage]]\nname = 'hall'\nn_humans = 5\nlayout = 3\n")
    with pytest.raises(ValueError, match=where + "expected a layout name"):
        DensityCurriculum.from_file(path)
    # A broken layout file: its own error, the layout file and field, after the stage.
    bad = tmp_path / "broken.toml"
    bad.write_text("[[obstacle]]\nvertices = [[0.0, 0.0]]\n")
    path.write_text("[[stage]]\nname = 'hall'\nn_humans = 5\nlayout = 'broken.toml'\n")
    with pytest.raises(ValueError, match=where + r".*broken\.toml: obstacle\[0\]\.vertices"):
        DensityCurriculum.from_file(path)


def test_a_stage_layout_file_is_found_beside_the_curriculum(tmp_path, monkeypatch):
    folder = tmp_path / "mine"
    folder.mkdir()
    corridor = open(load_layout("corridor").source).read()
    (folder / "hall.toml").write_text(corridor.replace('"corridor"', '"hall"'))
    (folder / "c.toml").write_text(
        "[defaults]\nlayout = 'hall.toml'\n[[stage]]\nn_humans = 5\n"
    )  # a default for every stage
    monkeypatch.chdir(tmp_path)  # elsewhere: the file is read beside the curriculum
    cur = DensityCurriculum.from_file("mine/c.toml")
    assert load_layout(cur.current.layout).name == "hall"
    monkeypatch.chdir(folder.parent.parent)
    assert load_layout(cur.current.layout).name == "hall"  # usable from any directory
    # A shipped layout by path, as trainer files write them.
    shipped = DensityCurriculum.from_dict(
        {"stage": [{"n_humans": 5, "layout": "layouts/room.toml"}]}
    )
    assert load_layout(shipped.current.layout).name == "room"


# -- in the env ---------------------------------------------------------------------------------
def test_stage_configs_carry_the_stage_layouts():
    env = CASNEnv(2, seed=0, curriculum=SITES, layout="site")
    assert env.config.layout == "site"
    assert [c.layout for c in env._stage_configs] == list(env.curriculum.layouts())
    # A stage without a layout keeps the env's.
    cur = DensityCurriculum.from_dict(
        {"stage": [{"n_humans": 3, "max_frames": 1}, {"n_humans": 3, "layout": "room"}]}
    )
    env = CASNEnv(2, seed=0, curriculum=cur, layout="corridor")
    assert [c.layout for c in env._stage_configs] == ["corridor", "room"]
    assert cur.layouts("corridor") == ("corridor", "room")


def test_each_env_records_its_episodes_layout_and_a_promotion_waits_for_the_reset():
    cur = _two_stages("open", "corridor", replay=0.5, n_humans=3)
    env = CASNEnv(16, max_humans=10, seed=0, curriculum=cur)
    assert env.episode_layouts == ["open"] * 16  # no episode yet
    env.reset()
    assert env.episode_layouts == ["open"] * 16
    corridor = load_layout("corridor")
    start = env.world.robot_position.clone()
    env.set_curriculum_stage(1)  # running episodes keep their layout
    assert env.episode_layouts == ["open"] * 16
    assert torch.equal(env.world.robot_position, start)
    td = env.reset()
    layouts = env.episode_layouts
    replay = td["curriculum", "replay"]
    assert 0 < int(replay.sum()) < 16  # seed 0 draws both
    assert layouts == ["open" if r else "corridor" for r in replay.tolist()]
    # The robot starts in its own env's layout: in the corridor's start region, or at the
    # open circle's (0, -4).
    for b, layout in enumerate(layouts):
        point = env.world.robot_position[b].tolist()
        if layout == "corridor":
            assert in_regions(corridor.robot_start, point), (b, point)
        else:
            assert point == [0.0, -4.0]
    # A checkpoint keeps the record; one from before it had none loads as "the env's".
    state = env.state_dict()
    other = CASNEnv(16, max_humans=10, seed=1, curriculum=_two_stages("open", "corridor"))
    other.load_state_dict(state)
    assert other.episode_layouts == layouts
    del state["source"]
    fresh = CASNEnv(16, max_humans=10, seed=1, curriculum=_two_stages("open", "corridor"))
    fresh.load_state_dict(state)
    assert fresh.episode_layouts == ["open"] * 16


def test_given_crowds_play_in_the_envs_own_layout_under_a_curriculum():
    env = CASNEnv(2, max_humans=10, seed=0, curriculum=_two_stages("open", "room"))
    env.set_curriculum_stage(1)
    crowd = {"robot": {"position": [0.0, -4.0], "goal": [0.0, 4.0]}, "workers": []}
    env.reset_with_crowds([crowd, crowd])
    assert env.episode_layouts == ["open", "open"]


@needs_per_env_obstacles
def test_a_robot_walking_east_hits_the_corridor_wall_only_in_corridor_envs():
    """The world's obstacles follow each env's stage layout: the same straight walk ends
    in an obstacle collision in the corridor envs and in none in the open ones."""
    cur = _two_stages("open", "corridor", replay=0.5)
    env = CASNEnv(16, max_humans=10, seed=0, curriculum=cur, robot_action="continuous")
    env.set_curriculum_stage(1)
    td = env.reset()
    layouts = env.episode_layouts
    assert "open" in layouts and "corridor" in layouts
    hit = torch.zeros(16, dtype=torch.bool)
    east = torch.tensor([1.0, 0.0]).expand(16, 1, 2).clone()
    for _ in range(8):  # 2 s at 1 m/s: the walls stand 1.25 m from the robot's start
        td["robot", "action"] = east
        td = env.step(td)["next"]
        hit |= td["robot", "info", "collision_obstacle"].reshape(16)
    corridor = torch.tensor([x == "corridor" for x in layouts])
    assert torch.equal(hit, corridor)
