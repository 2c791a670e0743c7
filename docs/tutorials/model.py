# %% [markdown]
# # The CASN model: worker types, zones, reward and metrics
#
# Every figure this script prints is checked by an ``assert`` next to it, so the page
# that includes it cannot drift from the implementation. Run it from the repository root:
#
#     python docs/tutorials/model.py
#
# ``CASN_DOCS_FAST=1`` (the test suite) uses fewer TorchRL environments.

# %%
import importlib.util
import math
import os
from dataclasses import replace

import torch

import casn_marl
from casn_marl import DEFAULT_ZONES, ZONE_NAMES, CrowdConfig, CrowdWorld, WorkerType
from casn_marl.evaluation import (
    TEST_SEED_OFFSET,
    TRAIN_SEED_OFFSET,
    VALIDATION_SEED_OFFSET,
    evaluate,
)
from casn_marl.metrics import summarize
from casn_marl.world import Outcome, robot_reward

FAST = os.environ.get("CASN_DOCS_FAST") == "1"

# %% [markdown]
# ## Worker types and work zones (Table 1)

# %%
# --8<-- [start:types]
for worker_type in WorkerType:
    print(f"{worker_type.name:<14} {ZONE_NAMES[worker_type]:<7} {worker_type.default_zone} m")
# NORMAL         small   0.2 m
# LOAD_CARRYING  medium  0.3 m
# IN_ACTIVITY    large   0.4 m
# --8<-- [end:types]
assert DEFAULT_ZONES == (0.2, 0.3, 0.4) and ZONE_NAMES == ("small", "medium", "large")
assert [t.default_zone for t in WorkerType] == [0.2, 0.3, 0.4]

# %% [markdown]
# ## The reward (eq. 4)
#
# Three workers, one of each type, at separations (``d_min``, surface to surface) of
# 0.15, 0.25 and 0.10 m: each is inside its zone, by 0.05, 0.05 and 0.30 m.

# %%
# --8<-- [start:reward_setup]
separation = torch.tensor([[0.15, 0.25, 0.10]])  # [B=1, N=3] d_min in metres
worker_type = torch.tensor([[WorkerType.NORMAL, WorkerType.LOAD_CARRYING, WorkerType.IN_ACTIVITY]])
active = torch.ones(1, 3, dtype=torch.bool)
no = torch.zeros(1, dtype=torch.bool)  # no collision, success or timeout on this step


def reward(config, separation=separation, collision=no, success=no, timeout=no):
    """The world's reward for one step, with the world's own zones and factors."""
    world = CrowdWorld(config, human_policy=None)
    zones, factors = world.reward_zones, world.discomfort_factor  # per type: [3] each
    state = replace(world.state(), worker_type=worker_type, active=active)
    outcome = Outcome(timeout=timeout, collision=collision, success=success)
    return float(robot_reward(state, separation, outcome, config, zones, factors)[0])


# --8<-- [end:reward_setup]

# %%
# --8<-- [start:reward]
casn = CrowdConfig()  # reward="casn", aggregation="worst", f = 0.5, 1.5, 2.5 by type, dt 0.25 s
print(f"{reward(casn):.5f}")  # 2.5 * (0.10 - 0.40) * 0.25 = -0.1875: the most violated
print(f"{reward(casn.replace(aggregation='sum')):.5f}")  # -0.00625 - 0.01875 - 0.1875 = -0.2125
crowdnav_f = casn.replace(discomfort_factor=0.5)  # CrowdNav's 0.5 for every type
print(f"{reward(crowdnav_f):.5f}")  # 0.5 * (0.10 - 0.40) * 0.25 = -0.0375
print(f"{reward(crowdnav_f.replace(aggregation='sum')):.5f}")  # -0.00625 - 0.00625 - 0.0375 = -0.05
print(
    f"{reward(casn.replace(reward='uniform')):.5f}"
)  # CrowdNav: 0.2 m and f = 0.5 for all, -0.0125
yes = torch.ones(1, dtype=torch.bool)
print(reward(casn, success=yes), reward(casn, collision=yes), reward(casn, timeout=yes))
# 1.0 -0.25 0.0: outcomes replace the discomfort term (timeout > collision > success)
# --8<-- [end:reward]
assert math.isclose(reward(casn), -0.1875, rel_tol=1e-5)
assert math.isclose(reward(casn.replace(aggregation="sum")), -0.2125, rel_tol=1e-5)
assert math.isclose(reward(crowdnav_f), -0.0375, rel_tol=1e-5)
assert math.isclose(reward(crowdnav_f.replace(aggregation="sum")), -0.05, rel_tol=1e-5)
assert math.isclose(reward(casn.replace(discomfort_factor=(0.5, 1.0, 2.0))), -0.15, rel_tol=1e-5)
# Uniform: only workers 0 (0.15 m) and 2 (0.10 m) are inside 0.2 m; the worst is worker 2.
assert math.isclose(reward(casn.replace(reward="uniform")), 0.5 * (0.10 - 0.2) * 0.25, rel_tol=1e-5)
assert reward(casn, success=yes) == 1.0 and reward(casn, collision=yes) == -0.25
assert reward(casn, timeout=yes) == 0.0 and reward(casn, collision=yes, timeout=yes) == 0.0
assert reward(casn, separation=torch.tensor([[0.5, 0.5, 0.5]])) == 0.0  # outside every zone

# %% [markdown]
# ## The metrics, with CrowdNav's conventions
#
# ``summarize`` turns finished episodes (the ``EPISODE_KEYS`` stacked over episodes) into
# the paper's table row. Two hand-made episodes show the conventions.

# %%
# --8<-- [start:summarize]
episodes = {
    "success": torch.tensor([True, False]),
    "collision": torch.tensor([False, True]),
    "timeout": torch.tensor([False, False]),
    "nav_time": torch.tensor([10.0, 5.0]),  # seconds
    "steps": torch.tensor([40, 20]),
    "violation_steps": torch.tensor([[3, 0, 1], [3, 0, 0]]),  # per zone: small, medium, large
    "violation_separation_sum": torch.tensor([[0.3, 0.0, 0.2], [0.3, 0.0, 0.0]]),
}
row = summarize(episodes)
print(row["avg_duration_s"])  # 10.0: successful episodes only
print(f"{row['violation_freq_small']:.3f}")  # 6 violating steps / 60 steps = 0.100
print(f"{row['violation_dist_small']:.3f}")  # (0.3 + 0.3) / 6 = 0.100 m while violating
print(row["violation_freq_medium"], row["violation_dist_medium"])  # 0.0 None: no violation
print(casn_marl.metrics.format_markdown_row("example", row))
# --8<-- [end:summarize]
assert tuple(row) == casn_marl.SUMMARY_KEYS
assert row["avg_duration_s"] == 10.0 and row["episodes"] == 2
assert row["success_rate"] == 0.5 and row["collision_rate"] == 0.5 and row["timeout_rate"] == 0
assert math.isclose(row["violation_freq_small"], 0.1)
assert math.isclose(row["violation_dist_small"], 0.1, rel_tol=1e-6)
assert math.isclose(row["violation_freq_large"], 1 / 60)
assert math.isclose(row["violation_dist_large"], 0.2, rel_tol=1e-6)
assert row["violation_freq_medium"] == 0.0 and row["violation_dist_medium"] is None

# %% [markdown]
# ## The metrics in PettingZoo infos
#
# Every agent's info holds the step's figures; summing them over an episode gives the
# same per-episode entries as the batched evaluation does.

# %%
# --8<-- [start:infos]
env = casn_marl.parallel_env(n_humans=5)
straight = 25  # 1 m/s towards the goal (+y): see casn_marl.action_table()
observations, infos = env.reset(seed=TEST_SEED_OFFSET)
print(sorted(infos["robot_0"]))
print(sorted(set(infos["worker_0"]) - set(infos["robot_0"])))  # ['separation']: its own d_min
violation_steps = [0, 0, 0]
while env.agents:
    observations, rewards, terminations, truncations, infos = env.step({"robot_0": straight})
    for z, zone in enumerate(ZONE_NAMES):
        violation_steps[z] += int(infos["robot_0"][f"violation_{zone}"])
event = casn_marl.metrics.Event(infos["robot_0"]["event"])
print(event.name, violation_steps)
# --8<-- [end:infos]
assert sorted(infos["robot_0"]) == sorted(casn_marl.pettingzoo_env.INFO_KEYS)
assert set(infos["worker_0"]) - set(infos["robot_0"]) == {"separation"}
assert torch.allclose(
    torch.tensor(casn_marl.action_table()[straight].tolist()), torch.tensor([0.0, 1.0]), atol=1e-6
)

# %%
# --8<-- [start:evaluate_same]
batched = evaluate(lambda world: torch.full((world.batch_size,), straight), episodes=1)
print(batched.episodes["violation_steps"][0].tolist())  # the same counts, from the world
# --8<-- [end:evaluate_same]
assert batched.episodes["violation_steps"][0].tolist() == violation_steps
assert bool(batched.episodes[event.name.lower()][0])  # the same outcome

# %% [markdown]
# ## The metrics in TorchRL TensorDicts
#
# ``casn_marl.torchrl.CASNEnv`` steps many environments as one world. Per step, the
# figures are under ``("robot", "info", ...)``; on the step that ends an episode, its
# entries are under ``("robot", "episode", ...)`` (zeros on the other steps).

# %%
HAS_TORCHRL_ENV = importlib.util.find_spec("casn_marl.torchrl") is not None
if HAS_TORCHRL_ENV:
    # --8<-- [start:torchrl]
    from casn_marl.torchrl import CASNEnv

    num_envs = 8 if FAST else 100
    tenv = CASNEnv(num_envs, n_humans=5, seed=TEST_SEED_OFFSET)  # plays seeds 1000, 1001, ...
    data = tenv.rollout(97, break_when_any_done=False)  # random robot actions
    print(sorted(data["next", "robot", "info"].keys()))
    episodes = data["next", "robot", "episode"][data["next", "done"]]
    torchrl_row = summarize(episodes)
    print(torchrl_row["episodes"], torchrl_row["collision_rate"])
    # --8<-- [end:torchrl]
    assert set(data["next", "robot", "info"].keys()) >= {"min_separation", "violation", "event"}
    assert data["next", "robot", "info", "violation"].shape[-1] == 3
    assert torchrl_row["episodes"] >= num_envs  # every env finished at least one episode
    torchrl_episodes = torchrl_row["episodes"]
else:
    torchrl_episodes = "skipped"

# %% [markdown]
# ## CrowdNav's protocol in numbers

# %%
# --8<-- [start:protocol]
config = CrowdConfig()
print(config.time_limit - config.timeout_margin, config.max_steps)  # 24.0 s, 97 steps
print(TEST_SEED_OFFSET, VALIDATION_SEED_OFFSET, TRAIN_SEED_OFFSET)  # 1000 0 2000
stopped = evaluate(
    lambda world: torch.zeros(world.batch_size, dtype=torch.long), episodes=1, n_humans=0
)  # action 0 is "stop": the robot never arrives
print(stopped.episodes["timeout"].item(), stopped.episodes["steps"].item())  # True 97
# --8<-- [end:protocol]
assert (config.time_limit - config.timeout_margin, config.max_steps) == (24.0, 97)
assert (TEST_SEED_OFFSET, VALIDATION_SEED_OFFSET, TRAIN_SEED_OFFSET) == (1000, 0, 2000)
assert bool(stopped.episodes["timeout"][0]) and int(stopped.episodes["steps"][0]) == 97

# %% [markdown]
# A crowd is a pure function of its episode seed: the same in any batch and on any device.

# %%
# --8<-- [start:seeds]
alone = casn_marl.sample_crowd(config, torch.tensor([1000]))
in_a_batch = casn_marl.sample_crowd(config, torch.tensor([7, 1000, 1499]))
print(torch.equal(alone.position[0], in_a_batch.position[1]))  # True
# --8<-- [end:seeds]
assert torch.equal(alone.position[0], in_a_batch.position[1])
assert torch.equal(alone.worker_type[0], in_a_batch.worker_type[1])

print(
    f"OK model reward_worst={reward(crowdnav_f):.4f} "
    f"reward_sum={reward(crowdnav_f.replace(aggregation='sum')):.4f} "
    f"default_worst={reward(casn):.4f} default_sum={reward(casn.replace(aggregation='sum')):.4f} "
    f"avg_duration_s={row['avg_duration_s']} violation_freq_small={row['violation_freq_small']:.2f} "
    f"episode={event.name.lower()} violation_steps={','.join(map(str, violation_steps))} "
    f"max_steps={config.max_steps} torchrl_episodes={torchrl_episodes}"
)
