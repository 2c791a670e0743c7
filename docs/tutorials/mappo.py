# %% [markdown]
# # Train the workers with TorchRL's MAPPO
#
# A MAPPO loop in the shape of TorchRL's multi-agent PPO example (MultiAgentMLP actor
# and centralised critic, ClipPPOLoss with GAE, a Collector), written against
# TorchRL's public pieces. The workers learn to cross while an ORCA robot is scripted:
# only the env construction is specific to casn-marl (the group is named ``"agents"``,
# as in TorchRL's VMAS examples). Run it from the repository root:
#
#     python docs/tutorials/mappo.py
#
# ``CASN_DOCS_FAST=1`` (the test suite) trains for two small batches.

# %%
import os
import time
from pathlib import Path

import torch
from tensordict.nn import TensorDictModule
from tensordict.nn.distributions import NormalParamExtractor
from torch import nn
from torchrl.collectors import Collector
from torchrl.data import LazyTensorStorage, SamplerWithoutReplacement, TensorDictReplayBuffer
from torchrl.envs import RewardSum, TransformedEnv
from torchrl.envs.utils import ExplorationType, RandomPolicy, check_env_specs, set_exploration_type
from torchrl.modules import MultiAgentMLP, ProbabilisticActor, TanhNormal, ValueOperator
from torchrl.objectives import ClipPPOLoss, ValueEstimators

from casn_marl.torchrl import CASNEnv, RelativeWorkerObservation

FAST = os.environ.get("CASN_DOCS_FAST") == "1"
torch.manual_seed(0)
torch.set_num_threads(1)
num_envs = 16 if FAST else 64
frames_per_batch = 512 if FAST else 6_400
n_iters = 2 if FAST else int(os.environ.get("CASN_MAPPO_ITERS", "110"))
test_envs = 16 if FAST else 200

# %% [markdown]
# ## The env: the only casn-marl lines
#
# `workers_as_agents=True` makes the workers one group of agents (`worker_group="agents"`
# names it as VMAS does), each done at its own goal, with a dense reward: progress toward
# the goal, a bonus there, penalties for collisions with other workers and with the robot,
# and one for steering into another worker (`worker_course_weight`, 1 by default).
# `robot_policy="orca"` scripts the robot (its action and reward leave the specs),
# `observation_mode="flat"` gives one vector per agent for `MultiAgentMLP`, and
# `info_dtype=torch.float32` makes every info entry a float that a logger can average.


# %%
# --8<-- [start:env]
def make_env(num_envs, seed):
    return CASNEnv(
        num_envs=num_envs,
        n_humans=5,  # 5 worker agents: max_humans follows n_humans
        workers_as_agents=True,
        worker_group="agents",
        robot_policy="orca",
        observation_mode="flat",
        info_dtype=torch.float32,
        seed=seed,
    )


group = "agents"
base = make_env(num_envs, seed=0)
env = TransformedEnv(
    base, RewardSum(in_keys=[base.reward_key], out_keys=[(group, "episode_reward")])
)
check_env_specs(env)
print(env.group_map)  # {'agents': ['worker_0', ..., 'worker_4']}
print(env.observation_spec[group, "observation"].shape)  # [num_envs, 5, 48]
# --8<-- [end:env]
assert env.n_agents == 5 and env.reward_key == (group, "reward")
obs_dim = env.observation_spec[group, "observation"].shape[-1]
assert obs_dim == 12 + 6 * 6

# %% [markdown]
# ## Policy, critic, collector and loss: TorchRL's pieces, unchanged


# %%
# --8<-- [start:relative]
relative = RelativeWorkerObservation(env.n_agents + 1)  # the other workers and the robot
# --8<-- [end:relative]


# %%
# --8<-- [start:model]
action_spec = env.full_action_spec_unbatched[env.action_key]
actor_net = nn.Sequential(
    relative,
    MultiAgentMLP(
        n_agent_inputs=obs_dim,
        n_agent_outputs=2 * action_spec.shape[-1],
        n_agents=env.n_agents,
        centralised=False,
        share_params=True,
        depth=2,
        num_cells=128,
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
    nn.Sequential(
        relative,
        MultiAgentMLP(
            n_agent_inputs=obs_dim,
            n_agent_outputs=1,
            n_agents=env.n_agents,
            centralised=True,  # MAPPO: every worker's value sees the whole group
            share_params=True,
            depth=2,
            num_cells=128,
            activation_class=nn.Tanh,
        ),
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
optim = torch.optim.Adam(loss.parameters(), 5e-4)
# --8<-- [end:model]


# %% [markdown]
# ## Goal rate and collisions
#
# Every worker carries its own events under `(group, "info")`: `at_goal`, `arrived`,
# `collision_worker`, `collision_robot`. The goal rate of an episode is the share of its
# workers at their goal on its last step (a worker at its goal is done and stays there).


# %%
# --8<-- [start:evaluate]
def evaluate(actor=None, seed=10**6, exploration=ExplorationType.DETERMINISTIC):
    """Goal rate and worker-worker collisions (steps overlapping another worker, per worker
    and episode) over the first episode of each of ``test_envs`` fresh envs (seeds no
    training episode played); ``actor`` None: uniform random actions, ``"orca"``: the
    env's ORCA workers."""
    test = make_env(test_envs, seed)
    if actor == "orca":
        actor = lambda *_: test.world.policy_actions()  # noqa: E731
    actor = RandomPolicy(test.full_action_spec) if actor is None else actor
    with torch.no_grad(), set_exploration_type(exploration):
        data = test.rollout(test.max_steps, actor, break_when_any_done=False)
    done = data["next", "done"][..., 0]  # [E, T]
    first = done.int().argmax(1)  # every first episode ends by the timeout
    mask = data[group, "mask"]  # [E, T, N]
    info = data["next", group, "info"]
    last = torch.arange(test_envs)
    at_goal = info["at_goal"][last, first].bool() & mask[last, first]
    # The worker-steps of those episodes, until each worker is done.
    playing = (torch.arange(done.shape[1]) <= first[:, None])[..., None] & mask
    playing &= ~data[group, "done"][..., 0]
    workers = mask[last, first].sum().item()
    # Steps spent overlapping another worker, per worker and episode.
    collisions = info["collision_worker"][playing].sum().item() / workers
    return at_goal.sum().item() / workers, collisions


random_rate, random_collisions = evaluate()
print(f"random workers: goal rate {random_rate:.3f}, collisions {random_collisions:.3f}")
orca_rate, orca_collisions = evaluate("orca")
print(f"ORCA workers: goal rate {orca_rate:.3f}, collisions {orca_collisions:.3f}")
# --8<-- [end:evaluate]

# %% [markdown]
# ## The loop, with a logger that averages every info entry

# %%
# --8<-- [start:loop]
curve = []  # (frames, goal rate of the episodes that ended in the batch)
checks = []  # (frames, goal rate, collisions) of evaluate(policy) every 10 iterations
start = time.perf_counter()
for i, data in enumerate(collector):
    with torch.no_grad():
        loss.value_estimator(
            data, params=loss.critic_network_params, target_params=loss.target_critic_network_params
        )
    # A worker done before the step (at its goal) acts for nothing: no advantage to learn.
    data["advantage"] = data["advantage"].masked_fill(data[group, "done"], 0.0)
    buffer.extend(data.reshape(-1))
    for _ in range(4):  # epochs
        for _ in range(4):  # minibatches
            terms = loss(buffer.sample())
            total = terms["loss_objective"] + terms["loss_critic"] + terms["loss_entropy"]
            total.backward()
            torch.nn.utils.clip_grad_norm_(loss.parameters(), 1.0)
            optim.step()
            optim.zero_grad()
    collector.update_policy_weights_()
    # What TorchRL's multi-agent logging does: the mean of every info entry.
    info = {k: v.mean().item() for k, v in data["next", group, "info"].items()}
    done = data["next", "done"][..., 0]
    ended = data["next", group, "info", "at_goal"][done].bool() & data[group, "mask"][done]
    rate = ended.sum().item() / max(data[group, "mask"][done].sum().item(), 1)
    curve.append(((i + 1) * frames_per_batch, rate))
    print(
        f"iteration {i}: worker reward {data['next', group, 'reward'].mean():.3f}, "
        f"episodes {int(done.sum())}, goal rate {rate:.3f}, "
        f"worker collisions {info['collision_worker']:.4f}, "
        f"{time.perf_counter() - start:.0f} s",
        flush=True,
    )
    if (i + 1) % 10 == 0:
        checks.append(((i + 1) * frames_per_batch, *evaluate(policy)))
        print(f"  evaluation: goal rate {checks[-1][1]:.3f}, collisions {checks[-1][2]:.3f}")
# --8<-- [end:loop]
collector.shutdown()
wall = time.perf_counter() - start
goal_rate, collisions = evaluate(policy)
print(f"trained workers: goal rate {goal_rate:.3f}, collisions {collisions:.3f}")
sampled_rate, sampled_collisions = evaluate(policy, exploration=ExplorationType.RANDOM)
print(
    f"trained, sampled actions: goal rate {sampled_rate:.3f}, collisions {sampled_collisions:.3f}"
)
if os.environ.get("CASN_MAPPO_SAVE"):
    torch.save(policy.state_dict(), os.environ["CASN_MAPPO_SAVE"])
print(
    f"frames {n_iters * frames_per_batch}, wall time {wall:.0f} s, CPU {time.process_time():.0f} s"
)

# %% [markdown]
# ## The learning curve, and a frame of env 0

# %%
out = os.environ.get("CASN_DOCS_OUT")
picture = Path(out) / "mappo_curve.png" if out else Path("docs/assets/mappo_curve.png")
if out or not FAST:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax, bx) = plt.subplots(1, 2, figsize=(10, 3.6))
    ax.plot([f for f, _ in curve], [r for _, r in curve], label="training episodes")
    ax.plot([c[0] for c in checks], [c[1] for c in checks], "o-", label="evaluation")
    ax.axhline(random_rate, color="grey", ls="--", label="random workers")
    ax.set_xlabel("frames")
    ax.set_ylabel("goal rate")
    ax.set_ylim(0, 1.02)
    ax.legend(loc="lower right")
    ax.set_title("MAPPO workers, scripted ORCA robot")
    bx.plot([c[0] for c in checks], [c[2] for c in checks], "o-", label="MAPPO (evaluation)")
    bx.axhline(random_collisions, color="grey", ls="--", label="random workers")
    bx.axhline(orca_collisions, color="black", ls=":", label="ORCA workers")
    bx.set_xlabel("frames")
    bx.set_ylabel("steps overlapping a worker")
    bx.legend(loc="upper right")
    bx.set_title("worker-worker collisions, per worker and episode")
    fig.tight_layout()
    fig.savefig(picture, dpi=100)
frame = env.render()
print(
    f"OK mappo iterations={i + 1} frame={frame.shape[1]}x{frame.shape[0]} info={len(info)} "
    f"goal_rate={goal_rate:.3f} random_goal_rate={random_rate:.3f} "
    f"collisions={collisions:.3f} random_collisions={random_collisions:.3f} "
    f"orca_collisions={orca_collisions:.3f}"
)
