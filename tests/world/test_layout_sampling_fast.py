"""The layout sampler, which tests candidates against the obstacles lazily, is pinned bit
for bit to the sampler as first written (tests/layout_sampling_reference.py): the same
starts, goals, routes, plans and robot places for every seed, and the same errors."""

from __future__ import annotations

import re
import sys
from pathlib import Path

import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from casn_marl import CrowdConfig
from casn_marl.layout_sampling import (
    behaviour_table,
    sample_layout_crowd,
    sample_robot,
    vehicle_starts,
    worker_plans,
)
from casn_marl.layouts import Layout, Region, Route, load_layout

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
import layout_sampling_reference as ref  # noqa: E402

TYPES = ("normal", "load_carrying", "in_activity")


def assert_same_crowd(a, b):
    for name in a.__dataclass_fields__:
        x, y = getattr(a, name), getattr(b, name)
        assert (x is None) == (y is None), name
        if x is not None:
            assert x.dtype == y.dtype and torch.equal(x, y), name


def same(reference, fast):
    """``fast()`` returns what ``reference()`` does, or raises the same ValueError."""
    try:
        want = reference()
    except ValueError as e:
        with pytest.raises(ValueError, match=re.escape(str(e))):
            fast()
        return None
    return want, fast()


def check(layout: Layout, config: CrowdConfig, seeds: torch.Tensor, dtype=torch.float32):
    """Robot, crowd and plans of ``seeds`` alike in both samplers, and again with the
    layout's vehicles at time 0 where it has any."""
    _check(layout, config, seeds, dtype, None)
    if layout.equipment:  # a shipped layout, by its file
        vehicles = vehicle_starts(config.replace(layout=str(layout.source)), seeds, dtype)
        _check(layout, config, seeds, dtype, vehicles)


def _check(layout, config, seeds, dtype, vehicles):
    t = layout.tensors(dtype)
    robot = same(lambda: ref.sample_robot(t, seeds, 0.3, dtype=dtype, vehicles=vehicles),
                 lambda: sample_robot(t, seeds, 0.3, dtype=dtype, vehicles=vehicles))  # fmt: skip
    start = goal = None
    if robot is not None:
        (start, goal), fast = robot
        assert torch.equal(start, fast[0]) and torch.equal(goal, fast[1])
    table = behaviour_table(layout, config)
    for behaviours in (None, table):
        kw = dict(robot_start=start, robot_goal=goal, dtype=dtype, behaviours=behaviours,
                  vehicles=vehicles)  # fmt: skip
        out = same(lambda kw=kw: ref.sample_layout_crowd(t, config, seeds, **kw),
                   lambda kw=kw: sample_layout_crowd(t, config, seeds, **kw))  # fmt: skip
        if out is None:
            return
        want, got = out
        assert torch.equal(want.route, got.route)
        assert_same_crowd(want.crowd, got.crowd)
    assert_same_crowd(
        ref.worker_plans(layout, config, seeds, want), worker_plans(layout, config, seeds, got)
    )


@pytest.mark.parametrize(
    "config",
    [
        CrowdConfig(n_humans=10),
        CrowdConfig(n_humans=list(range(1, 21)), static_in_activity=True),
        CrowdConfig(
            n_humans=[3, 12], type_mix=(0.0, 0.2, 0.8), worker_behaviour={"in_activity": "wander"}
        ),
        CrowdConfig(
            n_humans=[20],
            type_mix=(1.0, 0.0, 0.0),
            worker_behaviour={"normal": "shuttle", "load_carrying": "wander"},
        ),
    ],  # fmt: skip
    ids=["ten", "one_to_twenty_static", "wander", "dense"],
)
@pytest.mark.parametrize("name", ["corridor", "room", "site"])
def test_shipped_layouts_sample_as_the_reference(name, config):
    check(load_layout(name), config, torch.arange(300) * 7919 + 3)


def test_the_robot_in_the_open_layout_fails_alike_and_doubles_match():
    check(load_layout("site"), CrowdConfig(n_humans=[4, 9]), torch.arange(64), torch.float64)
    open_ = load_layout("open").tensors()
    same(lambda: ref.sample_robot(open_, torch.arange(3), 0.3),
         lambda: sample_robot(open_, torch.arange(3), 0.3))  # fmt: skip


def test_a_route_inside_a_block_fails_with_the_same_slot():
    block = ((-2.0, -2.0), (2.0, -2.0), (2.0, 2.0), (-2.0, 2.0))
    route = Route(
        (Region("rect", (1.9, -1.0, 2.05, 1.0)),), (Region("rect", (3.0, 3.0, 4.0, 4.0)),)
    )
    free = Route((Region("rect", (3.0, -4.0, 5.0, 4.0)),), (Region("rect", (-5.0, 3.0, 5.0, 5.0)),))
    for routes in ({"normal": (route,)}, {"in_activity": (free,), "normal": (route,)}):
        tight = Layout("tight", polygons=(block,), kinds=("block",), routes=routes)
        for n in ([1], [3, 6]):
            check(tight, CrowdConfig(n_humans=n), torch.arange(16))
            with pytest.raises(ValueError, match="none of 48 candidates"):
                sample_layout_crowd(tight, CrowdConfig(n_humans=n), torch.arange(16))


def _box(x, y, w, h):
    return ((x, y), (x + w, y), (x + w, y + h), (x, y + h))


coord = st.floats(-6.0, 6.0, allow_nan=False).map(lambda v: round(v, 2))
size = st.floats(0.2, 4.0, allow_nan=False).map(lambda v: round(v, 2))
rect = st.builds(lambda x, y, w, h: Region("rect", (x, y, x + w, y + h)), coord, coord, size, size)
circle = st.builds(lambda x, y, r: Region("circle", (x, y, r)), coord, coord, size)
region = st.one_of(rect, rect, circle)
route = st.builds(
    Route,
    st.lists(region, min_size=1, max_size=2).map(tuple),
    st.lists(region, min_size=1, max_size=2).map(tuple),
    waypoints=st.lists(st.tuples(coord, coord), max_size=3).map(tuple),
    weight=st.sampled_from([0.5, 1.0, 3.0]),
    behaviour=st.sampled_from([None, "cross", "shuttle", "stand", "wander"]),
    wander_radius=st.sampled_from([0.3, 1.0, 2.5]),
)
layouts = st.builds(
    lambda blocks, robot, routes: Layout(
        "drawn",
        polygons=tuple(_box(*b) for b in blocks),
        kinds=("block",) * len(blocks),
        robot_start=robot[0],
        robot_goal=robot[1],
        routes=routes,
    ),  # fmt: skip
    st.lists(st.tuples(coord, coord, size, size), max_size=6),
    st.one_of(st.just(((), ())), st.tuples(st.tuples(region), st.tuples(region))),
    st.dictionaries(
        st.sampled_from(TYPES), st.lists(route, min_size=1, max_size=3).map(tuple), min_size=1
    ),  # fmt: skip
)
configs = st.builds(
    lambda counts, mix, static, behaviour: CrowdConfig(
        n_humans=counts, type_mix=mix, static_in_activity=static, worker_behaviour=behaviour
    ),
    st.lists(st.integers(1, 20), min_size=1, max_size=3),
    st.sampled_from([(1 / 3, 1 / 3, 1 / 3), (1.0, 0.0, 0.0), (0.0, 0.5, 0.5), (0.1, 0.1, 0.8)]),
    st.booleans(),
    st.one_of(
        st.none(),
        st.dictionaries(
            st.sampled_from(TYPES), st.sampled_from(["cross", "shuttle", "stand", "wander"])
        ),
    ),
)


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(layouts, configs, st.integers(0, 2**40))
def test_drawn_layouts_and_configs_sample_as_the_reference(layout, config, seed):
    check(layout, config, torch.arange(24) + seed)


def test_no_envs_and_no_workers_sample_as_the_reference():
    check(load_layout("site"), CrowdConfig(n_humans=0), torch.arange(5))
    check(load_layout("site"), CrowdConfig(n_humans=[2, 5]), torch.arange(0))
