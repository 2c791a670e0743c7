"""Trainers: each learner runs a few iterations; resume equals an uninterrupted run; CLI."""

import json

import pytest
import torch

from casn_marl.metrics import SUMMARY_KEYS
from casn_marl.training.config import RunConfig
from casn_marl.training.run import train

TINY = dict(
    curriculum=None,
    n_humans=3,
    max_humans=4,
    num_envs=4,
    frames_per_batch=32,
    batch_size=16,
    optim_steps_per_batch=2,
    human_policy="linear",
    eps_decay_episodes=10,
    target_update_episodes=2,
    checkpoint_every=1,
    buffer_size=1000,
    episodes=10_000,
    value_epochs=1,
    ppo_epochs=1,
    world={"time_limit": 3.0, "timeout_margin": 0.0},
)


def _params(parts):
    return torch.cat([p.detach().flatten() for p in parts["loss"].parameters()])


@pytest.mark.parametrize("algo", ["casn-dqn-q", "dqn-q"])
def test_learner_trains_and_logs_the_metrics(algo, tmp_path):
    run = RunConfig(algo=algo, frames=32 * 6, **TINY)
    before = None

    parts = train(run, tmp_path / algo, progress=False)
    after = _params(parts)
    assert torch.isfinite(after).all()
    fresh = train(RunConfig(algo=algo, frames=32, **TINY), tmp_path / "fresh", progress=False)
    before = _params(fresh)
    assert not torch.equal(before, after)  # it learned something
    log = parts["trainer"]._log_dict
    assert any(k.startswith("loss") for k in log)
    assert "episodes" in log
    # The per-zone metrics reach the logs from the collected TensorDicts' episode entries.
    rows = (tmp_path / algo / "episodes.csv").read_text().splitlines()
    assert rows[0].startswith("episode,wall_s,stage,n_humans,success")
    assert len(rows) > 1
    assert (tmp_path / algo / "policy.pt").exists()
    assert json.loads((tmp_path / algo / "config.json").read_text())["algo"] == algo


def test_resume_gives_the_same_next_update(tmp_path):
    straight = train(
        RunConfig(algo="casn-dqn-q", frames=32 * 3, **TINY), tmp_path / "a", progress=False
    )
    train(RunConfig(algo="casn-dqn-q", frames=32 * 2, **TINY), tmp_path / "b", progress=False)
    resumed = train(None, tmp_path / "b", resume=True, progress=False, frames=32 * 3)
    assert torch.equal(_params(straight), _params(resumed))
    assert resumed["episode_log"].episodes == straight["episode_log"].episodes


def test_checkpoints_load_safely(tmp_path):
    train(RunConfig(algo="casn-dqn-q", frames=32, **TINY), tmp_path / "r", progress=False)
    # weights_only=True refuses anything but tensors and plain containers.
    state = torch.load(tmp_path / "r" / "checkpoint" / "state.pt", weights_only=True)
    assert {"loss", "optimizer", "env", "rng", "hooks"} <= set(state)
    blob = torch.load(tmp_path / "r" / "policy.pt", weights_only=True)
    assert blob["algo"] == "casn-dqn-q"
    # A Q head acts in the goal frame, and evaluation rebuilds the world that way.
    assert blob["action_frame"] == "goal"
    from casn_marl.policies import resolve_policy

    assert resolve_policy(str(tmp_path / "r")).world_config()["action_frame"] == "goal"
    # Policies saved before action_frame existed meant CrowdNav's world frame.
    old = tmp_path / "old.pt"
    torch.save({k: v for k, v in blob.items() if k != "action_frame"}, old)
    assert resolve_policy(str(old)).world_config()["action_frame"] == "world"


def test_cli_set_reads_toml_values():
    from casn_marl.cli import _parse_sets

    assert _parse_sets(["eps_decay_episodes=1500", "tau=0.05", "double_dqn=false", "x=orca"]) == {
        "eps_decay_episodes": 1500,
        "tau": 0.05,
        "double_dqn": False,
        "x": "orca",
    }
    with pytest.raises(SystemExit, match="KEY=VALUE"):
        _parse_sets(["eps_decay_episodes"])
    with pytest.raises(ValueError, match="unknown run option"):
        RunConfig.from_file(None, **_parse_sets(["eps_decay=3"]))


def test_cli_evaluate_writes_exactly_the_summary_keys(tmp_path):
    from casn_marl.cli import main

    out = tmp_path / "orca.json"
    assert (
        main(
            [
                "evaluate",
                "--policy",
                "orca",
                "--n-humans",
                "5",
                "--episodes",
                "6",
                "--json",
                str(out),
            ]
        )
        == 0
    )
    data = json.loads(out.read_text())
    assert tuple(data) == SUMMARY_KEYS and data["episodes"] == 6


def test_cli_evaluates_a_trained_run(tmp_path, capsys):
    from casn_marl.cli import main

    train(RunConfig(algo="casn-dqn-q", frames=32, **TINY), tmp_path / "r", progress=False)
    assert (
        main(
            [
                "evaluate",
                "--policy",
                str(tmp_path / "r"),
                "--n-humans",
                "3",
                "--episodes",
                "4",
                "--json",
                str(tmp_path / "e.json"),
            ]
        )
        == 0
    )
    assert json.loads((tmp_path / "e.json").read_text())["episodes"] == 4
    assert main(["evaluate", "--policy", "nope/none"]) == 2
    assert "policy" in capsys.readouterr().err


def test_run_config_errors_name_the_key(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("lr = 0.1\nlearning_rat = 3\n")
    with pytest.raises(ValueError, match="learning_rat"):
        RunConfig.from_file(bad)
    with pytest.raises(ValueError, match="algo"):
        RunConfig(algo="a3c")
    with pytest.raises(ValueError, match="frames_per_batch"):
        RunConfig(num_envs=3, frames_per_batch=32)


def test_shipped_pretrained_policies_load_and_act():
    from casn_marl.evaluation import evaluate
    from casn_marl.policies import PRETRAINED_DIR, resolve_policy

    shipped = sorted(p.stem for p in PRETRAINED_DIR.glob("*.pt"))
    assert {"sarl", "casn-dqn", "casn-trpo"} <= set(shipped)
    for name in shipped:
        policy = resolve_policy(f"pretrained:{name}")
        res = evaluate(policy, n_humans=5, episodes=3, **policy.world_config())
        assert res.summary["episodes"] == 3
    # The policy head acts in the goal frame it was trained in; the lookahead ones in any.
    assert resolve_policy("pretrained:casn-trpo").world_config()["action_frame"] == "goal"
    with pytest.raises(ValueError, match="pretrained"):
        resolve_policy("pretrained:nope")


def test_every_algo_has_a_trainer_file_and_the_paper_dqn_is_value_based():
    from casn_marl.cli import _default_config
    from casn_marl.training.config import ALGORITHMS, TRAINER_CONFIGS

    assert set(TRAINER_CONFIGS) == set(ALGORITHMS)
    for algo in ALGORITHMS:
        path = _default_config(algo)
        assert path is not None and path.name == f"{TRAINER_CONFIGS[algo]}.toml", algo
        run = RunConfig.from_file(path, algo=algo)
        assert (run.learner, run.reward) == ALGORITHMS[algo]
    # The paper's DQN rows: CrowdNav's value network with lookahead, per-type or uniform zones.
    assert ALGORITHMS["casn-dqn"] == ("sarl", "casn") and ALGORITHMS["dqn"] == ("sarl", "uniform")
    assert ALGORITHMS["casn-dqn-q"] == ("dqn", "casn")
    paper = RunConfig.from_file(_default_config("casn-dqn"), algo="casn-dqn")
    assert paper.curriculum == "curricula/density_5_to_10.toml"
    assert (paper.episodes, paper.batch_size, paper.lr, paper.gamma) == (10_000, 100, 1e-3, 0.9)
    assert (paper.eps_start, paper.eps_end, paper.eps_decay_episodes) == (0.5, 0.1, 5000)
