# %% [markdown]
# # Co-train the robot and the workers
#
# The MAPPO loop of `docs/tutorials/mappo.py` with the robot as a second learning group:
# both groups act, each with its own TorchRL actor, critic and `ClipPPOLoss`, on one
# collector. The robot commands continuous velocities (`robot_action="continuous"`) and
# gets the world's reward (CrowdNav's success, collision and discomfort terms); the
# workers get their dense reward. Run it from the repository root:
#
#     python docs/tutorials/cotrain.py
#
# ``CASN_DOCS_FAST=1`` (the test suite) trains for two small batches.

# %%
import os
import time

import torch
from tensordict.nn import TensorDictModule, TensorDictSequential
from tensordict.nn.distributions import NormalParamExtractor
from torch import nn
from torchrl.collectors import Collector
from torchrl.data import LazyTensorStorage, SamplerWithoutReplacement, TensorDictReplayBuffer
from torchrl.envs.utils import ExplorationType, check_env_specs, set_exploration_type
from torchrl.modules import MultiAgentMLP, ProbabilisticActor, TanhNormal, ValueOperator
from torchrl.objectives import ClipPPOLoss, ValueEstimators

from casn_marl.robot_policies import ORCARobot
from casn_marl.torchrl import CASNEnv, RelativeWorkerObservation

FAST = os.environ.get("CASN_DOCS_FAST") == "1"
torch.manual_seed(0)
torch.set_num_threads(1)
num_envs = 16 if FAST else 64
frames_per_batch = 512 if FAST else 6_400
n_iters = 2 if FAST else int(os.environ.get("CASN_COTRAIN_ITERS", "90"))
test_envs = 16 if FAST else 200


# %%
# --8<-- [start:env]
def make_env(num_envs, seed):
    return CASNEnv(
        num_envs=num_envs,
        n_humans=5,
        workers_as_agents=True,
        worker_group="agents",
        robot_action="continuous",  # a velocity, like the workers'
        observation_mode="flat",
        info_dtype=torch.float32,
        seed=seed,
    )


env = make_env(num_envs, seed=0)
check_env_specs(env)
print(env.group_map)  # {'robot': ['robot_0'], 'agents': ['worker_0', ..., 'worker_4']}
# --8<-- [end:env]
assert env.action_keys == [("agents", "action"), ("robot", "action")]


# %%
# --8<-- [start:groups]
def group_modules(group, pre):
    """A TanhNormal actor and a centralised critic for one group, with its PPO loss."""
    n = len(env.group_map[group])
    dim = env.observation_spec[group, "observation"].shape[-1]
    action = env.full_action_spec_unbatched[group, "action"]

    def mlp(outputs, centralised):
        return MultiAgentMLP(
            n_agent_inputs=dim,
            n_agent_outputs=outputs,
            n_agents=n,
            centralised=centralised,
            share_params=True,
            depth=2,
            num_cells=128,
            activation_class=nn.Tanh,
        )

    actor = ProbabilisticActor(
        TensorDictModule(
            nn.Sequential(pre, mlp(2 * action.shape[-1], False), NormalParamExtractor()),
            in_keys=[(group, "observation")],
            out_keys=[(group, "loc"), (group, "scale")],
        ),
        spec=env.full_action_spec_unbatched[group, "action"],
        in_keys=[(group, "loc"), (group, "scale")],
        out_keys=[(group, "action")],
        distribution_class=TanhNormal,
        distribution_kwargs={"low": action.space.low, "high": action.space.high},
        return_log_prob=True,
        log_prob_key=(group, "log_prob"),
    )
    critic = ValueOperator(
        nn.Sequential(pre, mlp(1, True)),
        in_keys=[(group, "observation")],
        out_keys=[(group, "state_value")],
    )
    loss = ClipPPOLoss(actor_network=actor, critic_network=critic, entropy_coeff=1e-3)
    loss.set_keys(
        reward=(group, "reward"),
        action=(group, "action"),
        sample_log_prob=(group, "log_prob"),
        value=(group, "state_value"),
        advantage=(group, "advantage"),
        value_target=(group, "value_target"),
        done=(group, "done"),
        terminated=(group, "terminated"),
    )
    loss.make_value_estimator(ValueEstimators.GAE, gamma=0.99, lmbda=0.95)
    return actor, loss


workers, worker_loss = group_modules("agents", RelativeWorkerObservation(6))
robot, robot_loss = group_modules("robot", nn.Identity())  # its rows are relative already
policy = TensorDictSequential(workers, robot)
# --8<-- [end:groups]


# %% [markdown]
# ## The robot starts from ORCA's behaviour
#
# The robot's only reward for moving is reaching its goal 8 m away, which a randomly
# initialised policy almost never does in 24 s. So its actor first imitates the ORCA
# robot for a few hundred gradient steps (the maximum likelihood of ORCA's velocities,
# on a few ORCA episodes), and PPO takes it from there.


# %%
# --8<-- [start:imitation]
def imitate_orca(actor, episodes=2, epochs=300):
    """Fit ``actor`` (the robot's) to the ORCA robot's velocities in ORCA crowds."""
    demo = make_env(num_envs, seed=10**5)
    teacher = ORCARobot()

    def orca(*_):  # both groups scripted: ORCA workers, the ORCA robot
        return demo.world.policy_actions(), teacher(demo.world)[:, None, :]

    with torch.no_grad():
        data = torch.cat([demo.rollout(demo.max_steps, orca) for _ in range(episodes)], 1)
    data = data.reshape(-1)  # ORCA's robot walks to its goal and stands there
    target = data["robot", "action"].clamp(-0.999, 0.999)  # inside TanhNormal's support
    fit = torch.optim.Adam(actor.parameters(), 1e-3)
    for _ in range(epochs if not FAST else 2):
        batch = torch.randint(len(data), (256,))
        nll = -actor.get_dist(data[batch]).log_prob(target[batch]).mean()
        fit.zero_grad()
        nll.backward()
        fit.step()
    return nll.item(), len(data)


nll, samples = imitate_orca(robot)
print(f"robot imitation: {samples} ORCA steps, negative log-likelihood {nll:.3f}")
# --8<-- [end:imitation]
losses = {"agents": worker_loss, "robot": robot_loss}
params = [p for loss in losses.values() for p in loss.parameters()]
optim = torch.optim.Adam(params, 5e-4)
collector = Collector(
    env, policy, frames_per_batch=frames_per_batch, total_frames=frames_per_batch * n_iters
)
buffer = TensorDictReplayBuffer(
    storage=LazyTensorStorage(frames_per_batch),
    sampler=SamplerWithoutReplacement(),
    batch_size=frames_per_batch // 4,
)


# %%
def evaluate(actor, seed=10**6, exploration=ExplorationType.DETERMINISTIC):
    """Over the first episode of ``test_envs`` fresh envs: the workers' goal rate and
    worker-worker collisions (steps overlapping another worker, per worker and episode),
    the robot's success rate (at its goal on some step), its collision rate (a collision
    with a worker on some step) and the time it first reached its goal (s, mean over
    successes)."""
    test = make_env(test_envs, seed)
    with torch.no_grad(), set_exploration_type(exploration):
        data = test.rollout(test.max_steps, actor, break_when_any_done=False)
    done = data["next", "done"][..., 0]  # [E, T]
    first = done.int().argmax(1)
    within = torch.arange(done.shape[1]) <= first[:, None]  # [E, T]
    mask = data["agents", "mask"]
    info = data["next", "agents", "info"]
    last = torch.arange(test_envs)
    workers = mask[last, first].sum().item()
    at_goal = info["at_goal"][last, first].bool() & mask[last, first]
    playing = within[..., None] & mask & ~data["agents", "done"][..., 0]
    robot = data["next", "robot", "info"]
    success = (robot["success"][..., 0].bool() & within).any(1)
    collided = (robot["collision"][..., 0].bool() & within).any(1)
    reached = (robot["success"][..., 0].bool() & within).int().argmax(1).float()
    return {
        "goal_rate": at_goal.sum().item() / workers,
        "collisions": info["collision_worker"][playing].sum().item() / workers,
        "robot_success": success.float().mean().item(),
        "robot_collision": collided.float().mean().item(),
        "robot_time": ((reached[success] + 1) * test.config.time_step).mean().item(),
    }


before = evaluate(policy)
print("before co-training (imitated robot, untrained workers):", before)

# %%
curve = []  # (frames, worker goal rate, robot at its goal) of the episodes that ended
start = time.perf_counter()
for i, data in enumerate(collector):
    with torch.no_grad():
        for loss in losses.values():
            loss.value_estimator(
                data,
                params=loss.critic_network_params,
                target_params=loss.target_critic_network_params,
            )
    # A worker already at its goal acts for nothing: no advantage to learn.
    advantage = data["agents", "advantage"]
    data["agents", "advantage"] = advantage.masked_fill(data["agents", "done"], 0.0)
    buffer.extend(data.reshape(-1))
    for _ in range(4 * 4):  # 4 epochs of 4 minibatches
        batch = buffer.sample()
        total = 0
        for loss in losses.values():
            terms = loss(batch)
            total = total + terms["loss_objective"] + terms["loss_critic"] + terms["loss_entropy"]
        total.backward()
        torch.nn.utils.clip_grad_norm_(params, 1.0)
        optim.step()
        optim.zero_grad()
    collector.update_policy_weights_()
    done = data["next", "done"][..., 0]
    ended = data["next", "agents", "info", "at_goal"][done].bool() & data["agents", "mask"][done]
    rate = ended.sum().item() / max(data["agents", "mask"][done].sum().item(), 1)
    at_end = data["next", "robot", "episode", "success"][..., 0][done]  # robot at its goal
    curve.append(((i + 1) * frames_per_batch, rate, at_end.float().mean().item()))
    print(
        f"iteration {i}: worker goal rate {rate:.3f}, robot at its goal at the end "
        f"{curve[-1][2]:.3f}, robot reward {data['next', 'robot', 'reward'].mean():.3f}, "
        f"{time.perf_counter() - start:.0f} s",
        flush=True,
    )
collector.shutdown()
wall = time.perf_counter() - start
trained = evaluate(policy)
print("trained, deterministic:", {k: round(v, 3) for k, v in trained.items()})
sampled = evaluate(policy, exploration=ExplorationType.RANDOM)
print("trained, sampled:", {k: round(v, 3) for k, v in sampled.items()})
print(
    f"frames {n_iters * frames_per_batch}, wall time {wall:.0f} s, CPU {time.process_time():.0f} s"
)
print(
    f"OK cotrain iterations={i + 1} goal_rate={trained['goal_rate']:.3f} "
    f"collisions={trained['collisions']:.3f} robot_success={trained['robot_success']:.3f} "
    f"robot_collision={trained['robot_collision']:.3f}"
)
