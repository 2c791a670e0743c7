"""Moving equipment: the layout tables, the motion on the loops, the robot's rules and
metrics, the workers' ORCA against RVO2, and the open world without any."""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import pytest
import torch
from site_helpers import whole_episodes

from casn_marl import CrowdConfig, CrowdWorld
from casn_marl.humans import ORCAPolicy, make_human_policy
from casn_marl.layouts import layout_from_dict, load_layout
from casn_marl.metrics import summarize
from casn_marl.world import transition
from casn_marl.world.bank import banks_trajectories
from casn_marl.world.equipment import equipment_slots

SQUARE = [[-2.0, -2.0], [2.0, -2.0], [2.0, 2.0], [-2.0, 2.0]]  # a 16 m loop


def _layout(**vehicle):
    table = {"kind": "forklift", "radius": 0.5, "speed": 1.0, "route": SQUARE, **vehicle}
    return {"bounds": [-5.0, -5.0, 5.0, 5.0], "equipment": [table]}


def _site_file(tmp_path, *vehicles, extra="") -> str:
    """A layout file: a column at the origin, the robot's regions, ``vehicles``."""
    text = (
        "bounds = [-6.0, -6.0, 6.0, 6.0]\n"
        "[[obstacle]]\nvertices = [[-0.2, -0.2], [0.2, -0.2], [0.2, 0.2], [-0.2, 0.2]]\n"
        "[robot]\nstart = { rect = [-0.3, -4.6, 0.3, -4.0] }\n"
        "goal = { rect = [-0.3, 4.0, 0.3, 4.6] }\n"
        "[[workers.normal]]\nspawn = { rect = [-3.0, -5.0, 3.0, -3.5] }\n"
        "goal = { rect = [-3.0, 3.5, 3.0, 5.0] }\n" + extra
    )
    for v in vehicles:
        text += "[[equipment]]\n" + "".join(f"{k} = {_toml(x)}\n" for k, x in v.items())
    path = tmp_path / "eq.toml"
    path.write_text(text)
    return str(path)


def _toml(x):
    if isinstance(x, bool):
        return "true" if x else "false"
    if isinstance(x, str):
        return f'"{x}"'
    return str(x).replace("(", "[").replace(")", "]")


# -- the layout tables -----------------------------------------------------------------


def test_site_ships_two_vehicles_clear_of_its_obstacles():
    site = load_layout("site")
    assert [e.kind for e in site.equipment] == ["forklift", "excavator"]
    assert equipment_slots(CrowdConfig(layout="site")) == (2, 4)
    assert equipment_slots(CrowdConfig()) == (0, 0)
    for name in ("corridor", "room", "open"):
        assert load_layout(name).equipment == ()


@pytest.mark.parametrize(
    "change, field, words",
    [
        ({"radius": 0.0}, "equipment[0].radius", "(0, 10] m"),
        ({"radius": -1}, "equipment[0].radius", "(0, 10] m"),
        ({"speed": 0}, "equipment[0].speed", "(0, 10] m/s"),
        ({"speed": True}, "equipment[0].speed", "finite number"),
        ({"route": [[0.0, 0.0]]}, "equipment[0].route", "at least 2"),
        ({"route": [[0.0, 0.0], [0.0, 0.0]]}, "equipment[0].route", "coincide"),
        ({"route": [[0.0, 0.0], [4.8, 0.0]]}, "equipment[0].route[1]", "leaves the bounds"),
        ({"route": [[0.0, 0.0], ["a", 0.0]]}, "equipment[0].route[1]", "finite number"),
        ({"kind": "tank"}, "equipment[0].kind", "unknown 'tank'"),
        ({"colour": "red"}, "equipment[0].colour", "unknown key"),
        ({"random_start": 1}, "equipment[0].random_start", "true or false"),
        ({"start_offset": math.inf}, "equipment[0].start_offset", "finite number"),
    ],
)
def test_bad_equipment_tables_name_the_file_and_the_field(change, field, words):
    with pytest.raises(
        ValueError, match=r"^my\.toml: " + field.replace("[", r"\[").replace("]", r"\]")
    ) as e:
        layout_from_dict(_layout(**change), source="my.toml")
    assert words in str(e.value)


def test_missing_fields_and_a_route_through_an_obstacle_are_refused(tmp_path):
    for key in ("radius", "speed", "route"):
        data = _layout()
        del data["equipment"][0][key]
        with pytest.raises(ValueError, match=rf"my\.toml: equipment\[0\]\.{key}: missing"):
            layout_from_dict(data, source="my.toml")
    # the leg from (-2, -0.5) to (2, -0.5) passes 0.3 m from the column: within 0.5 m
    path = _site_file(tmp_path, {"radius": 0.5, "speed": 1.0, "route": [[-2, -0.5], [2, -0.5]]})
    with pytest.raises(ValueError, match=r"eq\.toml: equipment\[0\]\.route\[0\]: .*obstacle"):
        load_layout(path)
    with pytest.raises(ValueError, match=r"eq\.toml: equipment: expected"):
        layout_from_dict({"equipment": {"radius": 1}}, source="eq.toml")


# -- the motion --------------------------------------------------------------------------


def _square_world(tmp_path, batch=3, **vehicle):
    v = {"radius": 0.4, "speed": 1.0, "route": SQUARE, **vehicle}
    path = _site_file(tmp_path, v)
    world = CrowdWorld(batch_size=batch, n_humans=0, layout=path, dtype=torch.float64)
    return world


def _arc_on_square(p: torch.Tensor) -> torch.Tensor:
    """Metres along the SQUARE loop of points ``[..., 2]`` on it."""
    x, y = p[..., 0], p[..., 1]
    return torch.where(
        (y + 2).abs() < 1e-9,
        x + 2,
        torch.where(
            (x - 2).abs() < 1e-9,
            4 + y + 2,
            torch.where((y - 2).abs() < 1e-9, 8 + 2 - x, 12 + 2 - y),
        ),
    )


def test_vehicles_drive_their_loop_at_constant_speed_and_wrap(tmp_path):
    world = _square_world(tmp_path, start_offset=1.5, random_start=False)
    world.reset(torch.tensor([1, 2, 3]))
    stand = torch.zeros(3, dtype=torch.int64)
    arcs = []
    for _ in range(80):  # 20 s: past the 16 m loop once
        p = world.equipment_position[:, 0]
        # on the loop: one coordinate at +-2, the other within it
        on = ((p.abs() - 2).abs() < 1e-9).any(-1) & (p.abs() <= 2 + 1e-9).all(-1)
        assert bool(on.all())
        arcs.append(_arc_on_square(p))
        v = world.equipment_velocity[:, 0]
        world.step(stand)
        # the velocity was the chord of the step just driven
        torch.testing.assert_close(world.equipment_position[:, 0], p + v * 0.25, atol=1e-12, rtol=0)
        if bool(world.done.any()):
            break
    arcs = torch.stack(arcs)  # [T, B]
    assert torch.allclose(arcs[0], torch.full((3,), 1.5, dtype=torch.float64))
    step = torch.remainder(arcs[1:] - arcs[:-1], 16.0)
    torch.testing.assert_close(step, torch.full_like(step, 0.25), atol=1e-9, rtol=0)
    assert bool((arcs[1:] < arcs[:-1]).any())  # wrapped past route[0]
    # a pure function of the time: 16 m later it is back where it started
    assert float(world.time[0]) >= 16.0 + 0.25


def test_phases_are_drawn_per_seed_and_replay(tmp_path):
    world = _square_world(tmp_path, batch=4)
    world.reset(torch.tensor([7, 8, 9, 7]))
    phase = world.equipment_phase[:, 0]
    assert float(phase[0]) == float(phase[3]) and len(set(phase.tolist())) == 3
    assert bool(((phase >= 0) & (phase < 16)).all())
    first = world.equipment_position.clone()
    # the same seed in another env of another batch, reset alone, starts the same
    other = _square_world(tmp_path, batch=2)
    other.reset(torch.tensor([0, 0]))
    other.reset(torch.tensor([9]), env_ids=torch.tensor([1]))
    assert torch.equal(other.equipment_position[1], first[2])
    # the start offset is added, modulo the loop
    shifted = _square_world(tmp_path, batch=4, start_offset=20.0)
    shifted.reset(torch.tensor([7, 8, 9, 7]))
    torch.testing.assert_close(
        shifted.equipment_phase[:, 0], torch.remainder(phase + 20.0, 16.0), atol=1e-9, rtol=0
    )


def test_a_two_point_route_goes_back_and_forth(tmp_path):
    world = _square_world(tmp_path, batch=1, route=[[-2.0, 3.0], [2.0, 3.0]], random_start=False)
    world.reset(torch.tensor([0]))
    xs = []
    for _ in range(40):
        xs.append(float(world.equipment_position[0, 0, 0]))
        assert float(world.equipment_position[0, 0, 1]) == pytest.approx(3.0)
        world.step(torch.zeros(1, dtype=torch.int64))
    assert max(xs) == pytest.approx(2.0) and min(xs) == pytest.approx(-2.0)
    assert xs[16] == pytest.approx(2.0) and xs[32] == pytest.approx(-2.0)


# -- the robot's rules and metrics ---------------------------------------------------------


def _state_near_vehicle(world, gap: float, robot_velocity=(0.0, 0.0)):
    """``world``'s state with its vehicle standing ``gap`` m (surface to surface) east of
    the robot, the robot at the origin region, and no worker."""
    world.reset(torch.tensor([0]))
    world.robot_position[0] = torch.tensor([0.0, -4.0], dtype=world.dtype)
    r = float(world.robot_radius[0]) + float(world.equipment_radius[0, 0])
    world.equipment_position[0, 0] = torch.tensor([r + gap, -4.0], dtype=world.dtype)
    world.equipment_velocity[0, 0] = 0.0
    return world.state()


def test_zone_penalty_violation_and_metrics_on_a_constructed_state(tmp_path):
    world = _square_world(tmp_path, batch=1)
    cfg = world.config
    state = _state_near_vehicle(world, 0.4)  # inside the 1 m zone
    still = torch.zeros(1, 2, dtype=world.dtype)
    step = transition(state, still, torch.zeros(1, dtype=world.dtype), world.velocity, cfg,
                      world.reward_zones, world.discomfort_factor)  # fmt: skip
    torch.testing.assert_close(step.equipment_separation, torch.tensor([[0.4]], dtype=world.dtype))
    expected = cfg.equipment_discomfort_factor * (0.4 - cfg.equipment_zone) * cfg.time_step
    assert float(step.reward[0]) == pytest.approx(expected)
    assert not bool(step.outcome.collision[0])
    result = world.step(torch.zeros(1, dtype=torch.int64))
    assert bool(result.info["violation_equipment"][0])
    assert float(result.info["violation_separation_equipment"][0]) == pytest.approx(0.4)
    assert not bool(result.info["collision_equipment"][0])
    assert int(result.episode["violation_steps_equipment"][0]) == 1
    assert float(result.episode["violation_separation_sum_equipment"][0]) == pytest.approx(0.4)
    # outside the zone: no penalty, no violation
    state = _state_near_vehicle(world, 1.2)
    step = transition(state, still, torch.zeros(1, dtype=world.dtype), world.velocity, cfg,
                      world.reward_zones, world.discomfort_factor)  # fmt: skip
    assert float(step.reward[0]) == 0.0
    # a larger zone and factor from the config
    big = CrowdWorld(world.config.replace(equipment_zone=2.0, equipment_discomfort_factor=1.0),
                     1, dtype=torch.float64)  # fmt: skip
    state = _state_near_vehicle(big, 1.2)
    step = transition(state, still, torch.zeros(1, dtype=big.dtype), big.velocity, big.config,
                      big.reward_zones, big.discomfort_factor)  # fmt: skip
    assert float(step.reward[0]) == pytest.approx(1.0 * (1.2 - 2.0) * 0.25)


def test_summary_counts_equipment_violations():
    episodes = {
        "success": torch.tensor([True, False]),
        "collision": torch.tensor([False, True]),
        "timeout": torch.tensor([False, False]),
        "nav_time": torch.tensor([10.0, 5.0]),
        "steps": torch.tensor([40, 20]),
        "violation_steps": torch.zeros(2, 3, dtype=torch.int64),
        "violation_separation_sum": torch.zeros(2, 3),
        "violation_steps_equipment": torch.tensor([3, 1]),
        "violation_separation_sum_equipment": torch.tensor([1.2, 0.2]),
    }
    out = summarize(episodes)
    assert out["violation_freq_equipment"] == pytest.approx(4 / 60)
    assert out["violation_dist_equipment"] == pytest.approx(1.4 / 4)
    del episodes["violation_steps_equipment"]
    out = summarize(episodes)
    assert out["violation_freq_equipment"] is None and out["violation_dist_equipment"] is None


def test_hitting_a_vehicle_ends_the_episode_as_collision_equipment(tmp_path):
    world = _square_world(tmp_path, batch=1)
    _state_near_vehicle(world, 0.1)
    # the action straight east at full speed (CrowdNav's holonomic table: find it)
    v, _ = world.candidate_actions()
    east = int((v[0] - torch.tensor([1.0, 0.0], dtype=world.dtype)).norm(dim=-1).argmin())
    result = world.step(torch.tensor([east]))
    assert bool(result.terminated[0]) and bool(world.done[0])
    assert bool(result.info["collision"][0]) and bool(result.info["collision_equipment"][0])
    assert bool(result.episode["collision"][0]) and bool(result.episode["collision_equipment"][0])
    assert float(result.reward[0]) == world.config.collision_penalty
    assert not bool(result.info["violation_equipment"][0])  # a collision step is no violation


def test_robot_rows_of_the_vehicles(tmp_path):
    world = _square_world(tmp_path, batch=2)
    world.reset(torch.tensor([3, 4]))
    obs = world.robot_observation()
    rows, mask = obs["equipment"], obs["equipment_mask"]
    assert rows.shape == (2, 1, obs["workers"].shape[-1]) and bool(mask.all())
    rel = world.equipment_position[:, 0] - world.robot_position
    # the goal frame: rotation only, so lengths and the fixed columns are the world's
    torch.testing.assert_close(rows[:, 0, :2].norm(dim=-1), rel.norm(dim=-1))
    torch.testing.assert_close(
        rows[:, 0, 2:4].norm(dim=-1), world.equipment_velocity[:, 0].norm(dim=-1)
    )
    torch.testing.assert_close(rows[:, 0, 5], rel.norm(dim=-1))
    torch.testing.assert_close(rows[:, 0, 4], world.equipment_radius[:, 0])
    torch.testing.assert_close(rows[:, 0, 6], world.equipment_radius[:, 0] + world.robot_radius)
    assert bool((rows[:, 0, 7:10] == 0).all())
    assert bool((rows[:, 0, 10] == world.config.equipment_zone).all())


# -- the workers' ORCA -------------------------------------------------------------------


def _site_world(policy, visible=False, batch=3):
    return CrowdWorld(batch_size=batch, n_humans=10, layout="site", human_policy=policy,
                      humans_see_robot=visible)  # fmt: skip


@pytest.mark.parametrize("visible", [False, pytest.param(True, marks=pytest.mark.slow)])
def test_orca_with_equipment_equals_rvo2_on_recorded_states(visible):
    pytest.importorskip("pyrvo")
    world = _site_world("orca", visible)
    config = world.config
    rvo2 = make_human_policy("rvo2", config)
    world.reset(torch.tensor([11, 12, 13]))
    worst, near = 0.0, math.inf
    for _ in range(40):
        state = world.crowd_state()
        ours = world.human_policy(state)
        ref = rvo2(state)
        worst = max(worst, float((ours - ref).abs().amax()))
        gap = (state.position[:, :, None] - state.equipment_position[:, None]).norm(dim=-1)
        gap = gap - state.radius[..., None] - state.equipment_radius[:, None]
        near = min(near, float(torch.where(state.active[..., None], gap, math.inf).amin()))
        world.step(torch.zeros(3, dtype=torch.int64))
        if bool(world.done.all()):
            break
    assert worst <= 1e-5
    assert near < 1.0  # the vehicles were in play


def test_orca_steers_workers_around_a_vehicle_ahead():
    world = _site_world("orca", batch=1)
    world.reset(torch.tensor([5]))
    state = world.crowd_state()
    # worker 0 stands 0.9 m ahead of the forklift, which drives at it
    v = state.equipment_velocity[0, 0]
    ahead = state.equipment_position[0, 0] + 0.9 * v / v.norm()
    state = replace(
        state, position=state.position.index_put((torch.tensor([0]), torch.tensor([0])), ahead)
    )
    unseen = replace(state, equipment_active=torch.zeros_like(state.equipment_active))
    seen, blind = world.human_policy(state), world.human_policy(unseen)
    assert seen.shape == blind.shape == state.position.shape
    assert float((seen[0, 0] - blind[0, 0]).norm()) > 0.05


@pytest.mark.slow
@pytest.mark.parametrize("visible", [False, True])
def test_orca_and_rvo2_whole_episodes_on_site_agree(visible):
    pytest.importorskip("pyrvo")
    seeds = torch.tensor([1000, 1001, 1002])
    ours_world = _site_world("orca", visible)
    ours = whole_episodes(ours_world, seeds)
    ref = whole_episodes(_site_world("rvo2", visible), seeds)
    assert ours.shape == ref.shape and ours.shape[0] > 60 and bool(ours_world.done.all())
    worst = float((ours - ref).abs().amax())
    print(f"\n{ours.shape[0] - 1} steps, max |dx| orca vs rvo2 on site {worst:.3g} m")
    assert worst <= 1e-4


# -- the open world, the bank, the host stepper, checkpoints -------------------------------


def test_the_open_world_has_no_equipment_state_keys_or_rows():
    world = CrowdWorld(batch_size=2, n_humans=5)
    world.reset(torch.tensor([0, 1]))
    assert world.equipment_position.shape == (2, 0, 2)
    state = world.state_dict()
    assert not any("equipment" in k for k in state)
    assert "equipment" not in world.robot_observation()
    result = world.step(torch.zeros(2, dtype=torch.int64))
    assert not bool(result.info["collision_equipment"].any())
    assert not bool(result.info["violation_equipment"].any())
    assert "violation_steps_equipment" not in result.episode
    world.load_state_dict(state)  # a checkpoint without them loads


def test_site_checkpoints_round_trip_and_the_bank_serves(tmp_path):
    world = _site_world("orca", batch=2)
    world.reset(torch.tensor([3, 4]))
    for _ in range(3):
        world.step(torch.zeros(2, dtype=torch.int64))
    saved = world.state_dict()
    assert "equipment_phase" in saved and "episode.violation_steps_equipment" in saved
    a = world.step(torch.zeros(2, dtype=torch.int64))
    other = _site_world("orca", batch=2)
    other.load_state_dict(saved)
    b = other.step(torch.zeros(2, dtype=torch.int64))
    assert torch.equal(world.position, other.position)
    assert torch.equal(world.equipment_position, other.equipment_position)
    assert torch.equal(a.reward, b.reward)
    # a restored world that has not reset yet gives the equipment zone's episode sums too
    # (a resumed site run: casn train --resume)
    for key in ("violation_steps_equipment", "violation_separation_sum_equipment"):
        assert torch.equal(a.episode[key], b.episode[key])
    del saved["equipment_phase"]
    with pytest.raises(ValueError, match="missing 'equipment_phase'"):
        other.load_state_dict(saved)
    # the bank drives the vehicles beside the crowd (tests/world/test_bank_layouts.py)
    assert banks_trajectories(world.config, world.human_policy)
    assert banks_trajectories(CrowdConfig(), ORCAPolicy())


def test_a_reset_layout_with_more_vehicles_widens_the_equipment_slots(tmp_path):
    world = CrowdWorld(batch_size=2, n_humans=5, layout="corridor")
    world.reset(torch.tensor([0, 1]))
    assert world.equipment_radius.shape == (2, 0) and "equipment" not in world.robot_observation()
    world.reset(
        torch.tensor([5]), env_ids=torch.tensor([1]), config=world.config.replace(layout="site")
    )
    assert world.equipment_active.tolist() == [[False, False], [True, True]]
    assert world.robot_observation()["equipment"].shape == (2, 2, 11)
    world.step(torch.zeros(2, dtype=torch.int64))
    assert bool((world.equipment_position[0] == 0).all())
    # a world told the layouts its resets bring has the slots of the one with the most
    world = CrowdWorld(batch_size=1, n_humans=5, layout="corridor", layouts=["site"])
    assert world.equipment_radius.shape == (1, 2)
    world.reset(torch.tensor([0]))
    assert not bool(world.equipment_active.any())
    world.reset(torch.tensor([0]), config=world.config.replace(layout="site"))
    assert bool(world.equipment_active.all())
    # fewer is fine: the spare slots are inactive
    one = _site_file(tmp_path, {"radius": 0.4, "speed": 0.5, "route": [[-3, 2], [3, 2]]})
    two = Path(one).with_name("two.toml")
    two.write_text(
        Path(one).read_text()
        + "[[equipment]]\nradius = 0.3\nspeed = 0.3\nroute = [[-3, -2], [3, -2]]\n"
    )
    world = CrowdWorld(batch_size=2, n_humans=2, layout=str(two))
    world.reset(torch.tensor([0, 1]), config=world.config.replace(layout=one))
    assert world.equipment_active.tolist() == [[True, False], [True, False]]
    world.step(torch.zeros(2, dtype=torch.int64))
    assert bool((world.equipment_position[:, 1] == 0).all())
