"""The crowd bank on layouts: crowds among obstacles and beside moving equipment, banked
ahead, against the live policy bit for bit (whole episodes), and the cases where an env
must leave the bank (edited vehicles, other equipment slots, another layout)."""

from __future__ import annotations

import pytest
import torch

from casn_marl import CrowdConfig, CrowdWorld
from casn_marl.humans import ORCAPolicy
from casn_marl.world.bank import banks_trajectories


class LiveORCA(ORCAPolicy):
    """The ORCA humans, but not a built-in type: the world never banks them."""


def _pair(config, b, **kwargs):
    banked = CrowdWorld(config, b, **kwargs)
    live = CrowdWorld(config, b, human_policy=LiveORCA(config), **kwargs)
    return banked, live


def _same_step(banked, live, ra, rb) -> None:
    """Every state tensor, the step's outputs and its info and episode entries are equal."""
    for name in ("position", "velocity", "goal", "robot_position", "equipment_position",
                 "equipment_velocity", "time", "done"):  # fmt: skip
        assert torch.equal(getattr(banked, name), getattr(live, name)), name
    for name in ("reward", "worker_reward", "separation", "terminated", "truncated"):
        assert torch.equal(getattr(ra, name), getattr(rb, name)), name
    assert ra.info.keys() == rb.info.keys() and ra.episode.keys() == rb.episode.keys()
    for k in ra.info:
        assert torch.equal(ra.info[k], rb.info[k]), k
    for k in ra.episode:
        assert torch.equal(ra.episode[k], rb.episode[k]), k


def _play(banked, live, seeds, steps, *, edit=None, stage=None, gen=0) -> int:
    """Reset both with ``seeds`` (prefetched in ``banked``), then step both under the same
    random robot actions, resetting finished envs with the next prefetched seeds; every
    step compared (:func:`_same_step`). Returns the env-steps the bank served."""
    b = banked.batch_size
    g = torch.Generator().manual_seed(gen)
    for w in (banked, live):
        w.reset(seeds[:b])
    queue, used = seeds[b:].tolist(), 0
    for t in range(steps):
        if edit is not None and t == 5:
            for w in (banked, live):
                edit(w)
        used += int((banked._bank_chunk >= 0).sum())
        action = torch.randint(0, 81, (b,), generator=g)
        ra, rb = banked.step(action), live.step(action)
        _same_step(banked, live, ra, rb)
        done = ra.done.nonzero().squeeze(1)
        if done.numel() and len(queue) >= done.numel():
            fresh = torch.tensor([queue.pop(0) for _ in range(done.numel())])
            for w in (banked, live):
                w.reset(fresh, done, config=stage)
    return used


@pytest.mark.slow
@pytest.mark.parametrize("layout", ["site", "corridor", "room"])
def test_banked_crowds_among_obstacles_and_equipment_are_the_live_ones(layout):
    config = CrowdConfig(n_humans=(5, 10), max_humans=10, layout=layout)
    assert banks_trajectories(config, ORCAPolicy(config))
    banked, live = _pair(config, 3)
    # 24 cases: under random actions the corridor's first 12 all end within 32 steps
    # (its walkers pass the robot's start), and the chunk is simulated as far as needed.
    seeds = torch.arange(40, 64)
    banked.prefetch(seeds)
    used = _play(banked, live, seeds, 130)
    assert used > 300  # most env-steps, episodes after resets included
    chunk = banked.bank.chunks[0]
    assert chunk.t_done > 60  # simulated ahead, block by block
    q = banked.equipment_radius.shape[1]
    assert chunk.state.shape[2] == 10 + q  # the vehicles' states beside the workers'


@pytest.mark.slow
def test_edited_vehicles_leave_the_bank_and_the_others_stay():
    config = CrowdConfig(n_humans=6, layout="site")
    banked, live = _pair(config, 2)
    seeds = torch.arange(7, 9)
    banked.prefetch(seeds)

    def shove(w):  # a vehicle moved by hand (its routes drive it back at the next step)
        w.equipment_position[0, 1] += 0.5

    _play(banked, live, seeds, 30, edit=shove)
    assert banked._bank_chunk.tolist()[0] == -1 and int(banked._bank_chunk[1]) >= 0


def test_a_world_whose_equipment_slots_widen_plays_its_banked_crowds_live():
    """A stage bringing vehicles widens a corridor world's slots: the corridor crowds
    banked without them (other slots) move live from then on, the stage's too."""
    config = CrowdConfig(n_humans=5, layout="corridor")
    banked, live = _pair(config, 3)
    seeds = torch.arange(20, 30)
    banked.prefetch(seeds)
    for w in (banked, live):
        w.reset(seeds[:3])
    step = torch.full((3,), 7)
    for _ in range(3):
        _same_step(banked, live, banked.step(step), live.step(step))
    assert bool((banked._bank_chunk >= 0).all())
    stage = config.replace(layout="site")
    for w in (banked, live):
        w.reset(seeds[3:4], torch.tensor([2]), config=stage)
    assert banked.equipment_radius.shape[1] == 2 and int(banked._bank_chunk[2]) == -1
    for _ in range(10):
        _same_step(banked, live, banked.step(step), live.step(step))
    assert banked._bank_chunk.tolist() == [-1, -1, -1]


@pytest.mark.slow
def test_a_world_of_several_layouts_banks_its_own_and_plays_a_stage_live():
    """The chunk's envs hold the world's rows of its layout (padded to the table's
    largest) and its vehicles' slots; a stage's layout misses the bank (the key is the
    config, layout included) and moves live among its own obstacles."""
    config = CrowdConfig(n_humans=(4, 8), max_humans=8, layout="corridor")
    stage = config.replace(layout="site")
    banked, live = _pair(config, 3, layouts=["site", "room"])
    seeds = torch.arange(60, 72)
    banked.prefetch(seeds)
    assert not bool(banked.prefetched(seeds, None).logical_not().any())
    used = _play(banked, live, seeds, 60, stage=stage)
    assert used > 60
    assert not bool((banked.obstacles.index == 0).all())  # the stage's envs hold site
