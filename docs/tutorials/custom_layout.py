# %% [markdown]
# # A custom layout
#
# Write a site of your own as a layout file, check it, play it with the ORCA robot among
# ORCA workers in the PettingZoo view, the batched evaluation and CASNEnv, and draw it.
# Run it from the repository root:
#
#     python docs/tutorials/custom_layout.py
#
# ``CASN_DOCS_OUT`` names the output folder (default: a new temporary folder).

# %%
import os
import tempfile
from pathlib import Path

import imageio.v3 as iio
import torch
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

import casn_marl
from casn_marl.evaluation import evaluate
from casn_marl.layouts import load_layout
from casn_marl.metrics import format_markdown_row
from casn_marl.render import draw_layout, layout_limits
from casn_marl.robot_policies import ORCARobot

OUT = Path(os.environ.get("CASN_DOCS_OUT") or tempfile.mkdtemp(prefix="casn_docs_"))
OUT.mkdir(parents=True, exist_ok=True)
FAST = os.environ.get("CASN_DOCS_FAST") == "1"
EPISODES = 8 if FAST else 100

# %% [markdown]
# ## The layout file
#
# A loading bay: a stack of pallets, a column, a thin barrier (a two-vertex wall) and the
# work face. The robot crosses from south to north; normal workers cross the bay, a
# load-carrying worker takes pallets to the face by way of a waypoint, and an
# in-activity worker works by the face.

# %%
# --8<-- [start:file]
LAYOUT = """
name = "loading_bay"
description = "A bay between a stack of pallets and the work face, with a barrier."
bounds = [-5.0, -5.5, 5.0, 5.5]

[[obstacle]]
kind = "stack"
name = "pallets"
vertices = [[-3.0, -1.0], [-1.2, -1.0], [-1.2, 0.2], [-3.0, 0.2]]  # counter-clockwise

[[obstacle]]
kind = "column"
vertices = [[0.8, 1.5], [1.2, 1.5], [1.2, 1.9], [0.8, 1.9]]

[[obstacle]]
kind = "wall"
name = "barrier"
vertices = [[1.5, -2.5], [3.5, -2.5]]  # two vertices: a thin wall, solid from both sides

[[obstacle]]
kind = "work_face"
vertices = [[3.8, -4.0], [4.2, -4.0], [4.2, 4.0], [3.8, 4.0]]

[robot]
start = { rect = [-0.3, -5.0, 0.3, -4.4] }
goal = { circle = [0.0, 4.6, 0.3] }

[[workers.normal]]
spawn = { rect = [-4.6, -3.0, -3.4, 3.0] }
goal = { rect = [2.4, -2.0, 3.4, 3.4] }

[[workers.load_carrying]]
spawn = { rect = [-3.0, 0.6, -1.5, 1.6] }
goal = { rect = [2.4, 0.0, 3.4, 3.4] }
waypoints = [[0.0, 0.9]]

[[workers.in_activity]]
spawn = { rect = [2.6, -4.0, 3.5, -3.0] }
goal = { rect = [2.6, -4.0, 3.5, -3.0] }
"""
path = OUT / "loading_bay.toml"
path.write_text(LAYOUT)

bay = load_layout(path)  # parses and validates; a path works wherever a layout name does
print(bay.name, len(bay.polygons), "obstacles,", sorted(bay.routes), "routes")
# --8<-- [end:file]
assert bay.name == "loading_bay" and bay.kinds == ("stack", "column", "wall", "work_face")
assert set(bay.routes) == {"normal", "load_carrying", "in_activity"}

# %% [markdown]
# ## Validation
#
# A mistake is refused with the file and the field. Here the pallets' vertices run
# clockwise, which would make the stack's inside the free side:

# %%
# --8<-- [start:error]
bad = OUT / "bad_bay.toml"
bad.write_text(LAYOUT.replace(
    "[[-3.0, -1.0], [-1.2, -1.0], [-1.2, 0.2], [-3.0, 0.2]]",
    "[[-3.0, -1.0], [-3.0, 0.2], [-1.2, 0.2], [-1.2, -1.0]]",
))  # fmt: skip
try:
    load_layout(bad)
except ValueError as error:
    print(error)  # .../bad_bay.toml: obstacle[0].vertices: expected counter-clockwise ...
    message = str(error)
# --8<-- [end:error]
assert message.startswith(f"{bad}: obstacle[0].vertices: expected counter-clockwise"), message

# %% [markdown]
# ## Draw it
#
# ``draw_layout`` draws a layout on any matplotlib axes: the obstacles coloured by kind,
# and faintly the spawn and goal regions (the robot's in gold, each worker type's in its
# colour) with the waypoints as crosses.

# %%
# --8<-- [start:draw]
figure = Figure(figsize=(4, 4), dpi=100)
FigureCanvasAgg(figure)
ax = figure.add_subplot()
x0, y0, x1, y1 = layout_limits(bay)  # its bounds
ax.set_xlim(x0, x1)
ax.set_ylim(y0, y1)
ax.set_aspect("equal")
artists = draw_layout(ax, bay, regions=True, legend=True)
figure.savefig(OUT / "loading_bay.png")
# --8<-- [end:draw]
assert len(artists) == 4 + 2 + 6 + 1  # obstacles, robot regions, worker regions, waypoints

# %% [markdown]
# ## The ORCA robot among ORCA workers, in the PettingZoo view
#
# ``layout=`` takes a shipped name or a file. The robot starts in its start region and
# goes to its goal region; each worker gets a route of its type, and the ORCA workers
# avoid the obstacles (as RVO2 does). The ORCA robot commands velocities
# (``robot_action="continuous"``).

# %%
# --8<-- [start:pettingzoo]
env = casn_marl.parallel_env(layout=str(path), n_humans=4, robot_action="continuous",
                             human_policy="orca", render_mode="rgb_array")  # fmt: skip
robot = ORCARobot()
outcomes = []
for seed in (1000, 1001):
    env.reset(seed=seed)
    steps = 0
    while env.agents:
        velocity = robot(env.world)[0].numpy()  # [2] m/s, from the batched ORCA
        observations, rewards, terminations, truncations, infos = env.step({"robot_0": velocity})
        steps += 1
        if seed == 1000 and steps == 6:
            frame = env.render()  # [H, W, 3] uint8: obstacles, workers, zones, the robot
    info = infos["robot_0"]
    outcome = casn_marl.Event(info["event"]).name.lower()
    outcomes.append(outcome)
    hit = [
        k for k in ("collision_worker", "collision_equipment", "collision_obstacle") if info.get(k)
    ]
    print(f"seed {seed}: {outcome} after {steps} steps", *hit)  # hit: what the robot touched
iio.imwrite(OUT / "loading_bay_frame.png", frame)
# --8<-- [end:pettingzoo]
assert all(o in ("success", "collision", "timeout") for o in outcomes), outcomes
assert frame.ndim == 3 and frame.shape[2] == 3

# %% [markdown]
# ## The paper's metrics over many episodes
#
# ``evaluate`` plays the episodes as one batch and prints the paper's row: success,
# collision and timeout rates, and the violation frequency and depth per zone.

# %%
# --8<-- [start:evaluate]
result = evaluate(robot, n_humans=4, episodes=EPISODES, human_policy="orca",
                  layout=str(path), robot_action="continuous")  # fmt: skip
print(format_markdown_row("ORCA robot, loading bay", result.summary, header=True))
print({k: v for k, v in result.summary.items() if k.startswith("collision_rate")})
# --8<-- [end:evaluate]
summary = result.summary
assert summary["episodes"] == EPISODES
assert abs(summary["success_rate"] + summary["collision_rate"] + summary["timeout_rate"] - 1) < 1e-9

# %% [markdown]
# ## In CASNEnv
#
# The TorchRL view takes the same ``layout=``; every env's robot starts in the layout's
# start region, and its workers on their routes.

# %%
# --8<-- [start:casnenv]
from casn_marl.torchrl import CASNEnv  # noqa: E402 (torchrl is slow to import)

tenv = CASNEnv(4, layout=str(path), n_humans=4, seed=0)
td = tenv.reset()
starts = tenv.world.robot_position.clone()
print(starts)  # [4, 2]: each in the start region [-0.3, 0.3] x [-5.0, -4.4]
data = tenv.rollout(5)  # random actions
print(data["next", "robot", "reward"].shape)  # [4, 5, 1, 1]
# --8<-- [end:casnenv]
assert ((starts[:, 0].abs() <= 0.3) & (starts[:, 1] >= -5.0) & (starts[:, 1] <= -4.4)).all()
assert data["next", "robot", "reward"].shape[:2] == torch.Size([4, 5])

# %% [markdown]
# ## The robot's safe actions
#
# With ``robot_action_mask=True`` the robot observes which of its 81 actions its next
# step takes without a collision; a policy from ``actor_critic_for`` samples among them.

# %%
# --8<-- [start:mask]
from casn_marl.training.envs import actor_critic_for  # noqa: E402

menv = CASNEnv(4, layout=str(path), n_humans=4, robot_action_mask=True, seed=0)
actor, critic = actor_critic_for(menv)  # TorchRL's MaskedCategorical over the 81 actions
masked = menv.rollout(20, actor, break_when_any_done=False)
mask = masked["robot", "observation", "action_mask"]  # [4, 20, 1, 81] bool
taken = masked["robot", "action"]  # [4, 20, 1]
print(mask.shape, bool(mask.gather(-1, taken[..., None]).all()))  # ... True
# --8<-- [end:mask]
assert mask.shape == (4, 20, 1, 81) and mask.gather(-1, taken[..., None]).all()

print(
    f"OK custom_layout name={bay.name} obstacles={len(bay.polygons)} "
    f"outcomes={','.join(outcomes)} frame={frame.shape[1]}x{frame.shape[0]} "
    f"episodes={summary['episodes']} success_rate={summary['success_rate']:.2f} "
    f"masked_rollout={tuple(mask.shape)[1]}"
)
