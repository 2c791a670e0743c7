# %% [markdown]
# # PettingZoo usage
#
# Agents and spaces, the human-policy registry, driving workers yourself, the AEC version,
# the Gymnasium single-agent view and TorchRL's ``PettingZooWrapper``. Run it from the
# repository root:
#
#     python docs/tutorials/pettingzoo_usage.py
#
# ``CASN_DOCS_FAST=1`` (the test suite) plays shorter TorchRL rollouts.

# %%
import importlib.util
import os

import gymnasium
import numpy as np

import casn_marl

FAST = os.environ.get("CASN_DOCS_FAST") == "1"

# %% [markdown]
# ## Agents and spaces

# %%
# --8<-- [start:agents]
env = casn_marl.parallel_env(n_humans=5)
observations, infos = env.reset(seed=1000)
print(env.possible_agents)  # ['robot_0', 'worker_0', ..., 'worker_4']
print(env.action_space("robot_0"))  # Discrete(81)
print(env.action_space("worker_0"))  # Box(-1.0, 1.0, (2,), float32): a velocity
print(env.observation_space("robot_0"))  # robot_state [6], workers [5, 11], worker_mask [5]
print(env.observation_space("worker_0"))  # own [12], others [6, 5], others_mask [6]
# --8<-- [end:agents]
assert env.possible_agents == ["robot_0"] + [f"worker_{i}" for i in range(5)]
robot_space = env.observation_space("robot_0")
assert robot_space["robot_state"].shape == (6,) and robot_space["workers"].shape == (5, 11)
assert env.observation_space("worker_0")["others"].shape == (6, 5)
assert env.action_space("worker_0").shape == (2,)
assert all(env.observation_space(a).contains(observations[a]) for a in env.agents)

# %% [markdown]
# With ``robot_action="continuous"`` the robot commands a velocity instead, and with
# ``n_humans=(5, 10)`` every reset draws its crowd size from the seed; the spaces are then
# padded to ``max_humans`` and ``agents`` lists the workers present.

# %%
# --8<-- [start:variants]
continuous = casn_marl.parallel_env(n_humans=5, robot_action="continuous")
print(continuous.action_space("robot_0"))  # Box(-1.0, 1.0, (2,), float32)
mixed = casn_marl.parallel_env(n_humans=(5, 10))
mixed.reset(seed=1000)
print(len(mixed.possible_agents), len(mixed.agents))  # 11 possible, 1 + 5 or 1 + 10 live
# --8<-- [end:variants]
assert continuous.action_space("robot_0").shape == (2,)
assert len(mixed.possible_agents) == 11 and len(mixed.agents) in (6, 11)

# %% [markdown]
# ## The human-policy registry
#
# Workers without an action in the step's dict move by the human policy, ORCA by default.

# %%
# --8<-- [start:registry]
print(casn_marl.available_human_policies())
# ['constant_velocity', 'linear', 'orca', 'rvo2', 'social_force', 'static']
env = casn_marl.parallel_env(n_humans=5, human_policy="social_force")
env.reset(seed=1000)
observations, rewards, terminations, truncations, infos = env.step({"robot_0": 0})
print(observations["worker_0"]["own"][2:4])  # worker 0's new velocity (vx, vy)
# --8<-- [end:registry]
assert {"orca", "social_force", "constant_velocity", "linear", "static"} <= set(
    casn_marl.available_human_policies()
)
assert np.linalg.norm(observations["worker_0"]["own"][2:4]) > 0  # it walks

# %% [markdown]
# ## Driving workers yourself
#
# An explicit action overrides the policy for that worker only. A worker's own
# observation is ``px, py, vx, vy, gx, gy, radius, v_pref``, its type one-hot and zone.

# %%
# --8<-- [start:override]
env = casn_marl.parallel_env(n_humans=5)  # ORCA for everyone ...
env.reset(seed=1000)
observations, *_ = env.step({"robot_0": 0, "worker_0": np.array([0.0, 0.0])})  # ... but 0
print(observations["worker_0"]["own"][2:4], observations["worker_1"]["own"][2:4])
# [0. 0.] and ORCA's velocity for worker 1
# --8<-- [end:override]
assert np.allclose(observations["worker_0"]["own"][2:4], 0.0)
assert np.linalg.norm(observations["worker_1"]["own"][2:4]) > 0


# %% [markdown]
# With ``human_policy=None`` nobody drives the workers: every live worker needs an action
# at every step (a missing one raises ``ValueError`` naming it).


# %%
# --8<-- [start:no_policy]
def to_goal(own: np.ndarray) -> np.ndarray:
    """Straight at the goal, at most v_pref, from a worker's own observation."""
    position, goal, v_pref = own[0:2], own[4:6], own[7]
    heading = goal - position
    distance = np.linalg.norm(heading)
    return heading * min(1.0, v_pref / distance) if distance > 0 else np.zeros(2)


env = casn_marl.parallel_env(n_humans=5, human_policy=None)
observations, infos = env.reset(seed=1000)
try:
    env.step({"robot_0": 0})
except ValueError as error:
    print(error)  # human_policy=None: every live worker needs an action; missing [...]
steps = 0
while env.agents:
    actions = {a: to_goal(observations[a]["own"]) for a in env.agents if a != "robot_0"}
    actions["robot_0"] = 25  # 1 m/s towards the goal
    observations, rewards, terminations, truncations, infos = env.step(actions)
    steps += 1
print(steps, casn_marl.metrics.Event(infos["robot_0"]["event"]).name)
# --8<-- [end:no_policy]
no_policy_steps = steps

# %% [markdown]
# ## The AEC version
#
# ``casn_marl.env`` is PettingZoo's ``parallel_to_aec`` of the same environment: agents act
# one after another and the world steps once all have acted. Every live agent must act
# (workers with a velocity), and a done agent steps with ``None``.

# %%
# --8<-- [start:aec]
aec = casn_marl.env(n_humans=5)
aec.reset(seed=1000)
turns = 0
for agent in aec.agent_iter():
    observation, reward, termination, truncation, info = aec.last()
    if termination or truncation:
        action = None
    elif agent == "robot_0":
        action = 25
    else:
        action = to_goal(observation["own"])
    aec.step(action)
    turns += 1
print(turns)  # 6 agents per step, plus one last turn each once done
# --8<-- [end:aec]
assert turns == 6 * (no_policy_steps + 1)  # the same episode as with human_policy=None

# %% [markdown]
# ## The Gymnasium single-agent view
#
# Only the robot acts; the workers follow the human policy. Same spaces, rewards and
# infos as the robot's in the PettingZoo view.

# %%
# --8<-- [start:gymnasium]
genv = gymnasium.make("casn_marl/CASN-v1", n_humans=5, human_policy="orca")
observation, info = genv.reset(seed=1000)
done, steps = False, 0
while not done:
    observation, reward, terminated, truncated, info = genv.step(25)
    done, steps = terminated or truncated, steps + 1
print(steps, casn_marl.metrics.Event(info["event"]).name)
genv.close()
# --8<-- [end:gymnasium]
gym_steps = steps
assert 1 <= gym_steps <= 97

# %% [markdown]
# ## TorchRL's ``PettingZooWrapper``
#
# The wrapper groups the agents by name (``robot`` and ``worker``). Under the wrapper every
# agent acts at every step, so the workers' velocities come from the TorchRL policy (here
# ``rollout`` samples random ones); for workers on a scripted policy inside a batched
# TorchRL environment, use ``casn_marl.torchrl.CASNEnv``.

# %%
HAS_TORCHRL = importlib.util.find_spec("torchrl") is not None
if HAS_TORCHRL:
    # --8<-- [start:torchrl]
    from torchrl.envs import PettingZooWrapper

    tenv = PettingZooWrapper(casn_marl.parallel_env(n_humans=5), use_mask=True, done_on_any=False)
    print(tenv.group_map)  # {'robot': ['robot_0'], 'worker': ['worker_0', ..., 'worker_4']}
    data = tenv.rollout(5 if FAST else 50)
    print(data["next", "robot", "info", "min_separation"].shape)  # [T, 1]

    # Crowd sizes that vary between episodes: every possible agent appears at reset
    padded = casn_marl.parallel_env(n_humans=(5, 10), pad_agents=True)
    tenv = PettingZooWrapper(padded, use_mask=True, done_on_any=False)
    data = tenv.rollout(5 if FAST else 50)
    print(data["worker", "mask"].shape)  # [T, 10]: False for the slots absent from an episode
    # --8<-- [end:torchrl]
    assert data["worker", "mask"].shape[-1] == 10
    wrapper_groups = ",".join(sorted(tenv.group_map))
else:
    wrapper_groups = "skipped"

print(
    f"OK pettingzoo_usage policies={','.join(casn_marl.available_human_policies())} "
    f"no_policy_steps={no_policy_steps} aec_turns={turns} gym_steps={gym_steps} "
    f"wrapper_groups={wrapper_groups}"
)
