# %% [markdown]
# # Human policies in training
#
# Train the robot among workers that follow another policy than ORCA: a built-in one by
# name, or one of your own, registered in the training process. Run it from the
# repository root:
#
#     python docs/tutorials/human_policies.py
#
# ``CASN_DOCS_OUT`` names the output folder (default: a new temporary folder).

# %%
import json
import os
import tempfile
from pathlib import Path

import torch

import casn_marl
from casn_marl import CrowdState
from casn_marl.cli import main as casn
from casn_marl.humans import preferred_velocity

OUT = Path(os.environ.get("CASN_DOCS_OUT") or tempfile.mkdtemp(prefix="casn_docs_"))
OUT.mkdir(parents=True, exist_ok=True)

# %% [markdown]
# ## The registered names

# %%
# --8<-- [start:names]
print(casn_marl.available_human_policies())
# ['constant_velocity', 'linear', 'orca', 'rvo2', 'social_force', 'static']
# --8<-- [end:names]
builtin = casn_marl.available_human_policies()
assert {"orca", "social_force", "constant_velocity", "linear", "static", "rvo2"} <= set(builtin)


# %% [markdown]
# ## A policy of your own
#
# Registered at the top level of the script, so that collector worker processes, which
# import the script again, register it too.


# %%
# --8<-- [start:register]
@casn_marl.register_human_policy("hurried")
def hurried(config=None, factor: float = 1.2):
    """A factory: normal workers straight to the goal at 1.2 v_pref, the others at v_pref."""

    def act(state: CrowdState) -> torch.Tensor:  # velocities [B, N, 2]
        normal = state.worker_type == casn_marl.WorkerType.NORMAL  # [B, N]
        velocity = preferred_velocity(state)  # towards the goal at v_pref
        return torch.where(normal[..., None], factor * velocity, velocity)

    return act  # a HumanPolicy, or a callable as here


# --8<-- [end:register]
assert "hurried" in casn_marl.available_human_policies()

# %% [markdown]
# ## Train among them
#
# ``env.human_policy`` of the trainer file names the workers' policy for training, the
# imitation's demonstrations and the evaluation at the end; ``casn train --set
# env.human_policy=NAME`` sets it from the command line. A name registered in this
# process reaches ``casn`` when it runs here, through ``casn_marl.cli.main``:

# %%
# --8<-- [start:train]
run_dir = OUT / "runs" / "casn-trpo-hurried"
code = casn(["train", "--algo", "casn-trpo", "--curriculum", "none", "--n-humans", "5",
             "--set", "env.human_policy=hurried", "--frames", "2048", "--num-envs", "64",
             "--imitation-episodes", "0", "--eval-episodes", "8", "--quiet",
             "--out", str(run_dir)])  # fmt: skip
config = json.loads((run_dir / "config.json").read_text())
print(code, config["env"]["human_policy"])  # 0 hurried
# --8<-- [end:train]
assert code == 0 and config["env"]["human_policy"] == "hurried"
eval_json = json.loads((run_dir / "eval.json").read_text())
assert set(eval_json) >= {"5", "10"}

# %% [markdown]
# An unknown name stops the run before its directory is written:

# %%
# --8<-- [start:unknown]
bad = OUT / "runs" / "bad"
code = casn(["train", "--algo", "casn-trpo", "--set", "env.human_policy=nope",
             "--out", str(bad)])  # fmt: skip
print(code, bad.exists())  # 2 False
# --8<-- [end:unknown]
assert code == 2 and not bad.exists()

print(
    f"OK human_policies names={','.join(builtin)} trained={config['env']['human_policy']} "
    f"evaluated={','.join(sorted(k for k in eval_json if k.isdigit()))}"
)
