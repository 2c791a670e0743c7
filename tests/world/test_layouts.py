"""Layouts as data: the shipped TOML files load, bad files get errors naming file and field."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import pytest
import torch

from casn_marl.layouts import (
    OBSTACLE_KINDS,
    Layout,
    available_layouts,
    inside_obstacles,
    layout_from_dict,
    load_layout,
)
from casn_marl.shipped import DATA_DIR

REPO = Path(__file__).resolve().parents[2]
SHIPPED = ["corridor", "open", "room", "site"]


def test_the_shipped_layouts_are_listed_and_linked_from_the_repository():
    assert available_layouts() == SHIPPED
    link = REPO / "layouts"
    if link.exists():  # a checkout (not an installed wheel)
        assert link.resolve() == (DATA_DIR / "layouts").resolve()


@pytest.mark.parametrize("name", SHIPPED)
def test_every_shipped_layout_loads_by_name_and_by_path(name):
    layout = load_layout(name)
    assert layout.name == name and layout.description
    for path in (f"layouts/{name}.toml", DATA_DIR / "layouts" / f"{name}.toml"):
        assert replace(load_layout(path), source=layout.source) == layout  # any directory
    assert load_layout(layout) is layout
    t = layout.tensors()
    p = len(layout.polygons)
    assert t.vertices.shape[:1] == (p,) and t.vertex_mask.sum() == sum(map(len, layout.polygons))
    assert t.kind.shape == (p,) and t.regions.shape[1] == 5
    assert t.region_role.shape == t.region_area.shape == t.regions.shape[:1]
    assert (t.region_area > 0).all()
    if name == "open":
        assert layout.is_open and layout.obstacles() is None and t.obstacles is None
        return
    assert not layout.is_open
    obst = layout.obstacles()
    assert obst.batch_size == 1 and int(obst.valid.sum()) >= sum(map(len, layout.polygons))
    assert (t.region_role == 0).any() and (t.region_role == 1).any()
    assert set(layout.routes) == {"normal", "load_carrying", "in_activity"}
    # Every region has room outside the obstacles; no waypoint is inside one.
    for regions in (layout.robot_start, layout.robot_goal):
        for r in regions:
            assert not inside_obstacles(layout.polygons, r.probe()).all()
    wp = t.waypoints[t.waypoint_count > 0].reshape(-1, 2)
    assert not inside_obstacles(layout.polygons, wp).any()


def test_the_corridor_is_2_to_3_m_wide_and_the_site_has_its_parts():
    corridor = load_layout("corridor")
    inner = sorted(
        max(x for x, _ in p) if max(x for x, _ in p) < 0 else min(x for x, _ in p)
        for p in corridor.polygons
    )
    assert 2.0 <= inner[1] - inner[0] <= 3.0
    site = load_layout("site")
    assert {"stack", "column", "work_face"} <= set(site.kinds)
    assert site.kinds.count("column") >= 4
    room = load_layout("room")
    assert set(room.kinds) == {"wall"} and len(room.polygons) >= 6  # walls broken by doors


def test_the_corridor_walkers_end_past_its_ends_and_the_workers_at_work_in_its_bays():
    """A corridor is for passing through: no worker ends its walk standing in the passage
    (where the trained robots timed out beside them), and the in-activity ones stand in
    the bays off it."""
    from casn_marl import CrowdWorld

    corridor = load_layout("corridor")
    wall_end = max(abs(y) for p in corridor.polygons for _, y in p)  # the walls' ends, 5.5 m
    w = CrowdWorld(None, 200, n_humans=10, layout="corridor", human_policy=None)
    w.reset(torch.arange(200) + 1000)
    s = w.state()
    walker = s.active & (s.worker_type != 2)
    assert bool(walker.any()) and bool((s.active & (s.worker_type == 2)).any())
    # Where each trip ends: the last point of its plan (its mouth's waypoint, then the goal).
    last = (w.waypoint_count - 1).clamp(min=0)[..., None, None].expand(-1, -1, 1, 2)
    end = torch.where(
        (w.waypoint_count > 0)[..., None], w.waypoints.gather(2, last)[:, :, 0], s.goal
    )
    assert (end[..., 1].abs() - s.radius >= wall_end)[walker].all()
    assert (s.goal[..., 0].abs() > 1.25)[s.active & ~walker].all()  # past the wall face, in a bay


def test_inside_obstacles_is_the_polygons_inside():
    square = ((0.0, 0.0), (1.0, 0.0), (1.0, 1.0), (0.0, 1.0))
    pts = torch.tensor([[0.5, 0.5], [1.5, 0.5], [1.0, 0.5], [-0.1, 0.0]])
    assert inside_obstacles([square, ((3.0, 0.0), (4.0, 0.0))], pts).tolist() == [
        True,
        False,
        True,
        False,
    ]


GOOD = {
    "obstacle": [{"kind": "column", "vertices": [[0, 0], [1, 0], [1, 1], [0, 1]]}],
    "robot": {"start": {"rect": [-1, -4, 1, -3]}, "goal": {"circle": [0, 4, 0.5]}},
    "workers": {"normal": [{"spawn": {"rect": [-2, -2, -1, 2]}, "goal": {"rect": [2, -2, 3, 2]}}]},
}


def _with(path, value):
    """GOOD with the field at ``path`` (a tuple of keys / indices) set (None: removed)."""
    import copy

    data = copy.deepcopy(GOOD)
    node = data
    for key in path[:-1]:
        node = node[key]
    if value is None:
        del node[path[-1]]
    else:
        node[path[-1]] = value
    return data


@pytest.mark.parametrize(
    ("path", "value", "match"),
    [
        (("colour",), "red", r"colour: unknown key"),
        (("obstacle", 0, "sides"), 4, r"obstacle\[0\]\.sides: unknown key"),
        (("obstacle", 0, "kind"), "crane", r"obstacle\[0\]\.kind: unknown 'crane'"),
        (
            ("obstacle", 0, "vertices"),
            [[0, 0], [0, 1], [1, 1], [1, 0]],
            r"obstacle\[0\]\.vertices: expected counter-clockwise",
        ),
        (
            ("obstacle", 0, "vertices"),
            [[0, 0], [3, 0], [3, 3], [2, 3], [2, -1], [1, -1], [1, 3], [0, 3]],
            r"obstacle\[0\]\.vertices: edges 0 and 3 cross",
        ),
        (
            ("obstacle", 0, "vertices"),
            [[0, 0]],
            r"obstacle\[0\]\.vertices: expected a list of at least 2",
        ),
        (
            ("obstacle", 0, "vertices"),
            [[0, 0], [1, "a"]],
            r"obstacle\[0\]\.vertices\[1\]: expected a finite number",
        ),
        (("obstacle", 0, "vertices"), None, r"obstacle\[0\]\.vertices: missing"),
        (("robot", "goal"), None, r"robot\.goal: missing"),
        (("robot", "start"), {"rect": [1, -4, -1, -3]}, r"robot\.start\.rect: expected x0 < x1"),
        (
            ("robot", "start"),
            {"circle": [0, 0, -1]},
            r"robot\.start\.circle: expected a radius > 0",
        ),
        (("robot", "start"), {"square": [0, 0, 1]}, r"robot\.start: expected \{ rect"),
        (
            ("robot", "start"),
            {"rect": [0.2, 0.2, 0.8, 0.8]},
            r"robot\.start: the region lies inside obstacles",
        ),
        (("workers", "forklift"), [], r"workers\.forklift: unknown key"),
        (("workers", "normal", 0, "goal"), None, r"workers\.normal\[0\]\.goal: missing"),
        (
            ("workers", "normal", 0, "waypoints"),
            [[5, 5], [0.5, 0.5]],
            r"workers\.normal\[0\]\.waypoints\[1\]: \[0\.5, 0\.5\] lies inside",
        ),
        (("workers", "normal", 0, "weight"), 0, r"workers\.normal\[0\]\.weight: expected > 0"),
        (("bounds",), [0, 0, 1], r"bounds: expected \[x0, y0, x1, y1\]"),
    ],
)
def test_bad_layouts_name_the_file_and_the_field(path, value, match):
    assert isinstance(layout_from_dict(GOOD, source="mine.toml"), Layout)
    with pytest.raises(ValueError, match=r"^mine\.toml: " + match):
        layout_from_dict(_with(path, value), source="mine.toml")


@pytest.mark.parametrize(
    ("wall", "gapped", "match"),
    [
        (
            [[-6, 0], [6, 0]],
            [[[-6, 0], [-2.5, 0]], [[-1.5, 0], [6, 0]]],
            r"robot: no path from its start to its goal for a 0\.3 m disc",
        ),
        (
            [[1.5, -7], [1.5, 7]],
            [[[1.5, -7], [1.5, -2.5]], [[1.5, -1.5], [1.5, 7]]],
            r"workers\.normal\[0\]: no path from its start to its goal",
        ),
    ],
)
def test_layouts_without_a_way_through_are_named(wall, gapped, match):
    def site(walls):
        data = _with(("obstacle",), [*GOOD["obstacle"], *({"vertices": w} for w in walls)])
        data["bounds"] = [-5.0, -6.0, 5.0, 6.0]  # the walls cross the whole site
        return layout_from_dict(data, source="mine.toml")

    with pytest.raises(ValueError, match=r"^mine\.toml: " + match):
        site([wall])
    assert site(gapped).polygons  # a 1 m gap lets a 0.3 m disc through


def test_bad_files_and_names_are_named(tmp_path):
    bad = tmp_path / "broken.toml"
    bad.write_text("name = [")
    with pytest.raises(ValueError, match=r"broken\.toml: invalid TOML"):
        load_layout(bad)
    clockwise = tmp_path / "cw.toml"
    clockwise.write_text("[[obstacle]]\nvertices = [[0, 0], [0, 1], [1, 1], [1, 0]]\n")
    with pytest.raises(
        ValueError, match=r"cw\.toml: obstacle\[0\]\.vertices: expected counter-clockwise"
    ):
        load_layout(clockwise)
    with pytest.raises(ValueError, match=r"'warehouse' is neither a shipped layout \['corridor'"):
        load_layout("warehouse")
    with pytest.raises(ValueError, match="layout: expected a name or a path"):
        load_layout(3)
    own = tmp_path / "mine.toml"
    own.write_text('name = "mine"\n[[obstacle]]\nkind = "wall"\nvertices = [[0, 0], [2, 0]]\n')
    mine = load_layout(own)
    assert mine.name == "mine" and mine.kinds == ("wall",) and mine.obstacles().valid.sum() == 2
    assert set(OBSTACLE_KINDS) >= set(mine.kinds)
