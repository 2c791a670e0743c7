# %% [markdown]
# # Workers as agents (MARL)
#
# ``CASNEnv(..., workers_as_agents=True)`` adds a ``"worker"`` group whose actions replace
# the scripted human policy, so the workers can be learning agents beside (or instead of)
# the robot. Run it from the repository root:
#
#     python docs/tutorials/marl.py
#
# ``CASN_DOCS_FAST=1`` (the test suite) uses 8 environments instead of 64.

# %%
import os

import torch
from tensordict.nn import TensorDictModule, TensorDictSequential
from torchrl.modules import MultiAgentMLP

import casn_marl
from casn_marl.torchrl import CASNEnv

FAST = os.environ.get("CASN_DOCS_FAST") == "1"
B = 8 if FAST else 64
STEPS = 40

# %% [markdown]
# ## Two groups

# %%
# --8<-- [start:make_env]
env = CASNEnv(
    B,
    n_humans=[3, 5],  # each episode draws 3 or 5 workers
    max_humans=5,  # N worker slots (the default: the largest count); absent ones masked
    seed=1000,
    workers_as_agents=True,  # dense worker rewards, each worker done at its goal
)
print(env.group_map)
print("robot action", tuple(env.full_action_spec["robot", "action"].shape))
print("worker action", tuple(env.full_action_spec["worker", "action"].shape))
for key in ("own", "others", "others_mask"):
    print(key, tuple(env.observation_spec["worker", "observation", key].shape))
print("worker mask", tuple(env.observation_spec["worker", "mask"].shape))
print("worker reward", tuple(env.full_reward_spec["worker", "reward"].shape))
print("worker done", tuple(env.full_done_spec["worker", "done"].shape))
# --8<-- [end:make_env]
assert env.group_map["worker"] == [f"worker_{i}" for i in range(5)]
assert tuple(env.full_action_spec["worker", "action"].shape) == (B, 5, 2)

# %% [markdown]
# ## The scripted workers as a module
#
# ``env.human_policy_module()`` is the env's own human policy (ORCA) as a TensorDict
# module writing ``("worker", "action")``. Chained after a robot policy, in an env that
# keeps CrowdNav's episode end (``episode_end="robot"``: the robot's success or collision
# ends the episode), it plays exactly the episodes of the env without worker agents.

# %%
# --8<-- [start:scripted]
env = CASNEnv(
    B, n_humans=[3, 5], max_humans=5, seed=1000, workers_as_agents=True, episode_end="robot"
)
straight = int((casn_marl.action_table() - torch.tensor([0.0, 1.0])).norm(dim=1).argmin())
robot = TensorDictModule(
    lambda state: torch.full(state.shape[:-1], straight),  # 1 m/s along +y, every env
    in_keys=[("robot", "observation", "robot_state")],
    out_keys=[("robot", "action")],
)
scripted = TensorDictSequential(robot, env.human_policy_module())
marl = env.rollout(STEPS, scripted, break_when_any_done=False)

plain = CASNEnv(B, n_humans=[3, 5], max_humans=5, seed=1000)
single = plain.rollout(STEPS, robot, break_when_any_done=False)
same = torch.equal(marl["next", "robot", "reward"], single["next", "robot", "reward"])
print("same robot rewards as the single-agent env:", same)
# --8<-- [end:scripted]
assert same

# %% [markdown]
# ## Learned workers
#
# Any module that writes ``("worker", "action") [B, N, 2]`` can drive them. Here a
# TorchRL ``MultiAgentMLP``, one network shared by the ``N`` workers, reads each worker's
# ``own`` observation (position, velocity, goal, radius, v_pref, type, zone) and commands a
# velocity; ``tanh`` keeps it in the action box. The robot is scripted by the env itself
# (``robot_policy="orca"``), so only the ``"worker"`` group acts.

# %%
# --8<-- [start:learned]
env = CASNEnv(B, n_humans=5, seed=1000, workers_as_agents=True, robot_policy="orca")
print(env.group_map, env.n_agents)
torch.manual_seed(0)
net = MultiAgentMLP(
    n_agent_inputs=12,
    n_agent_outputs=2,
    n_agents=env.n_agents,
    centralized=False,  # each worker sees its own observation
    share_params=True,  # one network for every worker
    depth=2,
    num_cells=64,
    activation_class=torch.nn.Tanh,
)
workers = TensorDictModule(
    lambda own: torch.tanh(net(own)),
    in_keys=[("worker", "observation", "own")],
    out_keys=[("worker", "action")],
)
with torch.no_grad():  # acting needs no graph (TorchRL's collectors do the same)
    data = env.rollout(STEPS, workers, break_when_any_done=False)
    orca = env.rollout(STEPS, env.human_policy_module(), break_when_any_done=False)
mask = data["worker", "mask"]
learned_goals = float(data["next", "worker", "info", "arrived"][mask].sum())
orca_goals = float(orca["next", "worker", "info", "arrived"].sum())
print("worker steps", int(mask.sum()))
print("arrivals: untrained network", learned_goals, "scripted ORCA workers", orca_goals)
# --8<-- [end:learned]
assert ("robot", "action") not in env.full_action_spec.keys(True)
assert data["next", "worker", "reward"].shape == (B, STEPS, 5, 1)
assert orca_goals > learned_goals

print(
    f"OK marl groups={','.join(env.group_map)} worker_action={B}x5x2 same_rewards={same} "
    f"worker_steps={int(mask.sum())} learned_goals={learned_goals:.0f} "
    f"orca_goals={orca_goals:.0f}"
)
