"""Batched evaluation and the ORCA robot baseline."""

import pytest
import torch

from casn_marl import CrowdWorld
from casn_marl.evaluation import evaluate, rollout
from casn_marl.metrics import SUMMARY_KEYS


def test_orca_robot_evaluation_is_batched_and_chunk_invariant():
    from casn_marl.robot_policies import ORCARobot

    whole = evaluate(ORCARobot(), n_humans=5, episodes=24, robot_action="continuous")
    chunks = evaluate(ORCARobot(), n_humans=5, episodes=24, batch_size=7, robot_action="continuous")
    assert tuple(whole.summary) == SUMMARY_KEYS and whole.summary["episodes"] == 24
    assert whole.summary == chunks.summary
    assert torch.equal(whole.episodes["seed"], torch.arange(1000, 1024))
    outcomes = (
        whole.episodes["success"].int()
        + whole.episodes["collision"].int()
        + whole.episodes["timeout"].int()
    )
    assert (outcomes == 1).all()  # exactly one outcome per episode
    # Workers ignore the invisible ORCA robot, so some episodes end in a collision.
    assert 0 < whole.summary["collision_rate"] < 1


def test_a_stopped_robot_times_out_at_crowdnavs_limit():
    res = evaluate(lambda w: torch.zeros(w.batch_size, dtype=torch.int64), n_humans=0, episodes=3)
    assert res.summary["timeout_rate"] == 1.0 and res.summary["avg_duration_s"] is None
    assert torch.allclose(res.episodes["nav_time"], torch.full((3,), 24.25))


def test_rollout_steps_with_the_worker_velocities_a_policy_returns():
    """An ``act`` returning ``(actions, worker velocities)`` moves the workers by those
    velocities instead of the human policy's; a bare action leaves them to the policy."""
    world = CrowdWorld(None, 3, n_humans=3, robot_action="continuous")
    world.reset(torch.arange(3))
    start = world.position.clone()
    hold = lambda w: (torch.zeros(w.batch_size, 2), torch.zeros_like(w.velocity))
    steps = list(rollout(world, hold))
    assert bool(world.done.all()) and bool(steps[-1].episode["timeout"].all())
    assert torch.equal(world.position, start)
    world.reset(torch.arange(3))
    again = list(rollout(world, lambda w: torch.zeros(w.batch_size, 2)))
    assert len(again) == len(steps) and not torch.equal(world.position, start)


def test_demonstrator_inflates_every_agent_as_crowdnav():
    """CrowdNav's ORCA demonstrator (safety space 0.15 on every agent's radius) succeeds
    on 0.904 of its 500 test crowds at 5 humans; inflating the robot alone gave 0.80-0.85."""
    from casn_marl.orca import orca_velocities
    from casn_marl.robot_policies import ORCARobot

    world_kwargs = dict(n_humans=5, episodes=500, robot_action="continuous")
    demo = evaluate(ORCARobot(0.15), **world_kwargs).summary
    assert 0.88 <= demo["success_rate"] <= 0.95, demo
    # The robot's own ORCA sees radius + 0.01 + 0.15 on every agent.
    seen = {}

    def spy(*args, **kwargs):
        seen["radius"] = args[3].clone()
        return orca_velocities(*args, **kwargs)

    import casn_marl.orca as orca_module

    original, orca_module.orca_velocities = orca_module.orca_velocities, spy
    try:
        from casn_marl.world import CrowdWorld

        world = CrowdWorld(n_humans=5, max_humans=5, robot_action="continuous")
        world.reset(torch.tensor([1000]))
        ORCARobot(0.15)(world)
    finally:
        orca_module.orca_velocities = original
    expected = torch.cat([world.radius, world.robot_radius[:, None]], dim=1) + 0.16
    torch.testing.assert_close(seen["radius"], expected)


def test_paper_columns_are_the_shipped_tables_columns():
    """The columns ``casn compare`` prints are those of the paper's tables, in order."""
    import json

    from casn_marl.compare import PAPER_COLUMNS
    from casn_marl.shipped import DATA_DIR

    tables = json.loads((DATA_DIR / "paper_tables.json").read_text())
    assert list(PAPER_COLUMNS) == tables["columns"]


def test_compare_prints_ours_beside_the_papers_rows_per_density():
    from casn_marl.compare import PAPER_COLUMNS, compare, paper_tables
    from casn_marl.evaluation import evaluate_policy

    text = compare([], episodes=4)
    tables = text.split("### ")[1:]
    assert [t.split(",")[0] for t in tables] == [
        "Table 2: low density (5 workers)",
        "Table 3: high density (10 workers)",
    ]
    for n, table in zip((5, 10), tables, strict=True):
        rows = [[c.strip() for c in line.strip("|").split("|")] for line in table.splitlines()]
        rows = [r for r in rows if len(r) == 1 + len(PAPER_COLUMNS)]
        assert rows[0] == ["model", *PAPER_COLUMNS]
        ours = evaluate_policy("orca", n, 4)[1]
        cells = ["—" if ours[k] is None else f"{ours[k]:.2f}" for k in PAPER_COLUMNS]
        assert rows[1] == ["---"] * len(rows[0]) and rows[2] == ["**ORCA** (ours)", *cells]
        assert [r[0] for r in rows[3:]] == [f"{m} (paper)" for m in paper_tables()[n]]


def _fake_run(path, seed, reward="casn", success=(1.0, 0.9), returns=(0.1, 0.2, 0.3)):
    """A run directory as ``casn train`` leaves it, enough for ``casn compare``: its
    config, its evaluation at 5 and 10 workers (4 cases) and its episode log."""
    import json

    from casn_marl.metrics import SUMMARY_KEYS

    path.mkdir()
    cfg = {"algo": f"{'casn-' if reward == 'casn' else ''}trpo", "reward": reward, "seed": seed}
    (path / "config.json").write_text(json.dumps(cfg))
    ev = {}
    for n, s in zip(("5", "10"), success, strict=True):
        ev[n] = {k: 0.0 for k in SUMMARY_KEYS}
        ev[n].update(success_rate=s, collision_rate=1 - s, episodes=4)
    (path / "eval.json").write_text(json.dumps(ev))
    lines = ["episode,discounted_return"] + [f"{i},{r}" for i, r in enumerate(returns)]
    (path / "episodes.csv").write_text("\n".join(lines) + "\n")
    return str(path)


def test_compare_makes_one_row_of_the_seeds_of_a_run_with_their_range(tmp_path):
    """Runs that differ only in their seed are one row: the mean, then the lowest and
    highest seed; a run trained otherwise keeps a row of its own; the JSON keeps every
    seed and the training curves get drawn (the band of the seeds)."""
    import json

    from casn_marl.compare import PAPER_COLUMNS, compare, seed_groups

    a = _fake_run(tmp_path / "a", 1, success=(1.0, 0.96))
    b = _fake_run(tmp_path / "b", 2, success=(0.98, 0.90), returns=(0.0, 0.1))
    c = _fake_run(tmp_path / "c", 1, reward="uniform", success=(0.5, 0.25))
    assert seed_groups(["orca", a, c, b]) == [["orca"], [a, b], [c]]
    text = compare([a, c, b, a], episodes=4, out=tmp_path / "out", include_orca=False)
    table3 = text.split("### ")[2]
    rows = {r.split("|")[1].strip(): r.split("|")[2:] for r in table3.splitlines() if "ours" in r}
    assert set(rows) == {"**CASN-TRPO, 2 seeds** (ours)", "**c** (ours)"}
    col = PAPER_COLUMNS.index("success_rate")
    assert rows["**CASN-TRPO, 2 seeds** (ours)"][col].strip() == "0.93 (0.90–0.96)"
    assert rows["**c** (ours)"][col].strip() == "0.25"
    data = json.loads((tmp_path / "out" / "compare.json").read_text())
    group = data["CASN-TRPO, 2 seeds"]
    assert group["10"]["success_rate"] == pytest.approx(0.93)
    assert group["10"]["seed_range"]["success_rate"] == [0.90, 0.96]
    assert {k: v["10"]["success_rate"] for k, v in group["per_seed"].items()} == {
        "a": 0.96,
        "b": 0.90,
    }
    assert (tmp_path / "out" / "reward_curves.png").stat().st_size > 0


def _toward_the_first(attr: str):
    """A continuous robot policy that drives at 1 m/s toward slot 0 of ``attr``."""

    def act(world):
        d = getattr(world, attr)[:, 0] - world.robot_position
        return d / d.norm(dim=-1, keepdim=True).clamp_min(1e-6)

    return act


@pytest.mark.parametrize(
    "layout, attr, hit",
    [("site", "equipment_position", "equipment"), ("corridor", None, "obstacle")],
)
def test_episode_records_split_the_collisions_and_keep_the_equipment_zone(layout, attr, hit):
    """Each per-episode record (``casn evaluate --per-episode``) says what a collision hit,
    as the episode entries do, and on a site with vehicles the equipment zone's sums."""
    from casn_marl.evaluation import episode_records
    from casn_marl.metrics import COLLISION_KEYS, EQUIPMENT_EPISODE_KEYS

    west = lambda w: torch.tensor([-1.0, 0.0]).expand(w.batch_size, 2)  # into the wall
    act = west if attr is None else _toward_the_first(attr)
    res = evaluate(act, n_humans=0, episodes=4, layout=layout, robot_action="continuous")
    records = episode_records(res.episodes)
    assert [r["outcome"] for r in records] == ["collision"] * 4
    for r, b in zip(records, range(4), strict=True):
        assert {k: r[k] for k in COLLISION_KEYS} == {
            k: bool(res.episodes[k][b]) for k in COLLISION_KEYS
        }
        assert r[f"collision_{hit}"] and sum(r[k] for k in COLLISION_KEYS) == 1
    equipment = layout == "site"
    assert all((k in records[0]) == equipment for k in EQUIPMENT_EPISODE_KEYS)
    if equipment:
        steps = res.episodes["violation_steps_equipment"].reshape(-1).tolist()
        assert [r["violation_steps_equipment"] for r in records] == steps
        assert sum(steps) > 0  # the robot drove into a vehicle's zone first
    # The open world's records say no collision hit any of the three.
    still = evaluate(lambda w: torch.zeros(w.batch_size, 2), n_humans=0, episodes=2,
                     robot_action="continuous")  # fmt: skip
    assert all(not r[k] for r in episode_records(still.episodes) for k in COLLISION_KEYS)
