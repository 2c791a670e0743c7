# %% [markdown]
# # Explicit crowds
#
# Play given crowds instead of sampled ones: a JSON file for ``casn evaluate``, one crowd
# per ``reset`` in the PettingZoo view, a batch of crowds in ``CASNEnv``. Run it from the
# repository root:
#
#     python docs/tutorials/crowds.py
#
# ``CASN_DOCS_OUT`` names the output folder (default: a new temporary folder).

# %%
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import torch

import casn_marl
from casn_marl.torchrl import CASNEnv

OUT = Path(os.environ.get("CASN_DOCS_OUT") or tempfile.mkdtemp(prefix="casn_docs_"))
OUT.mkdir(parents=True, exist_ok=True)

# %% [markdown]
# ## A crowd file
#
# A JSON list of crowds. Each crowd has a robot and a list of workers, positions and goals
# in metres; ``v_pref`` (m/s) and ``radius`` (m) default to the world's, and a worker's
# ``type`` (``normal``, ``load_carrying`` or ``in_activity``) is drawn from the episode
# seed when left out. A worker whose goal is its position stands there.

# %%
# --8<-- [start:file]
crowds = [
    {  # an in-activity worker standing on the robot's straight line
        "robot": {"position": [0.0, -4.0], "goal": [0.0, 4.0]},
        "workers": [{"position": [0.0, 0.0], "goal": [0.0, 0.0], "type": "in_activity"}],
    },
    {  # two workers walking beside the line, one of them carrying a load, slowly
        "robot": {"position": [0.0, -4.0], "goal": [0.0, 4.0], "v_pref": 1.0},
        "workers": [
            {"position": [2.0, -3.0], "goal": [2.0, 3.0], "type": "normal"},
            {"position": [-1.5, 1.0], "goal": [-1.5, -1.0], "type": "load_carrying", "v_pref": 0.5},
        ],
    },
]
path = OUT / "crowds.json"
path.write_text(json.dumps(crowds, indent=2))
# --8<-- [end:file]

# %% [markdown]
# ## From the command line
#
# ``casn evaluate --crowds FILE`` plays each crowd once (seeds from ``--first-seed``,
# default 1000) and prints the paper's row over them; ``--per-episode OUT.jsonl`` adds one
# JSON line per crowd, in the file's order. The same command, run from here:

# %%
# --8<-- [start:cli]
per_episode = OUT / "per_episode.jsonl"
command = ["casn", "evaluate", "--policy", "orca", "--crowds", str(path),
           "--per-episode", str(per_episode)]  # fmt: skip
subprocess.run([sys.executable, "-m", "casn_marl.cli", *command[1:]], check=True)
for line in per_episode.read_text().splitlines():
    record = json.loads(line)
    print(record["seed"], record["outcome"], record["steps"], record["violation_steps_large"])
# --8<-- [end:cli]
records = [json.loads(line) for line in per_episode.read_text().splitlines()]
assert [r["seed"] for r in records] == [1000, 1001]
assert {"nav_time", "violation_steps_small", "discounted_return"} <= set(records[0])

# %% [markdown]
# ## In the PettingZoo view
#
# ``reset(options={"crowd": crowd})`` starts the episode from one crowd; the seed then
# only draws the worker types the crowd leaves out. The agents are the crowd's: one
# worker here, in an env of two slots. The robot drives straight at its goal at 1 m/s.

# %%
# --8<-- [start:pettingzoo]
env = casn_marl.parallel_env(n_humans=2, robot_action="continuous")
observations, infos = env.reset(seed=0, options={"crowd": crowds[0]})
print(env.agents)  # ['robot_0', 'worker_0']
straight = np.array([0.0, 1.0], dtype=np.float32)  # velocity (m/s), world frame
while env.agents:
    observations, rewards, terminations, truncations, infos = env.step({"robot_0": straight})
print(casn_marl.metrics.Event(infos["robot_0"]["event"]).name)  # COLLISION: it stood there
# --8<-- [end:pettingzoo]
pettingzoo_event = casn_marl.metrics.Event(infos["robot_0"]["event"]).name.lower()
pettingzoo_agents = ",".join(env.possible_agents)

# %% [markdown]
# ## In CASNEnv
#
# ``CASNEnv.reset_with_crowds(crowds)`` resets every env (or those of ``env_ids``) from
# its own crowd and returns the reset TensorDict; a bad crowd is refused with an error
# naming its index and field, before anything changes. Stepping goes on as usual: an env
# whose episode ends resets to a sampled crowd, so the given crowds' results are each
# env's first finished episode.

# %%
# --8<-- [start:casnenv]
tenv = CASNEnv(2, n_humans=2, seed=0, robot_action="continuous")
td = tenv.reset_with_crowds(crowds, seeds=[1000, 1001])
print(td["episode_seed"])  # tensor([1000, 1001])


def drive_straight(td):
    td["robot", "action"] = torch.tensor([0.0, 1.0]).expand(tenv.num_envs, 1, 2).clone()
    return td


data = tenv.rollout(tenv.config.max_steps, drive_straight, auto_reset=False, tensordict=td,
                    break_when_any_done=False)  # fmt: skip
done = data["next", "done"].squeeze(-1)  # [B, T]
first = done & (done.cumsum(dim=1) == 1)  # each env's first episode end: its given crowd
episodes = data["next", "robot", "episode"][first]  # [E, 1] per entry, E = 2
print(episodes["collision"].flatten().tolist(), episodes["success"].flatten().tolist())
# [True, False] [False, True]: the first crowd blocks the straight line, the second does not
# --8<-- [end:casnenv]
assert episodes["collision"].flatten().tolist() == [True, False]
assert episodes["success"].flatten().tolist() == [False, True]

# %% [markdown]
# A crowd with a mistake is refused with its index and field:

# %%
# --8<-- [start:error]
try:
    tenv.reset_with_crowds([crowds[0], {"robot": {"position": [0.0, -4.0]}, "workers": []}])
except ValueError as error:
    print(error)  # crowds[1].robot: missing field(s) ['goal']
    message = str(error)
# --8<-- [end:error]
assert "crowds[1].robot" in message and "goal" in message, message

print(
    f"OK crowds records={len(records)} pettingzoo={pettingzoo_event} "
    f"agents={pettingzoo_agents} casnenv_success={int(episodes['success'].sum())} "
    f"casnenv_collision={int(episodes['collision'].sum())}"
)
