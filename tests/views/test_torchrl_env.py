"""The TorchRL view: specs, layout, resets, seeds, metrics, collectors and policies."""

from __future__ import annotations

import functools

import numpy as np
import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule, TensorDictSequential
from torchrl.collectors import Collector, MultiSyncCollector
from torchrl.data import Composite
from torchrl.envs.utils import check_env_specs

import casn_marl
from casn_marl import CrowdWorld
from casn_marl.curriculum import DensityCurriculum
from casn_marl.metrics import EPISODE_KEYS, summarize
from casn_marl.torchrl import CASNEnv

FAST = "linear"  # a cheap human policy where the test is about the layout, not the crowd


def _random_actions(steps: int, b: int, seed: int = 0) -> torch.Tensor:
    return torch.randint(0, 81, (steps, b), generator=torch.Generator().manual_seed(seed))


class _Replay(torch.nn.Module):
    """A robot policy replaying fixed actions ``[T, B]``, one row per call."""

    def __init__(self, actions: torch.Tensor):
        super().__init__()
        self.actions, self.t = actions, 0

    def forward(self, state):
        a = self.actions[self.t].reshape(-1, 1)
        self.t += 1
        return a


def _replay_policy(actions):
    return TensorDictModule(
        _Replay(actions),
        in_keys=[("robot", "observation", "robot_state")],
        out_keys=[("robot", "action")],
    )


# -- specs and layout ---------------------------------------------------------------------------
@pytest.mark.parametrize(
    "kwargs",
    [
        {},
        {"workers_as_agents": True},
        {"robot_action": "continuous"},
        {"robot_action": "continuous", "kinematics": "unicycle", "n_humans": [0, 3]},
        # the options the key table branches on (keys.py): specs and outputs agree
        {"workers_as_agents": True, "observation_mode": "flat", "info_dtype": torch.float32},
        {"workers_as_agents": True, "robot_policy": "static", "info_dtype": torch.float64},
    ],
)
def test_check_env_specs_cpu(kwargs):
    kwargs = {"n_humans": [5, 10], **kwargs}
    check_env_specs(CASNEnv(3, seed=0, human_policy=FAST, **kwargs), seed=None)


@pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA device")
def test_check_env_specs_cuda():
    env = CASNEnv(8, n_humans=[5, 10], device="cuda", seed=0)
    check_env_specs(env, seed=None)
    assert env.rollout(3)["robot", "observation", "workers"].device.type == "cuda"


def test_rollout_layout_and_shapes():
    b, n = 4, 10
    env = CASNEnv(b, n_humans=5, max_humans=n, seed=0, human_policy=FAST)
    td = env.rollout(6, break_when_any_done=False)
    assert td.batch_size == (b, 6)
    shapes = {
        ("robot", "observation", "robot_state"): (b, 6, 1, 6),
        ("robot", "observation", "workers"): (b, 6, 1, n, 11),
        ("robot", "observation", "worker_mask"): (b, 6, 1, n),
        ("robot", "action"): (b, 6, 1),
        ("next", "robot", "reward"): (b, 6, 1, 1),
        ("next", "robot", "done"): (b, 6, 1, 1),
        ("next", "robot", "terminated"): (b, 6, 1, 1),
        ("next", "robot", "truncated"): (b, 6, 1, 1),
        ("next", "done"): (b, 6, 1),
        ("next", "robot", "info", "violation"): (b, 6, 1, 3),
        ("next", "robot", "info", "min_separation"): (b, 6, 1),
        ("next", "robot", "episode", "violation_steps"): (b, 6, 1, 3),
        ("next", "robot", "episode", "discounted_return"): (b, 6, 1),
        ("curriculum", "stage"): (b, 6),
        ("curriculum", "n_humans"): (b, 6),
    }
    for key, shape in shapes.items():
        assert td.get(key).shape == shape, key
    assert set(td["next", "robot", "episode"].keys()) == set(EPISODE_KEYS)
    assert td["robot", "action"].dtype == torch.int64
    assert env.full_action_spec["robot", "action"].n == 81
    assert (td["robot", "observation", "worker_mask"].sum(-1) == 5).all()
    assert (td["curriculum", "n_humans"] == 5).all()


def test_unknown_config_field_is_named():
    with pytest.raises(ValueError, match="not_a_field"):
        CASNEnv(2, not_a_field=1)


def test_workers_as_agents_layout():
    b, n = 2, 6
    env = CASNEnv(
        b, n_humans=[2, 6], max_humans=n, seed=1, human_policy=FAST, workers_as_agents=True
    )
    td = env.rollout(3, break_when_any_done=False)
    assert td["worker", "action"].shape == (b, 3, n, 2)
    assert td["worker", "observation", "others"].shape == (b, 3, n, n + 1, 5)
    assert td["next", "worker", "reward"].shape == (b, 3, n, 1)
    assert td["next", "worker", "done"].shape == (b, 3, n, 1)
    assert torch.equal(td["worker", "mask"], td["robot", "observation", "worker_mask"][:, :, 0])


# -- resets and seeds ---------------------------------------------------------------------------
def test_seeding_scheme_and_explicit_seeds():
    b = 3
    env = CASNEnv(b, seed=1000, human_policy=FAST)
    td = env.reset()
    assert td["robot", "info", "episode_seed"][:, 0].tolist() == [1000, 1001, 1002]
    # env 1's second automatic episode
    reset = torch.tensor([[False], [True], [False]])
    td = env.reset(TensorDict({"_reset": reset, **td.exclude("_reset")}, batch_size=[b]))
    assert td["robot", "info", "episode_seed"][:, 0].tolist() == [1000, 1000 + b + 1, 1002]
    # explicit seeds (CrowdNav's test cases) bypass the counters
    td = env.reset_with_seeds([1400, 1401], env_ids=[0, 2])
    assert td["robot", "info", "episode_seed"][:, 0].tolist() == [1400, 1004, 1401]
    td = env.reset(TensorDict({"episode_seed": torch.tensor([7, 8, 9])}, batch_size=[b]))
    assert td["robot", "info", "episode_seed"][:, 0].tolist() == [7, 8, 9]
    # the crowd is the core's crowd for that seed
    world = CrowdWorld(batch_size=1, human_policy=FAST, max_humans=10)
    world.reset(8)
    assert torch.equal(
        td["robot", "observation", "workers"][1, 0], world.robot_observation()["workers"][0]
    )
    env.set_seed(50)
    assert env.reset()["robot", "info", "episode_seed"][:, 0].tolist() == [50, 51, 52]


def test_seed_none_is_reproducible_under_manual_seed():
    torch.manual_seed(3)
    a = CASNEnv(2, human_policy=FAST).reset()["robot", "info", "episode_seed"]
    torch.manual_seed(3)
    b = CASNEnv(2, human_policy=FAST).reset()["robot", "info", "episode_seed"]
    assert torch.equal(a, b)


def test_partial_reset_leaves_other_envs_untouched():
    b = 3
    actions = _random_actions(40, b, seed=1)
    env = CASNEnv(b, seed=10, human_policy="orca")
    ref = CASNEnv(b, seed=10, human_policy="orca")
    td, td_ref = env.reset(), ref.reset()
    for t in range(6):
        for x in (td, td_ref):
            x["robot", "action"] = actions[t].reshape(b, 1)
        td, td_ref = env.step(td)["next"], ref.step(td_ref)["next"]
    before = td.clone()
    td = env.reset(
        TensorDict(
            {"_reset": torch.tensor([[False], [True], [False]]), **td.exclude("_reset")},
            batch_size=[b],
        )
    )
    keep = [0, 2]
    assert (td[keep] == before[keep]).all()
    assert td["robot", "info", "episode_seed"][1, 0] == 10 + b + 1
    assert int(env.world.time[1]) == 0 and float(env.world.time[0]) == pytest.approx(1.5)
    # the untouched envs go on exactly as in an env that never saw the reset
    for t in range(6, 20):
        for x in (td, td_ref):
            x["robot", "action"] = actions[t].reshape(b, 1)
        td, td_ref = env.step(td)["next"], ref.step(td_ref)["next"]
        assert (td[keep].exclude("curriculum") == td_ref[keep].exclude("curriculum")).all()


def test_mixed_counts_in_one_batch():
    env = CASNEnv(16, n_humans=[5, 10], max_humans=10, seed=0, human_policy=FAST)
    td = env.rollout(5, break_when_any_done=False)
    counts = td["robot", "observation", "worker_mask"][..., 0, :].sum(-1)
    assert set(counts.unique().tolist()) == {5, 10}
    assert torch.equal(counts, td["curriculum", "n_humans"])
    # each episode's count follows from its seed, as in the core
    seeds = td["robot", "info", "episode_seed"][..., 0].reshape(-1)
    world = CrowdWorld(batch_size=seeds.numel(), n_humans=[5, 10], max_humans=10, human_policy=FAST)
    world.reset(seeds)
    assert torch.equal(world.active.sum(1), counts.reshape(-1))


# -- metrics ------------------------------------------------------------------------------------
def test_step_and_episode_metrics_agree_with_recomputation():
    b, steps = 6, 200
    env = CASNEnv(b, n_humans=5, seed=3, human_policy="orca")
    td = env.rollout(steps, break_when_any_done=False)
    nxt = td["next", "robot"]
    done = td["next", "done"][..., 0]
    assert done.sum() >= b
    # zeros except on the done step
    for key in EPISODE_KEYS:
        value = nxt["episode", key]
        assert not value[~done].any(), key
    info, reward = nxt["info"], nxt["reward"][..., 0, 0]
    gamma = env.config.gamma ** (env.config.time_step * env.config.robot_v_pref)
    rows = []
    for e in range(b):
        start = 0
        for t in done[e].nonzero().squeeze(1).tolist():
            span = slice(start, t + 1)
            n = t + 1 - start
            rows.append(
                {
                    "success": info["success"][e, t, 0],
                    "collision": info["collision"][e, t, 0],
                    "timeout": info["timeout"][e, t, 0],
                    "steps": torch.tensor(n),
                    "nav_time": torch.tensor(n * env.config.time_step),
                    "violation_steps": info["violation"][e, span, 0].sum(0),
                    "violation_separation_sum": info["violation_separation"][e, span, 0].sum(0),
                    "discounted_return": (
                        reward[e, span].double() * gamma ** torch.arange(n, dtype=torch.float64)
                    ).sum(),
                }
            )
            start = t + 1
    manual = {k: torch.stack([r[k] for r in rows]) for k in rows[0]}
    episodes = nxt["episode"][done]
    assert episodes.batch_size == (len(rows), 1)
    for key in ("success", "collision", "timeout", "steps", "violation_steps"):
        assert torch.equal(episodes[key][:, 0].to(manual[key].dtype), manual[key]), key
    for key in ("nav_time", "violation_separation_sum", "discounted_return"):
        torch.testing.assert_close(
            episodes[key][:, 0].double(), manual[key].double(), rtol=1e-5, atol=1e-5
        )
    # one outcome per episode; the paper's row straight from the TensorDict
    outcome = episodes["success"].int() + episodes["collision"].int() + episodes["timeout"].int()
    assert (outcome == 1).all()
    ours, theirs = summarize(td["next", "robot", "episode"][td["next", "done"]]), summarize(manual)
    assert ours.keys() == theirs.keys() and ours["episodes"] == len(rows)
    for key, value in ours.items():
        assert (value is None) == (theirs[key] is None), key
        if value is not None:
            assert value == pytest.approx(theirs[key], rel=1e-5, abs=1e-6), key
    # violation flags and distances agree
    v, vs = info["violation"], info["violation_separation"]
    assert (vs[~v] == 0).all() and (vs[v] < 0.4 + 1e-6).all()


# -- equality with the PettingZoo view ----------------------------------------------------------
def test_trajectory_equals_pettingzoo_env():
    seed, steps = 1234, 97
    actions = _random_actions(steps, 1, seed=5)[:, 0]
    env = CASNEnv(1, n_humans=5, max_humans=10, seed=seed)  # default ORCA humans
    pz = casn_marl.parallel_env(n_humans=5, max_humans=10)
    td = env.reset()
    obs, infos = pz.reset(seed=seed)
    for t in range(steps):
        robot = td["robot"]
        np.testing.assert_array_equal(
            robot["observation", "workers"][0, 0].numpy(), obs["robot_0"]["workers"]
        )
        np.testing.assert_array_equal(
            robot["observation", "robot_state"][0, 0].numpy(), obs["robot_0"]["robot_state"]
        )
        assert float(robot["info", "min_separation"][0, 0]) == infos["robot_0"]["min_separation"]
        td["robot", "action"] = actions[t].reshape(1, 1)
        td = env.step(td)["next"]
        obs, rewards, terms, truncs, infos = pz.step({"robot_0": int(actions[t])})
        info = infos["robot_0"]
        assert float(td["robot", "reward"]) == rewards["robot_0"]
        assert bool(td["robot", "terminated"]) == terms["robot_0"]
        assert bool(td["robot", "truncated"]) == truncs["robot_0"]
        ours = td["robot", "info"]
        assert int(ours["event"][0, 0]) == info["event"]
        for z, zone in enumerate(("small", "medium", "large")):
            assert bool(ours["violation"][0, 0, z]) == info[f"violation_{zone}"]
            assert (
                float(ours["violation_separation"][0, 0, z]) == info[f"violation_separation_{zone}"]
            )
        for key in ("collision", "success", "timeout"):
            assert bool(ours[key][0, 0]) == info[key]
        assert torch.equal(env.world.position, pz.world.position)
        if terms["robot_0"] or truncs["robot_0"]:
            break
    assert bool(td["done"].all())


def test_human_policy_module_reproduces_the_scripted_workers():
    b, steps, seed = 3, 30, 21
    actions = _random_actions(steps, b, seed=2)
    scripted = CASNEnv(b, n_humans=[3, 6], max_humans=6, seed=seed)
    marl = CASNEnv(
        b, n_humans=[3, 6], max_humans=6, seed=seed, workers_as_agents=True, episode_end="robot"
    )
    policy = TensorDictSequential(_replay_policy(actions), marl.human_policy_module())
    a = scripted.rollout(steps, _replay_policy(actions), break_when_any_done=False)
    m = marl.rollout(steps, policy, break_when_any_done=False)
    assert (a["next", "robot"] == m["next", "robot"]).all()
    assert m["worker", "action"].abs().sum() > 0


# -- policies -----------------------------------------------------------------------------------
def test_qvalue_dqn_policy_runs_on_the_robot_group():
    from torchrl.modules import MLP, QValueModule
    from torchrl.objectives import DQNLoss

    env = CASNEnv(4, n_humans=5, seed=0, human_policy=FAST)
    n, k = env.config.max_humans, 11

    class Features(torch.nn.Module):
        def __init__(self):
            super().__init__()
            self.mlp = MLP(in_features=6 + n * k, out_features=81, num_cells=[32])

        def forward(self, robot_state, workers):
            return self.mlp(torch.cat([robot_state, workers.flatten(-2)], dim=-1))

    value = TensorDictModule(
        Features(),
        in_keys=[("robot", "observation", "robot_state"), ("robot", "observation", "workers")],
        out_keys=[("robot", "action_value")],
    )
    qvalue = QValueModule(
        spec=Composite(robot=env.full_action_spec_unbatched["robot"]),
        action_value_key=("robot", "action_value"),
        out_keys=[("robot", "action"), ("robot", "action_value"), ("robot", "chosen_action_value")],
    )
    policy = TensorDictSequential(value, qvalue)
    td = env.rollout(20, policy, break_when_any_done=False)
    assert td["robot", "action"].shape == (4, 20, 1)
    assert td["robot", "action_value"].shape == (4, 20, 1, 81)
    loss = DQNLoss(
        policy, action_space=env.full_action_spec_unbatched["robot", "action"], delay_value=False
    )
    loss.set_keys(
        action_value=("robot", "action_value"),
        action=("robot", "action"),
        value=("robot", "chosen_action_value"),
        reward=("robot", "reward"),
        done=("robot", "done"),
        terminated=("robot", "terminated"),
    )
    out = loss(td)
    out["loss"].backward()
    assert torch.isfinite(out["loss"])


# -- collectors and the curriculum --------------------------------------------------------------
def _two_stage(max_frames: int | None = None, window: int = 4) -> DensityCurriculum:
    first = {"name": "few", "n_humans": 2, "window": window, "promote": {"timeout_rate": "<= 1.0"}}
    if max_frames is not None:
        first = {"name": "few", "n_humans": 2, "max_frames": max_frames}
    return DensityCurriculum.from_dict(
        {"stage": [first, {"name": "many", "n_humans": 6}]}, max_humans=6, source="test"
    )


def test_curriculum_applies_at_next_reset_only():
    cur = _two_stage()
    b = 4
    env = CASNEnv(b, max_humans=6, seed=0, human_policy=FAST, curriculum=cur)
    td = env.rollout(10, break_when_any_done=False)
    assert (td["curriculum", "n_humans"] == 2).all()
    cur.set_stage(1)
    td = env.rollout(
        140,
        break_when_any_done=False,
        auto_reset=False,
        tensordict=td[:, -1]["next"].exclude("_reset"),
    )
    counts = td["robot", "observation", "worker_mask"][:, :, 0].sum(-1)
    first_done = td["next", "done"][..., 0].int().argmax(1)
    for e in range(b):
        t = int(first_done[e])
        assert (counts[e, : t + 1] == 2).all()  # the running episode finished as it began
        assert (counts[e, t + 1 :] == 6).all() and t + 1 < counts.shape[1]
        assert (td["curriculum", "stage"][e, t + 1 :] == 1).all()


def test_collector_with_curriculum_promotes_and_shows_stage():
    cur = _two_stage(window=4)
    env = CASNEnv(4, max_humans=6, seed=0, human_policy=FAST, curriculum=cur)
    collector = Collector(env, None, frames_per_batch=4 * 100, total_frames=4 * 100 * 3)
    seen = []
    for batch in collector:
        assert batch["curriculum", "stage"].shape == batch.batch_size
        seen.append(
            (
                batch["curriculum", "stage"].unique().tolist(),
                batch["curriculum", "n_humans"].unique().tolist(),
            )
        )
        if cur.update(batch):
            cur.sync(collector)
    collector.shutdown()
    assert seen[0] == ([0], [2])
    assert cur.stage == 1 and cur.history[0]["reason"] == "rule"
    assert 1 in seen[-1][0] and 6 in seen[-1][1]


@pytest.mark.slow
def test_multisync_collector_with_curriculum():
    cur = _two_stage(max_frames=50)
    make_env = functools.partial(CASNEnv, 2, max_humans=6, human_policy=FAST, curriculum=cur)
    collector = MultiSyncCollector(
        [make_env, make_env],
        None,
        frames_per_batch=2 * 2 * 100,
        total_frames=2 * 2 * 100 * 2,
        create_env_kwargs=[{"seed": 0}, {"seed": 10_000}],
        cat_results="stack",
    )
    stages = []
    threads = torch.get_num_threads()  # the collector lowers this process's thread count
    try:
        for batch in collector:
            stages.append(batch["curriculum", "stage"])
            if cur.update(batch):
                cur.sync(collector)
                assert collector.get_distant_attr("env.curriculum.stage") == [1, 1]
    finally:
        collector.shutdown()
        torch.set_num_threads(threads)
    assert cur.stage == 1
    assert (stages[0] == 0).all()
    # the workers' envs were told: episodes reset in the second batch start in stage 1
    assert (stages[1] == 1).any()
    n = batch["curriculum", "n_humans"]
    assert torch.equal(n[stages[1] == 1], torch.full_like(n[stages[1] == 1], 6))
