# %% [markdown]
# # Writing a curriculum
#
# Write a small density curriculum as TOML, see a bad one rejected, then collect from
# ``CASNEnv(curriculum=...)`` with a TorchRL ``Collector`` and watch the stages advance.
# Run it from the repository root:
#
#     python docs/tutorials/curriculum.py
#
# ``CASN_DOCS_FAST=1`` (the test suite) collects fewer batches, among straight-walking
# workers. ``CASN_DOCS_OUT`` names the output folder (default: a new temporary folder).

# %%
# --8<-- [start:imports]
import os
import tempfile
from pathlib import Path

import torch
from tensordict.nn import TensorDictModule
from torchrl.collectors import Collector

from casn_marl import action_table
from casn_marl.curriculum import DensityCurriculum
from casn_marl.torchrl import CASNEnv

# --8<-- [end:imports]
FAST = os.environ.get("CASN_DOCS_FAST") == "1"
OUT = Path(os.environ.get("CASN_DOCS_OUT") or tempfile.mkdtemp(prefix="casn_docs_"))
OUT.mkdir(parents=True, exist_ok=True)
BATCHES = 8 if FAST else 16
HUMAN_POLICY = "linear" if FAST else "orca"  # linear: cheap straight walkers, for the tests
if FAST:
    torch.set_num_threads(1)  # small tensors on a shared machine: threads only contend

# %% [markdown]
# ## A small curriculum
#
# Three stages. The first promotes on a deliberately permissive rule (any 8 finished
# episodes pass), the second on a rule a random robot never meets, so its ``max_frames``
# ends it; the last stage never ends.

# %%
# --8<-- [start:write]
TOML = """
name = "tutorial"

[defaults]
window = 8                 # judge the rule over the stage's last 8 finished episodes
min_frames = 0             # frames in the stage before the rule may promote
max_frames = 100_000       # promote anyway after this many frames in the stage
replay = 0.25              # a quarter of the resets replay an earlier stage's density
promote = { collision_rate = "<= 1.0" }   # permissive: always holds

[[stage]]
name = "3 workers"
n_humans = 3

[[stage]]
name = "4 or 5 workers"
n_humans = [4, 5]                          # uniform over the list
max_frames = 768
promote = { success_rate = ">= 0.99" }     # replaces the default rule

[[stage]]
name = "6 to 8 workers, mostly in activity"
n_humans = { min = 6, max = 8 }
type_mix = { normal = 0.2, load_carrying = 0.2, in_activity = 0.6 }
"""
path = OUT / "tutorial.toml"
path.write_text(TOML)
curriculum = DensityCurriculum.from_file(path, max_humans=10)
for stage in curriculum.stages:
    print(stage.name, stage.counts, [str(rule) for rule in stage.promote], stage.max_frames)
# --8<-- [end:write]
assert [s.counts for s in curriculum.stages] == [(3,), (4, 5), (6, 7, 8)]
assert curriculum.stages[2].type_mix == (0.2, 0.2, 0.6)
assert str(curriculum.stages[1].promote[0]) == "success_rate >= 0.99"

# %% [markdown]
# ## Validation
#
# Every key is checked when the file is read; an error names the file, the stage and the
# key. Here a misspelt metric:

# %%
# --8<-- [start:invalid]
bad = OUT / "bad.toml"
bad.write_text(TOML.replace('success_rate = ">= 0.99"', 'sucess_rate = ">= 0.99"'))
try:
    DensityCurriculum.from_file(bad)
except ValueError as error:
    message = str(error)
    print(message)
# --8<-- [end:invalid]
assert message.startswith(f"{bad}: stage 1 ('4 or 5 workers'): promote.sucess_rate: ")
assert "unknown metric" in message

# %% [markdown]
# ## Collect through the stages
#
# The env draws each reset's worker count from the curriculum's stage; the trainer's
# loop feeds every batch to ``update`` (which judges the rule on the finished episodes)
# and, when the stage changed, calls ``sync`` to tell the env(s). Running episodes finish
# at the density they started with.

# %%
# --8<-- [start:collect]
# A stand-in robot policy: straight at the goal at 1 m/s (episodes end within ~8 s).
straight = int((action_table() - torch.tensor([0.0, 1.0])).norm(dim=1).argmin())
policy = TensorDictModule(
    lambda robot_state: torch.full(robot_state.shape[:-1], straight),
    in_keys=[("robot", "observation", "robot_state")],
    out_keys=[("robot", "action")],
)
env = CASNEnv(16, curriculum=curriculum, seed=2000, human_policy=HUMAN_POLICY)
collector = Collector(
    env,
    policy,
    frames_per_batch=256,
    total_frames=256 * BATCHES,
    auto_register_policy_transforms=False,  # no recurrent state: no InitTracker needed
)
for i, batch in enumerate(collector):
    played = batch["curriculum", "stage"]  # [16, 16]: the stage each step's episode began in
    changed = curriculum.update(batch)
    if changed:
        curriculum.sync(collector)  # applies at each env's next reset
    log = curriculum.log_dict()
    print(
        f"batch {i}: steps per stage {torch.bincount(played.flatten(), minlength=3).tolist()}, "
        f"workers {batch['curriculum', 'n_humans'].float().mean():.1f}, "
        f"stage now {int(log['curriculum/stage'])}" + (" (promoted)" if changed else "")
    )
print(curriculum.history)  # when and why each stage ended
print(curriculum.log_dict())  # the scalars a logger records
collector.shutdown()
# --8<-- [end:collect]
history = curriculum.history
assert played.shape == (16, 16)
assert [h["stage"] for h in history] == [1, 2], history
assert [h["reason"] for h in history] == ["rule", "max_frames"], history
assert curriculum.stage == 2 and history[1]["frames_in_stage"] >= 768

# %% [markdown]
# ## In a training loop
#
# The packaged loops call ``update`` and, when the stage changed, ``sync`` with every
# batch (``casn_marl.training.common.advance_curriculum``), log ``log_dict()``, and keep
# the curriculum's state in their checkpoints; a resumed run goes on at its stage.

# %%
# --8<-- [start:hook]
state = curriculum.state_dict()  # stage, counters, rolling window, history

resumed = DensityCurriculum.from_file(path)
resumed.load_state_dict(state)
print(resumed)  # DensityCurriculum('tutorial', stage=2/3, n_humans=(6, 7, 8))
# --8<-- [end:hook]
assert resumed.stage == 2 and resumed.history == curriculum.history

# %% [markdown]
# ## The paper's curriculum
#
# ``curricula/density_5_to_10.toml`` is what ``casn train`` uses by default.

# %%
# --8<-- [start:paper]
paper = DensityCurriculum.from_file("curricula/density_5_to_10.toml")
print(paper)  # DensityCurriculum('density_5_to_10', stage=0/6, n_humans=(5,))
print([s.counts[0] for s in paper.stages], [str(r) for r in paper.stages[0].promote])
# --8<-- [end:paper]
assert [s.counts for s in paper.stages] == [(n,) for n in range(5, 11)]
assert paper.stages[0].window == 500 and paper.stages[0].replay == 0.2

print(
    f"OK curriculum batches={i + 1} stages={len(curriculum.stages)} "
    f"promotions={len(history)} reasons={','.join(h['reason'] for h in history)} "
    f"final_stage={curriculum.stage} error_key=promote.sucess_rate "
    f"paper_stages={len(paper.stages)}"
)
