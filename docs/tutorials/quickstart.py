# %% [markdown]
# # Quickstart
#
# Make the PettingZoo environment, step it with random robot actions, and render a frame
# with the work zones drawn. Run it from the repository root:
#
#     python docs/tutorials/quickstart.py
#
# ``CASN_DOCS_OUT`` names the output folder (default: a new temporary folder).

# %%
import os
import tempfile
from pathlib import Path

import imageio.v3 as iio
import numpy as np
import torch

import casn_marl
from casn_marl.render import save_video

OUT = Path(os.environ.get("CASN_DOCS_OUT") or tempfile.mkdtemp(prefix="casn_docs_"))
OUT.mkdir(parents=True, exist_ok=True)

# %% [markdown]
# ## Make an environment

# %%
# --8<-- [start:make_env]
env = casn_marl.parallel_env(n_humans=5, render_mode="rgb_array")
observations, infos = env.reset(seed=1000)  # the first test seed (1000-1499)

print(env.agents)  # ['robot_0', 'worker_0', ..., 'worker_4']
print(env.action_space("robot_0"))  # Discrete(81): CrowdNav's holonomic actions
print(observations["robot_0"]["workers"].shape)  # (5, 11): one row per worker
# --8<-- [end:make_env]
assert env.agents == ["robot_0"] + [f"worker_{i}" for i in range(5)]
assert env.action_space("robot_0").n == casn_marl.N_ACTIONS == 81

# %% [markdown]
# ## Step it with random robot actions
#
# Only the robot acts; the workers without an action follow the human policy (ORCA).

# %%
# --8<-- [start:step]
robot_actions = env.action_space("robot_0")
robot_actions.seed(0)
steps, episode_return = 0, 0.0
while env.agents:  # every agent leaves `agents` together when the episode ends
    actions = {"robot_0": robot_actions.sample()}
    observations, rewards, terminations, truncations, infos = env.step(actions)
    steps += 1
    episode_return += rewards["robot_0"]
    if steps == 8:
        frame = env.render()  # [H, W, 3] uint8, the robot among the workers

info = infos["robot_0"]
outcome = "success" if info["success"] else "collision" if info["collision"] else "timeout"
print(f"{steps} steps, {outcome}, return {episode_return:.3f}")
# --8<-- [end:step]
assert outcome in ("success", "collision", "timeout")
assert 1 <= steps <= env.config.max_steps == 97

# %% [markdown]
# ## Save the frame
#
# Each worker is a disc coloured by its type inside a dashed ring, its work zone; a zone
# the robot entered on the last step gets a red edge. The dotted line is the robot's path.

# %%
# --8<-- [start:render]
png = OUT / "quickstart.png"
iio.imwrite(png, frame)
# --8<-- [end:render]
assert frame.dtype == np.uint8 and frame.ndim == 3 and frame.shape[2] == 3
assert (frame < 250).any(axis=2).mean() > 0.01  # something was drawn

# %% [markdown]
# ## Save a whole episode
#
# ``save_video`` draws every step of the episode just played (GIF, or MP4 with
# ``imageio-ffmpeg``). Here the robot drives straight at its goal, 1 m/s along +y.

# %%
# --8<-- [start:video]
straight = int((casn_marl.action_table() - torch.tensor([0.0, 1.0])).norm(dim=1).argmin())
env.reset(seed=1000)
while env.agents:
    observations, rewards, terminations, truncations, infos = env.step({"robot_0": straight})
print(casn_marl.metrics.Event(infos["robot_0"]["event"]).name)  # how the episode ended
gif = save_video(env, OUT / "quickstart.gif", fps=4)
env.close()
# --8<-- [end:video]
straight_event = casn_marl.metrics.Event(infos["robot_0"]["event"]).name.lower()

print(
    f"OK quickstart steps={steps} outcome={outcome} frame={frame.shape[1]}x{frame.shape[0]} "
    f"png={png} png_bytes={png.stat().st_size} straight={straight_event} "
    f"gif_bytes={gif.stat().st_size}"
)
