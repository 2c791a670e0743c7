# %% [markdown]
# # Train with TorchRL's MAPPO
#
# A MAPPO loop in the shape of TorchRL's multi-agent PPO example (MultiAgentMLP actor
# and centralised critic, ClipPPOLoss with GAE, a Collector), written against
# TorchRL's public pieces. The workers learn to cross while an ORCA robot is scripted:
# besides the group name, only the env construction is specific to casn-marl. Run it from
# the repository root:
#
#     python docs/tutorials/mappo.py
#
# ``CASN_DOCS_FAST=1`` (the test suite) trains for two small batches.

# %%
import os

import torch
from tensordict.nn import TensorDictModule
from tensordict.nn.distributions import NormalParamExtractor
from torch import nn
from torchrl.collectors import Collector
from torchrl.data import LazyTensorStorage, SamplerWithoutReplacement, TensorDictReplayBuffer
from torchrl.envs import RewardSum, TransformedEnv
from torchrl.envs.utils import check_env_specs
from torchrl.modules import MultiAgentMLP, ProbabilisticActor, TanhNormal, ValueOperator
from torchrl.objectives import ClipPPOLoss, ValueEstimators

from casn_marl.torchrl import CASNEnv

FAST = os.environ.get("CASN_DOCS_FAST") == "1"
torch.manual_seed(0)
torch.set_num_threads(1)
frames_per_batch = 512 if FAST else 6_000
n_iters = 2 if FAST else 20

# %% [markdown]
# ## The env: the only casn-marl lines
#
# `workers_as_agents=True` makes the workers one group, `robot_policy="orca"` scripts the
# robot (its action and reward leave the specs), `observation_mode="flat"` gives one vector
# per agent for `MultiAgentMLP`, `info_dtype=torch.float32` makes every info entry a
# float that a logger can average, and `worker_goal_reward` gives each worker a reward for
# reaching its goal (0 by default: the workers' reward would be 0 everywhere).

# %%
# --8<-- [start:env]
group = "worker"  # TorchRL's examples call their group "agents"
env = CASNEnv(
    num_envs=32 if FAST else 64,
    n_humans=5,
    max_humans=5,
    workers_as_agents=True,
    robot_policy="orca",
    observation_mode="flat",
    info_dtype=torch.float32,
    worker_goal_reward=1.0,
    seed=0,
)
env = TransformedEnv(env, RewardSum(in_keys=[env.reward_key], out_keys=[(group, "episode_reward")]))
check_env_specs(env)
print(env.group_map)  # {'worker': ['worker_0', ..., 'worker_4']}
print(env.observation_spec[group, "observation"].shape)  # [num_envs, 5, 48]
# --8<-- [end:env]
assert env.n_agents == 5 and env.reward_key == (group, "reward")
obs_dim = env.observation_spec[group, "observation"].shape[-1]
assert obs_dim == 12 + 6 * 6

# %% [markdown]
# ## Policy, critic, collector and loss: TorchRL's pieces, unchanged

# %%
# --8<-- [start:model]
action_spec = env.full_action_spec_unbatched[env.action_key]
actor_net = nn.Sequential(
    MultiAgentMLP(
        n_agent_inputs=obs_dim,
        n_agent_outputs=2 * action_spec.shape[-1],
        n_agents=env.n_agents,
        centralised=False,
        share_params=True,
        depth=2,
        num_cells=64,
        activation_class=nn.Tanh,
    ),
    NormalParamExtractor(),
)
policy = ProbabilisticActor(
    TensorDictModule(
        actor_net, in_keys=[(group, "observation")], out_keys=[(group, "loc"), (group, "scale")]
    ),
    spec=env.full_action_spec_unbatched,
    in_keys=[(group, "loc"), (group, "scale")],
    out_keys=[env.action_key],
    distribution_class=TanhNormal,
    distribution_kwargs={"low": action_spec.space.low, "high": action_spec.space.high},
    return_log_prob=True,
)
critic = ValueOperator(
    MultiAgentMLP(
        n_agent_inputs=obs_dim,
        n_agent_outputs=1,
        n_agents=env.n_agents,
        centralised=True,  # MAPPO: every worker's value sees the whole group
        share_params=True,
        depth=2,
        num_cells=64,
        activation_class=nn.Tanh,
    ),
    in_keys=[(group, "observation")],
)
collector = Collector(
    env, policy, frames_per_batch=frames_per_batch, total_frames=frames_per_batch * n_iters
)
buffer = TensorDictReplayBuffer(
    storage=LazyTensorStorage(frames_per_batch),
    sampler=SamplerWithoutReplacement(),
    batch_size=frames_per_batch // 4,
)
loss = ClipPPOLoss(actor_network=policy, critic_network=critic, entropy_coeff=1e-3)
loss.set_keys(
    reward=env.reward_key,
    action=env.action_key,
    done=(group, "done"),
    terminated=(group, "terminated"),
)
loss.make_value_estimator(ValueEstimators.GAE, gamma=0.99, lmbda=0.95)
optim = torch.optim.Adam(loss.parameters(), 3e-4)
# --8<-- [end:model]

# %% [markdown]
# ## The loop, with a logger that averages every info entry

# %%
# --8<-- [start:loop]
for i, data in enumerate(collector):
    with torch.no_grad():
        loss.value_estimator(
            data, params=loss.critic_network_params, target_params=loss.target_critic_network_params
        )
    buffer.extend(data.reshape(-1))
    for _ in range(2):  # epochs
        for _ in range(4):  # minibatches
            terms = loss(buffer.sample())
            total = terms["loss_objective"] + terms["loss_critic"] + terms["loss_entropy"]
            total.backward()
            torch.nn.utils.clip_grad_norm_(loss.parameters(), 1.0)
            optim.step()
            optim.zero_grad()
    collector.update_policy_weights_()
    # What TorchRL's multi-agent logging does: the mean of every info entry.
    info = {k: v.mean().item() for k, v in data["next", "robot", "info"].items()}
    done = data["next", "done"][..., 0]
    episode_reward = data["next", group, "episode_reward"].mean(-2)[done]
    print(
        f"iteration {i}: worker reward {data['next', group, 'reward'].mean():.3f}, "
        f"episodes {int(done.sum())}, episode reward "
        f"{episode_reward.mean().item() if done.any() else float('nan'):.2f}, "
        f"robot collisions {info['collision']:.3f}, violations {info['violation']:.3f}"
    )
# --8<-- [end:loop]
collector.shutdown()

# %% [markdown]
# ## A frame of env 0

# %%
frame = env.render()
print(f"OK mappo iterations={i + 1} frame={frame.shape[1]}x{frame.shape[0]} info={len(info)}")
