"""Collection beyond one process: ``collector.backend = "multi"`` and ``"ray"``.

Each backend runs a short training through a two-stage curriculum and resumes it: the
workers play disjoint crowds (no ``episode_seed`` twice in ``episodes.csv``, across the
restart too), the trainer's promotion reaches every worker, the resumed workers come back
in the checkpoint's stage, and the run logs what a single-process run logs.
"""

import csv
import datetime

import pytest
import torch
from tiny_runs import TINY_BATCH, tiny_config

from casn_marl.cli import main
from casn_marl.metrics import SUMMARY_KEYS
from casn_marl.training import train
from casn_marl.training.collectors import make_collector
from casn_marl.training.config import WORKER_SEED_STRIDE, ConfigError, episode_seed_base
from casn_marl.training.envs import make_env

# Stage 0 (2 workers) ends after the first batch of 32 frames; stage 1 has 3 workers.
_CURRICULUM = """
name = "two_stages"
[[stage]]
name = "2 workers"
n_humans = 2
max_frames = 32
[[stage]]
name = "3 workers"
n_humans = 3
"""


def _rows(out):
    with open(out / "episodes.csv", newline="") as fh:
        return list(csv.DictReader(fh))


def _scalar_names(out):
    return {p.stem for p in (out / "logs").rglob("*.csv")}


def _train_and_resume(tmp_path, algo, backend, first, total):
    curriculum = tmp_path / "two_stages.toml"
    curriculum.write_text(_CURRICULUM)
    cfg = tiny_config(
        algo,
        episodes=first,
        **{
            "env.curriculum": str(curriculum),
            "env.world.time_limit": 2.0,  # 8-step episodes: stage 0's are over by batch 3
            "collector.backend": backend,
            "collector.workers": 2,
        },
    )
    out = tmp_path / backend
    threads = torch.get_num_threads()  # MultiSyncCollector lowers this process's count
    try:
        head = train(cfg, out, progress=False)
        n_head = len(_rows(out))
        resumed = train(None, out, resume=True, episodes=total, progress=False)
    finally:
        torch.set_num_threads(threads)
    return head, n_head, resumed, out


def _check_run(head, n_head, resumed, out, first, total):
    rows = _rows(out)
    assert n_head == head.episodes >= first
    assert len(rows) == resumed.episodes >= total
    seeds = [int(r["episode_seed"]) for r in rows]
    assert len(set(seeds)) == len(seeds), "a crowd was played twice"
    # Worker w plays the seeds of its own block: both workers' episodes are logged.
    base = episode_seed_base(head.cfg.seed)
    assert {(s - base) // WORKER_SEED_STRIDE for s in seeds} == {0, 1}
    assert {(int(r["stage"]), int(r["n_humans"])) for r in rows} == {(0, 2), (1, 3)}
    # The trainer's promotion reached both workers' envs.
    promoted = {
        (int(r["episode_seed"]) - base) // WORKER_SEED_STRIDE for r in rows if r["stage"] == "1"
    }
    assert promoted == {0, 1}
    # Resumed in stage 1 everywhere: no worker came back at stage 0.
    assert head.env.curriculum.stage == resumed.env.curriculum.stage == 1
    assert rows[n_head - 1]["stage"] == "1"
    assert all(r["stage"] == "1" for r in rows[n_head:])
    # The paper's metrics and the curriculum's scalars, as a single-process run logs them.
    assert set(resumed.summary) == set(SUMMARY_KEYS)
    assert {
        "episodes",
        "frames",
        "success_rate",
        "collision_rate",
        "violation_freq_large",
        "stage",
        "batch_n_humans",
    } <= _scalar_names(out)


@pytest.mark.slow
def test_multi_collector_trains_the_lookahead_learner_and_resumes(tmp_path):
    # The value learner's policy reads its env's world: in each worker, that worker's.
    head, n_head, resumed, out = _train_and_resume(tmp_path, "casn-dqn", "multi", 24, 48)
    _check_run(head, n_head, resumed, out, 24, 48)


@pytest.fixture(scope="module")
def local_ray():
    ray = pytest.importorskip("ray")
    started = not ray.is_initialized()
    if started:
        ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    yield ray
    if started:
        ray.shutdown()


@pytest.mark.slow
def test_ray_collector_trains_ppo_and_resumes(tmp_path, local_ray, monkeypatch):
    # TorchRL's driver waits 60 s for the Ray workers to join its weight-sync group; on
    # two loaded cores their start (importing torch in new processes) took longer, and the
    # test failed with DistStoreError. The wait, not the behaviour, is what is relaxed.
    from torchrl.weight_update import _ray as ray_sync  # imports without Ray itself

    monkeypatch.setattr(ray_sync, "_DIST_TIMEOUT", datetime.timedelta(seconds=600))
    head, n_head, resumed, out = _train_and_resume(tmp_path, "casn-ppo", "ray", 16, 32)
    _check_run(head, n_head, resumed, out, 16, 32)


@pytest.mark.slow
def test_multi_collector_runs_the_lookahead_on_each_workers_env_and_syncs_it():
    """The value learner's policy reads its env's world: in each worker, that worker's;
    its weights and epsilon reach the workers at ``update_policy_weights_`` only."""
    from casn_marl.models import make_value_module
    from casn_marl.training.v_learning import SARLLookaheadPolicy
    from casn_marl.world import worker_row_dim

    cfg = tiny_config("casn-dqn", **{"collector.backend": "multi", "collector.workers": 2})
    env = make_env(cfg)
    value = make_value_module(worker_dim=worker_row_dim(env.config.observe_worker_type))
    policy = SARLLookaheadPolicy(env, value, cfg.gamma, eps_init=0.5)
    threads = torch.get_num_threads()
    collector = make_collector(cfg, env, policy)
    try:
        batch = next(iter(collector))
        assert batch.shape == (2 * 4, TINY_BATCH // 8)  # [K * B, T]
        # (what the workers send back shares their memory: read it at once)
        before = [_eps_and_first_weight(p) for p in collector.get_distant_attr("policy")]
        # the workers' lookahead read their own envs' worlds: each plays its seed block
        seeds = batch["next", "robot", "info", "episode_seed"]
        block = (seeds - episode_seed_base(cfg.seed)) // WORKER_SEED_STRIDE
        assert (block[:4] == 0).all() and (block[4:] == 1).all()
        policy.eps.fill_(0.125)
        with torch.no_grad():
            next(value.parameters()).add_(1.0)
        unsynced = [_eps_and_first_weight(p) for p in collector.get_distant_attr("policy")]
        collector.update_policy_weights_()
        synced = [_eps_and_first_weight(p) for p in collector.get_distant_attr("policy")]
    finally:
        collector.shutdown()
        torch.set_num_threads(threads)
    trainer = _eps_and_first_weight(policy)
    for w in range(2):
        assert before[w][0] == unsynced[w][0] == 0.5  # not before update_policy_weights_
        assert not torch.equal(unsynced[w][1], trainer[1])
        assert synced[w][0] == 0.125 and torch.equal(synced[w][1], trainer[1])


def _eps_and_first_weight(policy):
    return float(policy.eps), next(policy.parameters()).detach().clone()


@pytest.mark.parametrize(
    "changes, field",
    [
        ({"collector.backend": "threads"}, "collector.backend"),
        ({"collector.workers": 0}, "collector.workers"),
        ({"collector.workers": 2}, "collector.workers: the single collector"),
        ({"collector.backend": "multi", "collector.ray_address": "auto"}, "ray_address"),
        ({"collector.backend": "ray", "collector.ray_address": "head"}, "host:port"),
        ({"collector.backend": "ray", "collector.ray_address": "h:99999"}, "host:port"),
    ],
)
def test_bad_collector_fields_name_the_field(changes, field):
    with pytest.raises(ConfigError, match=field):
        tiny_config("casn-ppo", **changes)


def test_ray_backend_without_ray_names_the_extra(monkeypatch):
    import importlib.util

    find_spec = importlib.util.find_spec
    monkeypatch.setattr(
        importlib.util, "find_spec", lambda name, *a: None if name == "ray" else find_spec(name, *a)
    )
    with pytest.raises(ConfigError, match=r"collector.backend: 'ray' needs .*casn-marl\[ray\]"):
        tiny_config("casn-ppo", **{"collector.backend": "ray", "collector.workers": 2})


def test_an_unreachable_ray_cluster_is_a_one_line_error_before_any_file(
    tmp_path, capsys, monkeypatch
):
    ray = pytest.importorskip("ray")

    def no_cluster(**kwargs):
        raise ConnectionError("Could not find any running Ray instance.")

    monkeypatch.setattr(ray, "is_initialized", lambda: False)
    monkeypatch.setattr(ray, "init", no_cluster)
    out = tmp_path / "run"
    argv = ["--collector", "ray", "--collector-workers", "2", "--ray-address", "auto"]
    code = main(["train", "--algo", "casn-ppo", "--out", str(out), "--quiet", *argv])
    err = capsys.readouterr().err
    assert code == 2 and "collector.ray_address: 'auto'" in err and "Traceback" not in err
    assert len(err.strip().splitlines()) == 1, err
    assert not out.exists()


def test_frames_per_batch_rounds_up_to_all_workers_envs():
    cfg = tiny_config(
        "casn-ppo",
        **{"collector.backend": "multi", "collector.workers": 3, "collector.frames_per_batch": 40},
    )
    assert cfg.collector.frames == 48  # 3 workers x 4 envs x 4 steps


@pytest.mark.parametrize(
    "argv, needle",
    [
        (["--collector", "single", "--collector-workers", "2"], "collector.workers"),
        (["--collector", "multi", "--ray-address", "auto"], "ray_address"),
        (["--collector", "multi", "--collector-workers", "0"], "collector.workers"),
        (["--resume", "{out}", "--collector", "multi"], "--collector"),
    ],
)
def test_cli_collector_errors_exit_2_in_one_line(tmp_path, capsys, argv, needle):
    out = tmp_path / "run"
    argv = [a.replace("{out}", str(out)) for a in argv]
    code = main(["train", "--algo", "casn-ppo", "--out", str(out), "--quiet", *argv])
    err = capsys.readouterr().err
    assert code == 2 and needle in err and "Traceback" not in err, err
    assert len(err.strip().splitlines()) == 1, err
    assert not out.exists()
