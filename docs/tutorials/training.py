# %% [markdown]
# # Training with TorchRL
#
# A complete DQN loop on the batched ``CASNEnv``, written with TorchRL's own pieces
# (``Collector``, ``TensorDictReplayBuffer``, ``DQNLoss``, ``EGreedyModule``,
# ``SoftUpdate``) and the SARL Q-network, logging the paper's per-zone metrics from the
# collected TensorDicts; then the packaged trainer behind ``casn train``: its run
# directory, resuming, the saved policy and its evaluation. Run it from the repository
# root:
#
#     python docs/tutorials/training.py
#
# ``CASN_DOCS_FAST=1`` (the test suite) uses tiny budgets and straight-walking workers.
# ``CASN_DOCS_OUT`` names the output folder (default: a new temporary folder).

# %%
# --8<-- [start:imports]
import os
import tempfile
from pathlib import Path

import torch
from tensordict.nn import TensorDictSequential
from torchrl.collectors import Collector
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from torchrl.modules import EGreedyModule
from torchrl.objectives import DQNLoss, SoftUpdate

from casn_marl.checkpoint import load_checkpoint
from casn_marl.evaluation import evaluate
from casn_marl.metrics import summarize
from casn_marl.models import make_qvalue_actor
from casn_marl.robot_policies import resolve_policy
from casn_marl.torchrl import CASNEnv
from casn_marl.training import load_config, train

# --8<-- [end:imports]
FAST = os.environ.get("CASN_DOCS_FAST") == "1"
OUT = Path(os.environ.get("CASN_DOCS_OUT") or tempfile.mkdtemp(prefix="casn_docs_"))
OUT.mkdir(parents=True, exist_ok=True)
# Tiny in the test suite; otherwise about 12 minutes on 2 (shared) CPU cores.
NUM_ENVS, FRAMES_PER_BATCH, BATCHES = (8, 256, 4) if FAST else (32, 256, 100)
OPTIM_STEPS = 2 if FAST else 8
HUMAN_POLICY = "linear" if FAST else "orca"  # linear: cheap straight walkers, for the tests
if FAST:
    torch.set_num_threads(1)  # small networks on a shared machine: threads only contend

# %% [markdown]
# ## The environment
#
# ``CASNEnv(B)`` steps ``B`` environments as one batched world. The robot's entries live
# in the ``"robot"`` group (agent dim 1): ``("robot", "observation", ...)``,
# ``("robot", "action")``, ``("robot", "reward")``; env ``b``'s ``k``-th episode has
# the seed ``seed + k * B + b`` (CrowdNav's training seeds start at 2000).

# %%
# --8<-- [start:env]
torch.manual_seed(0)
env = CASNEnv(NUM_ENVS, n_humans=5, seed=2000, human_policy=HUMAN_POLICY)
print(env.full_action_spec_unbatched["robot", "action"])  # Categorical, 81 actions, shape [1]
# --8<-- [end:env]
assert env.full_action_spec_unbatched["robot", "action"].space.n == 81

# %% [markdown]
# ## Policy, loss and target network
#
# The SARL Q-network (81 outputs) behind TorchRL's ``QValueModule`` is the greedy actor;
# ``EGreedyModule`` adds exploration. ``DQNLoss`` reads the robot group's keys, and
# discounts per step by CrowdNav's ``gamma ** (dt * v_pref)``.

# %%
# --8<-- [start:modules]
actor = make_qvalue_actor(env.full_action_spec_unbatched)  # greedy: SARL Q-net + argmax
egreedy = EGreedyModule(
    env.full_action_spec["robot", "action"],
    eps_init=0.5,  # the paper's schedule, here over the run's frames
    eps_end=0.1,
    annealing_num_steps=BATCHES * FRAMES_PER_BATCH // 2,
    action_key=("robot", "action"),
)
policy = TensorDictSequential(actor, egreedy)

loss = DQNLoss(
    actor,
    loss_function="smooth_l1",
    delay_value=True,  # a target network...
    double_dqn=True,
    action_space=env.full_action_spec_unbatched["robot", "action"],
)
loss.set_keys(
    action=("robot", "action"),
    action_value=("robot", "action_value"),
    value=("robot", "chosen_action_value"),
    reward=("robot", "reward"),
    done=("robot", "done"),
    terminated=("robot", "terminated"),
)
loss.make_value_estimator(gamma=0.9 ** (env.config.time_step * env.config.robot_v_pref))
target_update = SoftUpdate(loss, tau=0.01)  # ...that follows the online one softly
optimizer = torch.optim.Adam(loss.parameters(), lr=1e-3)
# --8<-- [end:modules]

# %% [markdown]
# ## The loop
#
# The ``Collector`` steps all ``B`` envs ``FRAMES_PER_BATCH / B`` times per batch and
# resets finished ones itself; the batch goes into the replay buffer, flattened to
# transitions. Finished episodes are the steps where ``("next", "done")`` is set: their
# ``("next", "robot", "episode")`` entries are what ``summarize`` turns into the paper's
# row.

# %%
# --8<-- [start:loop]
collector = Collector(
    env,
    policy,
    frames_per_batch=FRAMES_PER_BATCH,
    total_frames=BATCHES * FRAMES_PER_BATCH,
    auto_register_policy_transforms=False,  # no recurrent state: no InitTracker needed
)
buffer = TensorDictReplayBuffer(storage=LazyTensorStorage(100_000), batch_size=100)

finished = 0
for i, batch in enumerate(collector):  # batch: [B, FRAMES_PER_BATCH / B]
    buffer.extend(batch.reshape(-1))
    for _ in range(OPTIM_STEPS):
        losses = loss(buffer.sample())
        optimizer.zero_grad()
        losses["loss"].backward()
        torch.nn.utils.clip_grad_norm_(loss.parameters(), 10.0)
        optimizer.step()
        target_update.step()
    egreedy.step(batch.numel())

    episodes = batch["next", "robot", "episode"][batch["next", "done"]]
    summary = summarize(episodes)  # the paper's row over the episodes that ended
    finished += summary["episodes"]
    line = f"batch {i}: loss {losses['loss'].item():.4f}, eps {egreedy.eps.item():.2f}"
    if summary["episodes"]:
        zones = "/".join(
            f"{summary[f'violation_freq_{z}']:.2f}" for z in ("small", "medium", "large")
        )
        line += (
            f", {summary['episodes']} episodes: success {summary['success_rate']:.2f}, "
            f"collision {summary['collision_rate']:.2f}, violation freq s/m/l {zones}"
        )
    print(line)
collector.shutdown()
# --8<-- [end:loop]
batches = i + 1
assert batch.shape == (NUM_ENVS, FRAMES_PER_BATCH // NUM_ENVS)
assert batches == BATCHES and len(buffer) == BATCHES * FRAMES_PER_BATCH
assert finished > 0  # the robot ends episodes within a few batches (collisions at first)
assert torch.isfinite(losses["loss"])

# %% [markdown]
# ## The packaged trainers
#
# ``casn train`` runs one explicit loop per learner, built from the same pieces: this
# page's loop is ``casn_marl.training.q_learning.train`` (``--algo casn-dqn-q``); PPO, TRPO and
# the paper's value-based DQN sit beside it. A configuration is a dataclass read from a
# trainer TOML file (``trainers/<learner>.toml``) with dotted overrides. From Python, with
# a tiny budget:

# %%
# --8<-- [start:packaged]
cfg = load_config(
    "trainers/ppo.toml",  # CASN-PPO: its curriculum is curricula/density_5_to_10.toml
    {
        "episodes": 16 if FAST else 300,
        "collector.num_envs": 64,
        "collector.frames_per_batch": 2048,
        "optim.minibatch_size": 1024,
        "imitation.episodes": 0,
        "env.human_policy": HUMAN_POLICY,
    },
)
run_dir = OUT / "runs" / "casn-ppo"
result = train(cfg, run_dir, progress=False)
print(sorted(p.name for p in run_dir.iterdir()))
# ['checkpoint.pt', 'config.json', 'episodes.csv', 'logs', 'policy.pt']
# --8<-- [end:packaged]
layout = sorted(p.name for p in run_dir.iterdir())
assert layout == ["checkpoint.pt", "config.json", "episodes.csv", "logs", "policy.pt"], layout
first_episodes = result.episodes
assert first_episodes >= cfg.episodes

# %% [markdown]
# ## Resume
#
# ``train(None, run_dir, resume=True)`` (``casn train --resume RUN_DIR``) restores
# everything from ``checkpoint.pt`` and may raise the budget. ``episodes.csv`` is cut
# back to the checkpoint's episodes first, so a run killed between two checkpoints
# resumes with no row lost or doubled.

# %%
# --8<-- [start:resume]
more = first_episodes + (8 if FAST else 50)
result = train(None, run_dir, resume=True, progress=False, episodes=more)
print(result.episodes >= more)  # True: it went on from the checkpoint
# --8<-- [end:resume]
resumed_episodes = result.episodes
assert resumed_episodes >= more
csv_rows = len((run_dir / "episodes.csv").read_text().splitlines()) - 1
assert csv_rows == resumed_episodes, (csv_rows, resumed_episodes)

# %% [markdown]
# ## The saved policy
#
# ``policy.pt`` and ``checkpoint.pt`` hold tensors and plain containers only, behind a
# checksum: ``load_checkpoint`` checks it and reads them with
# ``torch.load(..., weights_only=True)``, nothing is unpickled. ``casn evaluate --policy
# RUN_DIR`` plays the greedy policy on the test cases.

# %%
# --8<-- [start:policy]
blob = load_checkpoint(run_dir / "policy.pt")  # the same format as checkpoint.pt
print(blob["algo"], blob["learner"], len(blob["state_dict"]))  # casn-ppo ppo ...
state = load_checkpoint(run_dir / "checkpoint.pt")  # checksum checked, weights_only
print(sorted(state))  # batches, collector, config, env, log, loss (actor and critic), optim, rng

greedy = resolve_policy(str(run_dir))  # what `casn evaluate --policy RUN_DIR` plays
result = evaluate(greedy, n_humans=5, episodes=16 if FAST else 500, human_policy=HUMAN_POLICY)
print(result.summary["success_rate"], result.summary["collision_rate"])
# --8<-- [end:policy]
assert blob["algo"] == "casn-ppo" and blob["learner"] == "ppo"
assert {"loss", "optim", "env", "log", "rng", "config"} <= set(state)
assert result.summary["episodes"] == (16 if FAST else 500)

print(
    f"OK training batches={batches} frames={batches * FRAMES_PER_BATCH} finished={finished} "
    f"loss={losses['loss'].item():.4f} run_dir={run_dir} layout={','.join(layout)} "
    f"episodes={first_episodes} resumed={resumed_episodes} csv_rows={csv_rows} "
    f"algo={blob['algo']} eval_episodes={result.summary['episodes']}"
)
