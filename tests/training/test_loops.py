"""The four training loops: they run, log the paper's metrics, resume exactly; the CLI."""

import json
import math

import pytest
import torch
from tiny_runs import TINY_BATCH, tiny_config
from torch.distributions import kl_divergence
from torchrl.envs.utils import ExplorationType, set_exploration_type

from casn_marl.metrics import SUMMARY_KEYS
from casn_marl.robot_policies import load_policy
from casn_marl.training import train
from casn_marl.training.config import ALGORITHMS, ConfigError, load_config, parse_overrides

ALGOS = ["casn-ppo", "casn-trpo", "casn-dqn", "casn-dqn-q"]


def _flat(module):
    return torch.cat([p.detach().flatten() for p in module.parameters()])


def _trainable(result):
    """Every trained parameter of a run (critic included)."""
    parts = [result.actor, result.parts.get("critic")]
    return torch.cat([_flat(m) for m in parts if m is not None])


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """One 3-batch run per algorithm, shared by the tests that only read it."""
    runs = {}

    def get(algo):
        if algo not in runs:
            out = tmp_path_factory.mktemp(algo) / "run"
            runs[algo] = train(tiny_config(algo, frames=TINY_BATCH * 3), out, progress=False), out
        return runs[algo]

    return get


@pytest.mark.parametrize("algo", ALGOS)
def test_loop_trains_and_logs_the_metrics(algo, trained, tmp_path):
    result, out = trained(algo)
    fresh = train(tiny_config(algo, frames=TINY_BATCH), tmp_path / "fresh", progress=False)
    after = _trainable(result)
    assert torch.isfinite(after).all()
    assert not torch.equal(_trainable(fresh), after)  # it learned something
    assert result.frames == TINY_BATCH * 3
    # The per-zone metrics reach episodes.csv and TorchRL's CSV logs from the TensorDicts.
    rows = (out / "episodes.csv").read_text().splitlines()
    assert rows[0].startswith("episode,wall_s,stage,n_humans,episode_seed,success")
    assert len(rows) == 1 + result.episodes and result.episodes > 0
    scalars = {p.stem for p in (out / "logs").rglob("*.csv")}
    assert {"episodes", "frames", "success_rate", "violation_freq_large"} <= scalars, scalars
    for p in (out / "logs").rglob("*.csv"):
        for line in p.read_text().splitlines():
            assert math.isfinite(float(line.split(",")[-1])), (p, line)
    assert json.loads((out / "config.json").read_text())["algo"] == algo
    assert sorted(p.name for p in out.iterdir()) == [
        "checkpoint.pt",
        "config.json",
        "episodes.csv",
        "logs",
        "policy.pt",
    ]


@pytest.mark.parametrize("algo", ALGOS)
def test_resume_gives_the_same_next_update(algo, trained, tmp_path):
    straight, out = trained(algo)
    train(tiny_config(algo, frames=TINY_BATCH * 2), tmp_path / "b", progress=False)
    resumed = train(None, tmp_path / "b", resume=True, progress=False, frames=TINY_BATCH * 3)
    assert torch.equal(_trainable(straight), _trainable(resumed))
    assert resumed.episodes == straight.episodes and resumed.frames == straight.frames

    def rows(path):  # every column but the wall time
        return [r.split(",")[:1] + r.split(",")[2:] for r in path.read_text().splitlines()]

    assert rows(out / "episodes.csv") == rows(tmp_path / "b" / "episodes.csv")


def test_trpo_step_stays_in_the_trust_region(tmp_path):
    """KL(old || new) measured outside the updater, on real CASNEnv batches."""
    from casn_marl.training.trpo import TRPO

    cfg = tiny_config("casn-trpo", frames=TINY_BATCH * 3, **{"loss.max_kl": 0.002})
    kls, original = [], TRPO.update

    def update(self, batch):
        with torch.no_grad():
            old = self.actor.get_dist(batch.reshape(-1)).logits.clone()
        logs = original(self, batch)
        with torch.no_grad():
            new = self.actor.get_dist(batch.reshape(-1))
            kl = kl_divergence(torch.distributions.Categorical(logits=old), new).mean()
        kls.append((float(kl), float(logs["kl"])))
        return logs

    TRPO.update = update
    try:
        train(cfg, tmp_path / "r", progress=False)
    finally:
        TRPO.update = original
    assert len(kls) == 3
    assert all(measured <= 0.002 + 1e-6 for measured, _ in kls), kls
    assert max(m for m, _ in kls) > 0  # the policy did move
    torch.testing.assert_close(torch.tensor([a for a, _ in kls]), torch.tensor([b for _, b in kls]))


@pytest.mark.parametrize("algo", ["casn-ppo", "casn-trpo", "casn-dqn-q"])
def test_saved_policy_is_the_trained_greedy_actor(algo, trained):
    result, out = trained(algo)
    actor, meta = load_policy(out / "policy.pt")
    assert meta["learner"] == ALGORITHMS[algo][0] and meta["action_frame"] == "goal"
    env = result.env
    td = env.reset()
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        action = actor(td.clone()).get(("robot", "action"))
        expected = result.actor(td.clone()).get(("robot", "action"))
    assert action.shape == (4, 1) and action.dtype == torch.int64
    assert torch.equal(action, expected)


@pytest.mark.parametrize("algo", ["casn-ppo", "casn-trpo"])
def test_warm_start_clones_orca_into_policy_and_value(algo):
    from casn_marl.models import make_actor_critic
    from casn_marl.training.envs import make_env
    from casn_marl.training.imitation import warm_start_policy
    from casn_marl.world import worker_row_dim

    for fit_value in (True, False):
        changes = {"imitation.episodes": 4, "imitation.epochs": 1, "imitation.fit_value": fit_value}
        cfg = tiny_config(algo, **changes)
        env = make_env(cfg)
        torch.manual_seed(0)
        actor, value = make_actor_critic(
            env.full_action_spec_unbatched, worker_dim=worker_row_dim(True)
        )
        before = (_flat(actor), _flat(value))
        history = warm_start_policy(cfg, actor, value)
        assert len(history) == 1 and math.isfinite(history[0])
        assert not torch.equal(before[0], _flat(actor))  # the policy is cloned
        assert torch.equal(before[1], _flat(value)) is not fit_value  # the critic if asked
        assert all(p.grad is None for p in (*actor.parameters(), *value.parameters()))


# -- configuration ------------------------------------------------------------------------------
def test_every_algo_reads_its_learners_file():
    from casn_marl.cli import _default_config

    for algo, (learner, reward) in ALGORITHMS.items():
        path = _default_config(algo)
        assert path.name == f"{learner}.toml", algo
        cfg = load_config(path, {"learner": learner, "algo": algo})
        assert (cfg.learner, cfg.reward, cfg.algo) == (learner, reward, algo)
        assert cfg.collector.num_envs >= 1024  # batched by default
    # The paper's DQN rows: CrowdNav's value network with lookahead, per-type or uniform.
    assert ALGORITHMS["casn-dqn"] == ("value", "casn") and ALGORITHMS["dqn"] == ("value", "uniform")
    paper = load_config(_default_config("casn-dqn"))
    assert paper.env.curriculum == "curricula/density_5_to_10.toml"
    assert (paper.episodes, paper.optim.lr, paper.gamma) == (10_000, 1e-3, 0.9)
    assert (paper.optim.eps_start, paper.optim.eps_end, paper.optim.eps_decay_episodes) == (
        0.5,
        0.1,
        5000,
    )


def test_config_errors_name_the_file_and_field(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text('learner = "ppo"\n[optim]\nlearning_rat = 3\n')
    with pytest.raises(ConfigError, match=r"bad.toml: optim.learning_rat: unknown key"):
        load_config(bad)
    cases = {
        "optim.lr": (-1, "optim.lr"),
        "optim.epochs": ("fast", "optim.epochs"),
        "gamma": (float("inf"), "gamma"),
        "frames": (-1, "frames"),
        "episodes": (True, "episodes"),
        "loss.clip_epsilon": (0, "loss.clip_epsilon"),
        "collector.num_envs": (0, "collector.num_envs"),
        "imitation.success_only": ("yes", "imitation.success_only"),
        "env.action_frame": ("robot", "env.action_frame"),
    }
    for key, (value, name) in cases.items():
        with pytest.raises(ConfigError, match=rf"ppo.toml: {name}:"):
            load_config("trainers/ppo.toml", {key: value})
    with pytest.raises(ConfigError, match="optim.batch_size: 1000 exceeds buffer_size"):
        load_config("trainers/value.toml", {"optim.batch_size": 1000, "optim.buffer_size": 10})
    with pytest.raises(ConfigError, match="not 'trpo'"):
        load_config("trainers/ppo.toml", {"learner": "trpo"})
    with pytest.raises(ConfigError, match="not a file"):
        load_config(tmp_path)


def test_num_envs_alone_always_works():
    cfg = load_config("trainers/value.toml", {"collector.num_envs": 1000})
    assert cfg.collector.frames % 1000 == 0 and cfg.collector.frames >= 4096


#: docs/results.md's 10-worker CASN-DQN recipe as flags on trainers/value.toml.
AT10_RECIPE = {
    "env.curriculum": "none",
    "env.n_humans": 10,
    "optim.optimizer": "adam",
    "optim.lr": 0.0003,
    "optim.eps_start": 0.1,
    "imitation.epochs": 10,
    "loss.drop_timeouts": False,
    "loss.timeout_target": "zero",
    "loss.compile_lookahead": True,
}


def test_value_at10_is_value_toml_with_the_recipe():
    """trainers/value_at10.toml trains what the documented flags on value.toml train, and
    only those differ from value.toml."""
    at10 = load_config("trainers/value_at10.toml")
    assert at10 == load_config("trainers/value.toml", AT10_RECIPE)
    assert (at10.learner, at10.reward, at10.env.curriculum) == ("value", "casn", None)
    for key, value in AT10_RECIPE.items():
        section, field = key.split(".")
        default = getattr(getattr(load_config("trainers/value.toml"), section), field)
        assert default != (None if value == "none" else value), key


def test_one_discount_reaches_the_env():
    from casn_marl.training.envs import make_env

    cfg = tiny_config("casn-ppo", gamma=0.5)
    assert make_env(cfg).config.gamma == 0.5
    assert cfg.step_gamma == pytest.approx(0.5**0.25)


def _step_gammas(result) -> list[float]:
    """The per-step discounts a finished run's learner used (GAE's, or the TD target's)."""
    parts = result.parts
    if "gae" in parts:  # PPO: the GAE it runs, and its loss's own estimator
        estimators = [parts["gae"], parts["loss"]._value_estimator]
    elif "trpo" in parts:
        estimators = [parts["trpo"].gae]
    else:  # model-free DQN: DQNLoss's TD(0) estimator
        estimators = [parts["loss"]._value_estimator]
    return [float(e.gamma) for e in estimators]


@pytest.mark.parametrize("algo", ["casn-ppo", "casn-trpo", "casn-dqn-q"])
def test_the_learners_discount_follows_time_step_and_v_pref(algo, tmp_path):
    """CrowdNav's per-step discount is gamma ** (time_step * robot_v_pref) of the world the
    env runs, not of the default 0.25 s at 1 m/s."""
    default = train(tiny_config(algo, frames=TINY_BATCH), tmp_path / "a", progress=False)
    assert _step_gammas(default) == pytest.approx([0.9**0.25] * len(_step_gammas(default)))
    world = {"time_limit": 3.0, "timeout_margin": 0.0, "time_step": 0.1, "robot_v_pref": 0.5}
    cfg = tiny_config(algo, frames=TINY_BATCH, **{"env.world": world})
    assert cfg.step_gamma == pytest.approx(0.9 ** (0.1 * 0.5))
    result = train(cfg, tmp_path / "b", progress=False)
    assert result.env.config.time_step == 0.1 and result.env.config.robot_v_pref == 0.5
    gammas = _step_gammas(result)
    assert gammas == pytest.approx([0.9 ** (0.1 * 0.5)] * len(gammas), rel=1e-6)


def test_set_time_step_changes_the_discount():
    cfg = load_config("trainers/trpo.toml", parse_overrides(["env.world.time_step=0.1"]))
    assert cfg.step_gamma == pytest.approx(cfg.gamma**0.1)


def test_the_dqn_optimizer_is_the_one_asked_for(tmp_path):
    from casn_marl.checkpoint import load_checkpoint, save_checkpoint

    def optim_of(run):
        return load_checkpoint(run / "checkpoint.pt")["optim"]

    adam = tiny_config("casn-dqn-q", frames=TINY_BATCH)
    assert adam.optim.optimizer == "adam"  # what dqn.toml always ran
    train(adam, tmp_path / "adam", progress=False)
    state = optim_of(tmp_path / "adam")
    assert "betas" in state["param_groups"][0] and "momentum" not in state["param_groups"][0]

    sgd = {"optim.optimizer": "sgd", "optim.momentum": 0.5, "optim.lr": 0.01}
    train(tiny_config("casn-dqn-q", frames=TINY_BATCH, **sgd), tmp_path / "sgd", progress=False)
    group = optim_of(tmp_path / "sgd")["param_groups"][0]
    assert (group["momentum"], group["lr"]) == (0.5, 0.01) and "betas" not in group

    # A checkpoint from before: its config said "sgd" (the old default) while Adam ran.
    path = tmp_path / "adam" / "checkpoint.pt"
    old = load_checkpoint(path)
    del old["optimizer"]
    config = json.loads(old["config"])
    config["optim"]["optimizer"] = "sgd"
    old["config"] = json.dumps(config)
    save_checkpoint(path, old)
    resumed = train(None, tmp_path / "adam", resume=True, progress=False, frames=TINY_BATCH * 2)
    assert resumed.cfg.optim.optimizer == "adam"
    assert "betas" in optim_of(tmp_path / "adam")["param_groups"][0]


def test_set_reads_toml_values():
    assert parse_overrides(["optim.lr=1e-4", "loss.double_dqn=false", "env.human_policy=orca"]) == {
        "optim.lr": 1e-4,
        "loss.double_dqn": False,
        "env.human_policy": "orca",
    }
    with pytest.raises(ConfigError, match="KEY=VALUE"):
        parse_overrides(["optim.lr"])


# -- the command line ---------------------------------------------------------------------------
def test_cli_trains_evaluates_and_resumes(tmp_path, capsys):
    from casn_marl.cli import main

    out = tmp_path / "r"
    args = [
        "train", "--algo", "casn-ppo", "--curriculum", "none", "--n-humans", "3",
        "--max-humans", "4", "--frames", "64", "--num-envs", "4", "--imitation-episodes", "0",
        "--eval-episodes", "3", "--threads", "1", "--quiet", "--out", str(out),
        "--set", "collector.frames_per_batch=32", "--set", "optim.minibatch_size=16",
        "--set", "env.human_policy=linear", "--set", "eval.n_humans=[3]",
    ]  # fmt: skip
    assert main(args) == 0
    printed = capsys.readouterr().out
    assert "trained" in printed and "| **r** (3 workers) |" in printed
    assert json.loads((out / "eval.json").read_text())["3"]["episodes"] == 3
    # The same --out again refuses instead of appending to the old log.
    assert main(args) == 2
    assert "--resume" in capsys.readouterr().err
    assert (
        main(["train", "--resume", str(out), "--frames", "96", "--quiet", "--eval-episodes", "0"])
        == 0
    )
    assert "96 frames" in capsys.readouterr().out


def test_cli_user_errors_are_one_line(tmp_path, capsys):
    from casn_marl.cli import main

    for argv, needle in [
        (["train", "--set", "optim.lr=fast", "--algo", "casn-ppo"], "optim.lr"),
        (["train", "--config", str(tmp_path)], "not a file"),
        (["train", "--threads", "0"], "--threads"),
        (["train", "--resume", str(tmp_path / "none")], "no checkpoint"),
        (["train", "--curriculum", str(tmp_path), "--out", str(tmp_path / "o")], "env.curriculum"),
        (["train", "--episodes", "0", "--out", str(tmp_path / "o")], "episodes"),
        (["evaluate", "--policy", "nope/none"], "policy"),
        (["evaluate", "--cases", "0"], "--cases"),
        (["evaluate", "--n-humans", "0"], "--n-humans"),
        (["evaluate", "--first-seed", str(2**63 - 1)], "--first-seed"),
    ]:
        assert main(argv) == 2, argv
        err = capsys.readouterr().err
        assert needle in err and "Traceback" not in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "o").exists()  # a failed start leaves no run directory behind


def test_bad_policy_files_are_named(tmp_path):
    from casn_marl.checkpoint import load_checkpoint, save_checkpoint
    from casn_marl.robot_policies import load_policy

    cfg = tiny_config("casn-ppo", frames=TINY_BATCH)
    train(cfg, tmp_path / "r", progress=False)
    blob = load_checkpoint(tmp_path / "r" / "policy.pt")
    cases = {
        "truncated": (tmp_path / "r" / "policy.pt").read_bytes()[:100],
        "random": bytes(range(256)) * 4,
        "empty": b"",
    }
    for name, data in cases.items():
        (tmp_path / f"{name}.pt").write_bytes(data)
        with pytest.raises(ValueError, match=f"{name}.pt: not a casn-marl policy file"):
            load_policy(tmp_path / f"{name}.pt")
    save_checkpoint(tmp_path / "learner.pt", dict(blob, learner="a3c"))
    with pytest.raises(ValueError, match="unknown learner 'a3c'"):
        load_policy(tmp_path / "learner.pt")
    nan = {k: torch.full_like(v, float("nan")) for k, v in blob["state_dict"].items()}
    save_checkpoint(tmp_path / "nan.pt", dict(blob, state_dict=nan))
    with pytest.raises(ValueError, match="NaN or inf"):
        load_policy(tmp_path / "nan.pt")


def test_cli_evaluate_writes_exactly_the_summary_keys(tmp_path):
    from casn_marl.cli import main

    out = tmp_path / "orca.json"
    argv = [
        "evaluate",
        "--policy",
        "orca",
        "--n-humans",
        "5",
        "--cases",
        "6",
        "--json",
        str(out),
    ]
    assert main(argv) == 0
    data = json.loads(out.read_text())
    assert tuple(data) == SUMMARY_KEYS and data["episodes"] == 6


def test_shipped_pretrained_policies_load_and_act():
    from casn_marl.evaluation import evaluate
    from casn_marl.robot_policies import PRETRAINED_DIR, resolve_policy

    shipped = sorted(p.stem for p in PRETRAINED_DIR.glob("*.pt"))
    assert {"sarl", "casn-dqn", "casn-trpo", "dqn", "casn-20"} <= set(shipped)
    for name in shipped:
        policy = resolve_policy(f"pretrained:{name}")
        res = evaluate(policy, n_humans=5, episodes=3, **policy.world_config())
        assert res.summary["episodes"] == 3
    assert resolve_policy("pretrained:casn-trpo").world_config()["action_frame"] == "goal"
    with pytest.raises(ValueError, match="pretrained"):
        resolve_policy("pretrained:nope")


def test_beside_paper_adds_the_papers_row_of_the_same_algorithm():
    from casn_marl.compare import beside_paper, paper_tables

    ours = {k: 0.5 for k in SUMMARY_KEYS}
    table = beside_paper("run", "casn-trpo", {10: ours, 3: ours})
    paper = paper_tables()[10]["CASN-TRPO"]
    assert f"| CASN-TRPO (paper, 10 workers) | {paper['avg_duration_s']:.2f} |" in table
    assert "| **run** (3 workers) | 0.50 |" in table and "paper, 3 workers" not in table


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
@pytest.mark.parametrize("algo", ALGOS)
def test_cuda_is_a_flag_away(algo, tmp_path):
    cfg = tiny_config(algo, frames=TINY_BATCH * 2, **{"collector.device": "cuda"})
    result = train(cfg, tmp_path / "r", progress=False)
    assert all(p.device.type == "cuda" for p in result.actor.parameters())
    resumed = train(None, tmp_path / "r", resume=True, progress=False, frames=TINY_BATCH * 3)
    assert resumed.frames == TINY_BATCH * 3


def test_demonstrations_are_exactly_the_episodes_asked_for():
    """ORCA demonstrations: exactly ``episodes`` whole episodes (each env's first one per
    rollout), over several rollouts when there are more episodes than envs."""
    from casn_marl.torchrl import CASNEnv
    from casn_marl.training.imitation import collect_demonstrations

    env = CASNEnv(4, n_humans=2, max_humans=2, seed=5, time_limit=4.0)
    demos = collect_demonstrations(env, 6, gamma=0.9)
    done = demos["next", "done"].reshape(-1)
    assert int(done.sum()) == 6 and bool(done[-1])
    # Monte-Carlo return at an episode's last step is its last reward (success or
    # collision or 0 at a timeout), so it is never above the success reward.
    assert float(demos["robot", "mc_return"].max()) <= env.config.success_reward + 1e-6
    only = collect_demonstrations(env, 6, gamma=0.9, success_only=True)
    assert bool(only["next", "robot", "episode", "success"][only["next", "done"]].all())


def test_casn_reward_uses_the_per_type_discomfort_factor_and_uniform_keeps_crowdnavs():
    """eq. 4's f per type reaches the training env under reward "casn" only; an explicit
    [env.world] discomfort_factor wins; a bad triple names the field."""
    from pathlib import Path

    from casn_marl.training.envs import make_env

    trpo = Path(__file__).resolve().parents[2] / "trainers" / "trpo.toml"
    base = {"collector.num_envs": 2, "env.curriculum": None}
    casn = make_env(load_config(trpo, base))
    assert casn.world.discomfort_factor.tolist() == [0.5, 1.5, 2.5]
    uniform = make_env(load_config(trpo, {**base, "reward": "uniform"}))
    assert uniform.world.discomfort_factor.tolist() == [0.5, 0.5, 0.5]
    explicit = {**base, "env.world": {"discomfort_factor": [1.0, 1.0, 1.0]}}
    assert make_env(load_config(trpo, explicit)).world.discomfort_factor.tolist() == [1.0] * 3
    with pytest.raises(ConfigError, match="env.casn_discomfort_factor"):
        load_config(trpo, {"env.casn_discomfort_factor": [1.0, 2.0]})
    # Every trainer file's factors are the world's default for reward "casn".
    from casn_marl.config import DISCOMFORT_FACTORS

    for path in sorted(trpo.parent.glob("*.toml")):
        factors = tuple(load_config(path).env.casn_discomfort_factor)
        assert factors == DISCOMFORT_FACTORS["casn"], path.name


def test_policies_are_tested_with_the_discomfort_factor_of_their_rows(trained, tmp_path):
    """A new policy file records its world's factor (the lookahead reads it, so the test
    world keeps it); files from before the record keep the 0.5 their published rows were
    measured with, whatever they trained with."""
    from casn_marl.robot_policies import resolve_policy

    _, out = trained("casn-dqn")
    assert resolve_policy(str(out)).trained_world()["discomfort_factor"] == (0.5, 1.5, 2.5)
    shipped = resolve_policy("pretrained:casn-dqn")
    assert shipped.trained_world()["discomfort_factor"] == 0.5
    from casn_marl.checkpoint import load_checkpoint, save_checkpoint

    blob = load_checkpoint(out / "policy.pt")
    del blob["discomfort_factor"]
    save_checkpoint(tmp_path / "old.pt", blob)
    assert resolve_policy(str(tmp_path / "old.pt")).trained_world()["discomfort_factor"] == 0.5


def test_training_never_plays_a_test_or_validation_crowd_and_seeds_keep_apart(trained):
    """Episode seeds of a run: above CrowdNav's validation (0-99) and test (1000-1499)
    cases whatever the run seed (``--seed 1`` used to train on seeds 1, 2, ... and so on
    the test crowds), one block per run seed, per worker, and for the demonstrations."""
    from casn_marl.evaluation import TRAIN_SEED_OFFSET
    from casn_marl.training.config import (
        DEMONSTRATION_STREAM,
        MAX_RUN_SEED,
        MAX_WORKERS,
        episode_seed_base,
    )
    from casn_marl.training.envs import make_env

    for seed in (0, 1, 2):
        td = make_env(tiny_config("casn-ppo", seed=seed)).reset()
        assert int(td["robot", "info", "episode_seed"].min()) >= TRAIN_SEED_OFFSET
    # The logged seeds of a real run.
    result, out = trained("casn-ppo")
    rows = (out / "episodes.csv").read_text().splitlines()[1:]
    seeds = [int(r.split(",")[4]) for r in rows]
    assert min(seeds) >= episode_seed_base(result.cfg.seed) >= TRAIN_SEED_OFFSET
    blocks = [
        episode_seed_base(s, w)
        for s in (0, 1, MAX_RUN_SEED - 1)
        for w in (0, MAX_WORKERS - 1, DEMONSTRATION_STREAM)
    ]
    assert len(set(blocks)) == len(blocks) and max(blocks) < 2**62
    with pytest.raises(ConfigError, match="seed"):
        tiny_config("casn-ppo", seed=MAX_RUN_SEED)


def test_a_policy_trained_among_static_in_activity_workers_is_tested_among_them(tmp_path):
    """``static_in_activity`` is part of the world a policy file asks for (the unknown-type
    experiment's motion cue); files written before it existed ask for moving workers."""
    from casn_marl.checkpoint import load_checkpoint, save_checkpoint
    from casn_marl.models import make_actor_critic
    from casn_marl.robot_policies import resolve_policy, save_policy
    from casn_marl.training.envs import make_env
    from casn_marl.world import worker_row_dim

    world = {"static_in_activity": True, "observe_worker_type": False}
    cfg = tiny_config("casn-ppo", **{"env.world": world})
    env = make_env(cfg)
    actor, _ = make_actor_critic(env.full_action_spec_unbatched, worker_dim=worker_row_dim(False))
    save_policy(tmp_path / "policy.pt", cfg, env, actor)
    wanted = resolve_policy(str(tmp_path)).world_config()
    assert wanted["static_in_activity"] is True and wanted["observe_worker_type"] is False
    blob = load_checkpoint(tmp_path / "policy.pt")
    del blob["static_in_activity"]
    save_checkpoint(tmp_path / "old.pt", blob)
    assert resolve_policy(str(tmp_path / "old.pt")).world_config()["static_in_activity"] is False


@pytest.mark.slow
def test_a_stage_its_scenario_cannot_hold_fails_before_the_run(tmp_path):
    """CrowdNav's 4 m circle cannot place 16 workers under its spacing rule: the run
    refuses at once, naming the stage, and writes nothing (it used to fail when the
    curriculum first reached that stage, 40 minutes in); a 6 m circle holds 20."""
    from casn_marl.training.envs import check_crowds_fit, make_env

    changes = {"env.curriculum": "curricula/density_5_to_20.toml", "env.max_humans": 20}
    cfg = tiny_config("casn-ppo", **changes)
    with pytest.raises(ConfigError, match=r"^env.curriculum: stage 8 \('16 workers'\): n_humans"):
        train(cfg, tmp_path / "run", progress=False)
    assert not (tmp_path / "run").exists()
    wide = tiny_config("casn-ppo", **changes, **{"env.world": {"circle_radius": 6.0}})
    check_crowds_fit(make_env(wide, num_envs=1), eval_counts=(10, 20))


def test_an_evaluation_its_world_cannot_hold_fails_before_the_run(tmp_path):
    """``casn train`` tests the policy at ``eval.n_humans`` after training; 20 workers on
    CrowdNav's 4 m circle used to fail there, after the whole run. Now the run refuses
    first, naming the field, unless the evaluation is skipped."""
    from casn_marl.training.envs import check_crowds_fit, make_env

    cfg = tiny_config(
        "casn-ppo", frames=2 * TINY_BATCH, **{"eval.n_humans": [5, 20], "eval.episodes": 4}
    )
    with pytest.raises(ConfigError, match=r"^eval.n_humans: 20: n_humans: could not place"):
        train(cfg, tmp_path / "run", progress=False)
    assert not (tmp_path / "run").exists()
    with pytest.raises(ConfigError, match="eval.n_humans: 20"):
        train(cfg, tmp_path / "run", progress=False, evaluate=True)
    check_crowds_fit(make_env(cfg, num_envs=1), eval_counts=(5,))  # what evaluate=False checks

    # A run trained without its evaluation, then resumed with it, is checked again.
    train(cfg, tmp_path / "run", progress=False, evaluate=False)
    checkpoint = (tmp_path / "run" / "checkpoint.pt").read_bytes()
    with pytest.raises(ConfigError, match="eval.n_humans: 20"):
        train(
            None,
            tmp_path / "run",
            resume=True,
            frames=3 * TINY_BATCH,
            progress=False,
            evaluate=True,
        )
    assert (tmp_path / "run" / "checkpoint.pt").read_bytes() == checkpoint


def test_a_policy_is_tested_in_the_world_its_run_set(tmp_path):
    """A run's ``env.world`` (here CrowdNav's circle widened to 6 m) is part of the world
    its policy file asks for, so it is evaluated where it was trained."""
    from casn_marl.evaluation import evaluate_policy
    from casn_marl.models import make_actor_critic
    from casn_marl.robot_policies import resolve_policy, save_policy
    from casn_marl.training.envs import make_env
    from casn_marl.world import worker_row_dim

    cfg = tiny_config("casn-ppo", **{"env.world": {"circle_radius": 6.0}})
    env = make_env(cfg)
    actor, _ = make_actor_critic(env.full_action_spec_unbatched, worker_dim=worker_row_dim(True))
    save_policy(tmp_path / "policy.pt", cfg, env, actor)
    assert resolve_policy(str(tmp_path)).trained_world()["circle_radius"] == 6.0
    results = []
    evaluate_policy(str(tmp_path), 20, 4, result=results)  # 20 workers fit 6 m, not 4 m
    assert results[0].summary["episodes"] == 4
    with pytest.raises(ValueError, match="could not place"):
        evaluate_policy("pretrained:casn-trpo", 20, 4)
