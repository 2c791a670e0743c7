# %% [markdown]
# # Use with Gymnasium vector envs and CleanRL-style loops
#
# The robot's side of the crowd as a Gymnasium id: `gymnasium.make_vec` sub-envs that
# play distinct crowds in every episode, a PPO loop in the single-file style of CleanRL
# (only the env id and its keywords are casn-marl's), and SuperSuit's vector wrappers on
# the PettingZoo view. Run it from the repository root:
#
#     python docs/tutorials/gym_vector.py
#
# ``CASN_DOCS_FAST=1`` (the test suite) trains for two short iterations.

# %%
import importlib.util
import os

import gymnasium
import numpy as np
import torch
from torch import nn
from torch.distributions import Categorical

import casn_marl

FAST = os.environ.get("CASN_DOCS_FAST") == "1"
torch.manual_seed(0)
torch.set_num_threads(1)
short = {"time_limit": 6.0} if FAST else {}  # 21-step episodes in the test suite

# %% [markdown]
# ## Vector envs play distinct crowds
#
# `make_vec` seeds sub-env `i` with `seed + i` and later resets it without a seed; each
# unseeded reset plays the next seed of that seed's own stream (`S + k * 2**32`), so no
# sub-env replays another's crowds.

# %%
# --8<-- [start:vector]
num_envs = 4
envs = gymnasium.make_vec(
    "casn_marl/CASN-v1",
    num_envs=num_envs,
    vectorization_mode="sync",
    n_humans=5,
    observation_mode="flat",  # one float32 vector: what an MLP agent reads
    **short,
)
print(envs.single_observation_space)  # Box(-inf, inf, (66,), float32)
print(envs.single_action_space)  # Discrete(81)
obs, infos = envs.reset(seed=1)
played = [e.unwrapped.episode_seed for e in envs.envs]  # [1, 2, 3, 4]
# --8<-- [end:vector]
assert obs.shape == (num_envs, 66) and obs.dtype == np.float32

# %% [markdown]
# ## A CleanRL-style PPO loop

# %%
# --8<-- [start:ppo]
num_steps = 32 if FAST else 128
iterations = 2 if FAST else 50
gamma, gae_lambda, clip_coef = 0.99, 0.95, 0.2


def layer(i, o, std=2**0.5):
    linear = nn.Linear(i, o)
    nn.init.orthogonal_(linear.weight, std)
    nn.init.zeros_(linear.bias)
    return linear


class Agent(nn.Module):
    def __init__(self, envs):
        super().__init__()
        n_obs = int(np.prod(envs.single_observation_space.shape))
        n_act = envs.single_action_space.n
        self.critic = nn.Sequential(
            layer(n_obs, 64), nn.Tanh(), layer(64, 64), nn.Tanh(), layer(64, 1, 1.0)
        )
        self.actor = nn.Sequential(
            layer(n_obs, 64), nn.Tanh(), layer(64, 64), nn.Tanh(), layer(64, n_act, 0.01)
        )

    def value(self, x):
        return self.critic(x)

    def act(self, x, action=None):
        dist = Categorical(logits=self.actor(x))
        if action is None:
            action = dist.sample()
        return action, dist.log_prob(action), dist.entropy(), self.critic(x)


agent = Agent(envs)
optimizer = torch.optim.Adam(agent.parameters(), lr=2.5e-4, eps=1e-5)
obs_buf = torch.zeros((num_steps, num_envs, *envs.single_observation_space.shape))
act_buf = torch.zeros((num_steps, num_envs), dtype=torch.int64)
logp_buf, rew_buf, done_buf, val_buf = (torch.zeros((num_steps, num_envs)) for _ in range(4))
next_obs, next_done = torch.as_tensor(obs), torch.zeros(num_envs)
outcomes = {"success": 0, "collision": 0, "timeout": 0}
for iteration in range(iterations):
    for step in range(num_steps):
        obs_buf[step], done_buf[step] = next_obs, next_done
        with torch.no_grad():
            action, logp, _, value = agent.act(next_obs)
        act_buf[step], logp_buf[step], val_buf[step] = action, logp, value.flatten()
        obs, reward, term, trunc, infos = envs.step(action.numpy())
        for i in np.flatnonzero(term | trunc):  # the per-step infos hold the outcome
            outcomes[next(k for k in outcomes if infos[k][i])] += 1
        for e in envs.envs:  # the seed of each sub-env's episode (new after an autoreset)
            if e.unwrapped.episode_seed not in played[-num_envs:]:
                played.append(e.unwrapped.episode_seed)
        rew_buf[step] = torch.as_tensor(reward, dtype=torch.float32)
        next_obs, next_done = torch.as_tensor(obs), torch.as_tensor(term | trunc).float()
    with torch.no_grad():  # GAE
        advantages = torch.zeros_like(rew_buf)
        last, next_value = 0.0, agent.value(next_obs).flatten()
        for t in reversed(range(num_steps)):
            alive = 1.0 - (next_done if t == num_steps - 1 else done_buf[t + 1])
            nv = next_value if t == num_steps - 1 else val_buf[t + 1]
            delta = rew_buf[t] + gamma * nv * alive - val_buf[t]
            advantages[t] = last = delta + gamma * gae_lambda * alive * last
        returns = advantages + val_buf
    b_obs, b_act = obs_buf.reshape(-1, obs_buf.shape[-1]), act_buf.reshape(-1)
    b_logp, b_adv, b_ret = logp_buf.reshape(-1), advantages.reshape(-1), returns.reshape(-1)
    for _ in range(4):  # epochs over 4 minibatches
        for mb in torch.randperm(b_obs.shape[0]).chunk(4):
            _, logp, entropy, value = agent.act(b_obs[mb], b_act[mb])
            ratio = (logp - b_logp[mb]).exp()
            adv = (b_adv[mb] - b_adv[mb].mean()) / (b_adv[mb].std() + 1e-8)
            pg = torch.max(-adv * ratio, -adv * ratio.clamp(1 - clip_coef, 1 + clip_coef))
            loss = pg.mean() + 0.5 * (value.flatten() - b_ret[mb]).pow(2).mean()
            loss = loss - 0.01 * entropy.mean()
            optimizer.zero_grad()
            loss.backward()
            nn.utils.clip_grad_norm_(agent.parameters(), 0.5)
            optimizer.step()
    print(f"iteration {iteration}: mean reward {rew_buf.mean():.4f}, outcomes {outcomes}")
envs.close()
# --8<-- [end:ppo]
episodes = sum(outcomes.values())
# Every episode started so far had its own seed: no sub-env replayed another's crowd.
assert episodes > 0 and len(played) > num_envs and len(set(played)) == len(played)

# %% [markdown]
# ## SuperSuit's vector wrappers on the PettingZoo view
#
# SuperSuit stacks agents into one vector env and needs every agent to share the same
# spaces: give the robot continuous velocities (a `Box(2)`, like the workers') and pad
# the observations to the longest (the robot's).

# %%
supersuit_envs = 0
if importlib.util.find_spec("supersuit") is not None:
    # --8<-- [start:supersuit]
    import supersuit as ss

    pz = casn_marl.parallel_env(n_humans=5, observation_mode="flat", robot_action="continuous")
    vec = ss.pettingzoo_env_to_vec_env_v1(ss.pad_observations_v0(pz))
    vec = ss.concat_vec_envs_v1(vec, 2, num_cpus=0, base_class="gymnasium")
    obs, infos = vec.reset(seed=0)
    print(obs.shape)  # (12, 66): 2 envs x 6 agents
    for _ in range(5):
        actions = np.stack([vec.action_space.sample() for _ in range(vec.num_envs)])
        obs, rewards, terminations, truncations, infos = vec.step(actions)
    # --8<-- [end:supersuit]
    assert obs.shape == (12, 66)
    supersuit_envs = vec.num_envs
    vec.close()

print(
    f"OK gym_vector episodes={episodes} started={len(played)} distinct={len(set(played))} "
    f"supersuit_agents={supersuit_envs}"
)
