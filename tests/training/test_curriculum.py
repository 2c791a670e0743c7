"""Density curricula: the TOML schema, its validation, draws, promotion and state."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch
from tensordict import TensorDict

from casn_marl.curriculum import DensityCurriculum, EpisodeWindow, Stage
from casn_marl.metrics import summarize
from casn_marl.shipped import DATA_DIR
from casn_marl.torchrl import CASNEnv

CURRICULA = DATA_DIR / "curricula"


def _batch(success, stage=0, replay=False, frames_per_episode=10) -> TensorDict:
    """A fake collected batch ``[E, T]``: one episode per row, ending at its last step."""
    success = torch.as_tensor(success, dtype=torch.bool)
    e, t = success.shape[0], frames_per_episode
    done = torch.zeros(e, t, 1, dtype=torch.bool)
    done[:, -1] = True
    zeros = lambda *s, dtype=torch.float32: torch.zeros(e, t, 1, *s, dtype=dtype)
    episode = {
        "success": zeros(dtype=torch.bool),
        "collision": zeros(dtype=torch.bool),
        "timeout": zeros(dtype=torch.bool),
        "nav_time": zeros(),
        "steps": zeros(dtype=torch.int64),
        "violation_steps": zeros(3, dtype=torch.int64),
        "violation_separation_sum": zeros(3),
        "discounted_return": zeros(),
    }
    episode["success"][:, -1, 0] = success
    episode["collision"][:, -1, 0] = ~success
    episode["steps"][:, -1, 0] = t
    episode["nav_time"][:, -1, 0] = t * 0.25
    cur = {
        "stage": torch.full((e, t), stage),
        "n_humans": torch.full((e, t), 5),
        "replay": torch.full((e, t), replay),
    }
    return TensorDict(
        {
            "curriculum": dict(cur),
            "next": {
                "done": done,
                "robot": TensorDict({"episode": episode}, batch_size=[e, t, 1]),
                "curriculum": dict(cur),
            },
        },
        batch_size=[e, t],
    )


def _write(tmp_path, text: str, name: str = "c.toml") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


# -- the shipped files --------------------------------------------------------------------------
def test_shipped_curricula():
    density = DensityCurriculum.from_file(CURRICULA / "density_5_to_10.toml", max_humans=10)
    assert [s.counts for s in density.stages] == [(n,) for n in range(5, 11)]
    first = density.stages[0]
    assert first.window == 500 and first.max_frames == 2_000_000 and first.replay == 0.2
    assert {str(r) for r in first.promote} == {"success_rate >= 0.9", "collision_rate <= 0.05"}
    for name, n in (("fixed_5", 5), ("fixed_10", 10)):
        fixed = DensityCurriculum.from_file(CURRICULA / f"{name}.toml", max_humans=10)
        assert len(fixed.stages) == 1 and fixed.current.counts == (n,)
    with pytest.raises(
        ValueError, match=r"density_5_to_10\.toml: stage 3 .*n_humans.*max_humans=7"
    ):
        DensityCurriculum.from_file(CURRICULA / "density_5_to_10.toml", max_humans=7)


# -- validation ---------------------------------------------------------------------------------
STAGE = "[[stage]]\nn_humans = 5\nmax_frames = 10\n"


@pytest.mark.parametrize(
    "text, where",
    [
        ("colour = 1\n" + STAGE, r"colour: unknown key"),
        ("name = 'x'\n", r"stage: expected at least one"),
        ("stage = []\n", r"stage: expected at least one"),
        (
            STAGE + "[[stage]]\nn_humans = 5\nspeed = 2\n",
            r"stage 1 \('stage 1'\): speed: unknown key",
        ),
        (
            STAGE + "[[stage]]\nname = 'big'\nn_humans = 12\n",
            r"stage 1 \('big'\): n_humans: 12 exceeds max_humans=10",
        ),
        (
            "[[stage]]\nn_humans = 5\npromote = { succes_rate = '>= 0.9' }\n",
            r"stage 0 \('stage 0'\): promote\.succes_rate: unknown metric",
        ),
        (
            "[[stage]]\nn_humans = 5\npromote = { success_rate = 'at least 0.9' }\n",
            r"stage 0 .*promote\.success_rate: expected",
        ),
        (
            "[[stage]]\nn_humans = { counts = [5, 6], weights = [1] }\n",
            r"stage 0 .*n_humans: weights",
        ),
        ("[[stage]]\nn_humans = { min = 7, max = 5 }\n", r"stage 0 .*n_humans: expected integers"),
        (
            "[[stage]]\nn_humans = 5\ntype_mix = { normal = 0.5, welder = 0.5 }\n",
            r"stage 0 .*type_mix\.welder: unknown worker type",
        ),
        ("[[stage]]\nn_humans = 5\nscenario = 'maze'\n", r"stage 0 .*scenario: unknown 'maze'"),
        ("[[stage]]\nn_humans = 5\nreplay = 1.5\n", r"stage 0 .*replay"),
        (
            "[[stage]]\nname = 'a'\nn_humans = 5\nmax_frames = 1\n"
            "[[stage]]\nname = 'b'\nn_humans = 6\nreplay_from = ['a', 'c']\n",
            r"stage 1 \('b'\): replay_from: 'c' is not an earlier stage; those are \['a'\]",
        ),
        (
            "[[stage]]\nname = 'a'\nn_humans = 5\nreplay_from = ['a']\n",
            r"stage 0 \('a'\): replay_from: 'a' is not an earlier stage",
        ),
        (
            "[[stage]]\nn_humans = 5\nmax_frames = 1\n[[stage]]\nn_humans = 6\nreplay_from = []\n",
            r"stage 1 .*replay_from: expected a list of earlier stage names",
        ),
        ("[defaults]\nreplay_from = ['a']\n" + STAGE, r"defaults\.replay_from: unknown key"),
        ("[[stage]]\nn_humans = 5\n" + STAGE, r"stage 0 .*promote: the stage can never end"),
        ("[defaults]\nn_humans = 5\n" + STAGE, r"defaults\.n_humans: unknown key"),
        ("[[stage]]\nname = 'a'\n", r"stage 0 \('a'\): n_humans: missing"),
    ],
)
def test_validation_names_file_stage_and_key(tmp_path, text, where):
    path = _write(tmp_path, text)
    with pytest.raises(ValueError, match=str(path).replace(".", r"\.") + ": " + where):
        DensityCurriculum.from_file(path, max_humans=10)


def test_invalid_toml_names_file(tmp_path):
    path = _write(tmp_path, "[[stage]\n")
    with pytest.raises(ValueError, match=r"c\.toml: invalid TOML"):
        DensityCurriculum.from_file(path)


# -- draws --------------------------------------------------------------------------------------
def test_count_forms_and_deterministic_draws(tmp_path):
    path = _write(
        tmp_path,
        """
[defaults]
max_frames = 1
[[stage]]
n_humans = [2, 4]
[[stage]]
n_humans = { min = 3, max = 5 }
[[stage]]
n_humans = { counts = [1, 9], weights = [3, 1] }
""",
    )
    cur = DensityCurriculum.from_file(path)
    assert [s.counts for s in cur.stages] == [(2, 4), (3, 4, 5), (1, 9)]
    assert cur.stages[2].weights == (0.75, 0.25)
    seeds = torch.arange(4000)
    for stage, expected in (
        (0, {2: 0.5, 4: 0.5}),
        (1, {3: 1 / 3, 4: 1 / 3, 5: 1 / 3}),
        (2, {1: 0.75, 9: 0.25}),
    ):
        cur.set_stage(stage)
        counts, source, replay = cur.draw(seeds)
        assert torch.equal(counts, cur.draw(seeds)[0])  # a pure function of seed and stage
        assert (source == stage).all() and not replay.any()
        for value, share in expected.items():
            assert (counts == value).double().mean() == pytest.approx(share, abs=0.03)


def test_replay_draws_from_earlier_stages():
    cur = DensityCurriculum.from_dict(
        {
            "defaults": {"max_frames": 1, "replay": 0.25},
            "stage": [{"n_humans": 5}, {"n_humans": 6}, {"n_humans": 7}],
        }
    )
    seeds = torch.arange(4000)
    counts, source, replay = cur.draw(seeds)
    assert not replay.any()  # no earlier stage to replay
    cur.set_stage(2)
    counts, source, replay = cur.draw(seeds)
    assert replay.double().mean() == pytest.approx(0.25, abs=0.03)
    assert set(source[replay].tolist()) == {0, 1} and (source[~replay] == 2).all()
    assert torch.equal(counts, source + 5)


def test_replay_from_names_the_stages_a_replay_draws_from():
    stages = [{"name": f"{n} workers", "n_humans": n} for n in (5, 6, 7, 8)]
    stages[3].update(replay=0.6, replay_from=["6 workers", "7 workers"])
    cur = DensityCurriculum.from_dict({"defaults": {"max_frames": 1}, "stage": stages})
    assert cur.stages[3].replay_from == (1, 2)
    cur.set_stage(3)
    seeds = torch.arange(6000)
    counts, source, replay = cur.draw(seeds)
    assert replay.double().mean() == pytest.approx(0.6, abs=0.03)
    # Only the named stages, each half of the replays; the others never.
    assert set(source[replay].tolist()) == {1, 2}
    assert (source[replay] == 1).double().mean() == pytest.approx(0.5, abs=0.03)
    assert (source[~replay] == 3).all() and torch.equal(counts, source + 5)
    assert torch.equal(source, cur.draw(seeds)[1])  # a pure function of seed and stage
    with pytest.raises(ValueError, match=r"stage 1 \('b'\): replay_from: expected earlier"):
        DensityCurriculum(
            [Stage("a", (5,), (1.0,), max_frames=1), Stage("b", (6,), (1.0,), replay_from=(1,))]
        )


def test_stage_type_mix_and_scenario_reach_the_env():
    cur = DensityCurriculum.from_dict(
        {
            "stage": [
                {"n_humans": 4, "type_mix": {"in_activity": 1.0}, "scenario": "square_crossing"}
            ]
        },
        max_humans=6,
    )
    env = CASNEnv(3, max_humans=6, seed=0, human_policy="linear", curriculum=cur)
    td = env.reset()
    workers, mask = (
        td["robot", "observation", "workers"][:, 0],
        td["robot", "observation", "worker_mask"][:, 0],
    )
    assert (mask.sum(-1) == 4).all()
    assert (workers[mask][:, 9] == 1).all()  # the IN_ACTIVITY one-hot column
    assert env.world.config.scenario == "circle_crossing"  # restored after sampling
    # the same crowds as an env built with that scenario and type mix
    direct = CASNEnv(
        3,
        n_humans=4,
        max_humans=6,
        seed=0,
        human_policy="linear",
        scenario="square_crossing",
        type_mix=(0.0, 0.0, 1.0),
    )
    assert (direct.reset()["robot", "observation"] == td["robot", "observation"]).all()


# -- promotion ----------------------------------------------------------------------------------
def _rule_curriculum(min_frames=0, max_frames=None) -> DensityCurriculum:
    first = {
        "name": "five",
        "n_humans": 5,
        "window": 10,
        "min_frames": min_frames,
        "promote": {"success_rate": ">= 0.9", "collision_rate": "<= 0.1"},
    }
    if max_frames is not None:
        first["max_frames"] = max_frames
    return DensityCurriculum.from_dict({"stage": [first, {"n_humans": 10}]}, source="rule")


def test_promotes_only_when_the_rule_holds_over_a_full_window():
    cur = _rule_curriculum()
    assert not cur.update(_batch([True] * 9))  # window not full yet
    assert cur.update(_batch([False]))  # full: 0.9 >= 0.9 and 0.1 <= 0.1, both hold
    assert cur.stage == 1
    cur = _rule_curriculum()
    assert not cur.update(_batch([True] * 5 + [False] * 5))
    assert not cur.update(_batch([True] * 10, stage=1))  # another stage's episodes
    assert not cur.update(_batch([True] * 10, replay=True))  # replays do not count
    assert cur.episodes_in_stage == 10
    assert cur.update(_batch([True] * 10))  # the window's last 10 all succeeded
    assert cur.stage == 1 and cur.history[-1]["reason"] == "rule"
    assert cur.frames_in_stage == 0 and cur.episodes_in_stage == 0
    assert not cur.update(_batch([True] * 50, stage=1))  # the last stage never ends


def test_min_frames_and_max_frames():
    cur = _rule_curriculum(min_frames=300)
    assert not cur.update(_batch([True] * 20))  # 200 frames < 300
    assert cur.update(_batch([True] * 10))
    cur = _rule_curriculum(max_frames=250)
    assert not cur.update(_batch([False] * 20))
    assert cur.update(_batch([False] * 10))  # 300 frames >= 250: forced
    assert cur.history[-1]["reason"] == "max_frames" and cur.history[-1]["total_frames"] == 300


def test_collector_mask_is_honoured():
    cur = _rule_curriculum()
    batch = _batch([True] * 10)
    batch["collector", "mask"] = torch.zeros(batch.shape, dtype=torch.bool)
    assert not cur.update(batch)
    assert cur.frames_in_stage == 0 and cur.episodes_in_stage == 0


# -- state and logs -----------------------------------------------------------------------------
def test_state_dict_round_trip(tmp_path):
    cur = _rule_curriculum(max_frames=10_000)
    cur.update(_batch([True] * 10))
    cur.update(_batch([True, False, True], stage=1))
    cur.update(_batch([True, False, True]))
    path = tmp_path / "cur.pt"
    torch.save(cur.state_dict(), path)
    restored = _rule_curriculum(max_frames=10_000)
    restored.load_state_dict(torch.load(path))
    assert restored.stage == cur.stage == 1
    assert restored.frames_in_stage == cur.frames_in_stage
    assert restored.total_frames == cur.total_frames
    assert restored.history == cur.history
    assert restored.window_summary() == cur.window_summary()
    transient = "curriculum/batch_n_humans"  # a figure of the last batch, not of the state
    assert restored.log_dict() == {k: v for k, v in cur.log_dict().items() if k != transient}
    with pytest.raises(ValueError, match="stages"):
        DensityCurriculum.fixed(5).load_state_dict(cur.state_dict())


def _episodes(success, steps):
    """``len(success)`` finished episodes as CASNEnv reports them (``[n, 1]`` columns)."""
    n = len(success)
    column = lambda values, dtype: torch.tensor(values, dtype=dtype)[:, None]
    return {
        "success": column(success, torch.bool),
        "collision": column([not x for x in success], torch.bool),
        "timeout": torch.zeros(n, 1, dtype=torch.bool),
        "nav_time": column(steps, torch.float32) * 0.25,
        "steps": column(steps, torch.int64),
        "violation_steps": torch.ones(n, 3, dtype=torch.int64),
        "violation_separation_sum": torch.full((n, 3), 0.1),
        "discounted_return": torch.zeros(n, 1),
    }


def test_episode_window_summarises_the_last_episodes():
    window = EpisodeWindow(4)
    assert len(window) == 0 and window.summary() is None
    window.add(_episodes([False, False, True], [10, 20, 30]))
    window.add(_episodes([True, True, False], [40, 50, 60]))
    last = _episodes([True, True, True, False], [30, 40, 50, 60])
    assert len(window) == 4
    assert window.summary() == summarize({k: v.squeeze(-1) for k, v in last.items()})
    assert window.summary()["success_rate"] == 0.75
    # The training log's checkpoints held [E, 1] columns and the return: they load as one.
    restored = EpisodeWindow(4)
    restored.load_state_dict(last)
    assert restored.summary() == window.summary()
    restored.load_state_dict(window.state_dict())
    assert restored.summary() == window.summary()


def test_log_dict():
    cur = _rule_curriculum()
    cur.update(_batch([True] * 4))
    log = cur.log_dict()
    assert log["curriculum/stage"] == 0.0 and log["curriculum/n_humans"] == 5.0
    assert log["curriculum/frames_in_stage"] == 40.0
    assert log["curriculum/window_success_rate"] == 1.0
    assert log["curriculum/batch_n_humans"] == 5.0
    assert all(isinstance(v, float) for v in log.values())


# -- in a training loop -------------------------------------------------------------------------
def test_advance_curriculum_in_a_collector_loop():
    from torchrl.collectors import Collector

    from casn_marl.training.loop import advance_curriculum

    cur = DensityCurriculum.from_dict(
        {"stage": [{"n_humans": 2, "max_frames": 300}, {"n_humans": 6}]}, max_humans=6
    )
    env = CASNEnv(2, max_humans=6, seed=0, human_policy="linear", curriculum=cur)
    collector = Collector(env, None, frames_per_batch=200, total_frames=800)
    stages, counts = [], []
    for batch in collector:
        counts.append(int(batch["curriculum", "n_humans"].max()))
        stages.append(advance_curriculum(env, collector, batch)["curriculum/stage"])
    collector.shutdown()
    # Promoted once 300 frames were collected in stage 0; new episodes then draw 6 workers.
    assert stages == [0.0, 1.0, 1.0, 1.0]
    assert cur.history[0]["reason"] == "max_frames" and cur.history[0]["total_frames"] == 400
    assert counts[0] == 2 and counts[-1] == 6
    state = cur.state_dict()
    other = DensityCurriculum.from_dict(
        {"stage": [{"n_humans": 2, "max_frames": 300}, {"n_humans": 6}]}, max_humans=6
    )
    other.load_state_dict(state)
    assert other.stage == 1 and other.total_frames == 800
