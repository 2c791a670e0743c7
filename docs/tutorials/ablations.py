# %% [markdown]
# # Swapping human policies for ablations
#
# The same robot policies against different worker behaviours, on CrowdNav's test cases
# (seeds 1000-1499), tabulated as the paper's row. Run it from the repository root:
#
#     python docs/tutorials/ablations.py
#
# ``CASN_DOCS_FAST=1`` (the test suite) plays 16 test cases per row instead of 500.

# %%
import os

import torch

import casn_marl
from casn_marl import CrowdState, HumanPolicy
from casn_marl.evaluation import evaluate
from casn_marl.humans import preferred_velocity
from casn_marl.metrics import SUMMARY_KEYS, format_markdown_row
from casn_marl.robot_policies import ORCARobot

FAST = os.environ.get("CASN_DOCS_FAST") == "1"
EPISODES = 16 if FAST else 500

# %% [markdown]
# ## Two robot policies
#
# A robot policy for ``evaluate`` maps the batched world (``B`` environments) to ``B``
# actions. The ORCA robot commands velocities (``robot_action="continuous"``); the
# "go straight" policy picks, among the 81 discrete actions, 1 m/s towards the goal.

# %%
# --8<-- [start:robots]
straight_action = int((casn_marl.action_table() - torch.tensor([0.0, 1.0])).norm(dim=1).argmin())


def go_straight(world):
    """Discrete action ``straight_action`` (1 m/s along +y) in every environment."""
    return torch.full((world.batch_size,), straight_action)


robots = {
    "ORCA robot": (ORCARobot(), {"robot_action": "continuous"}),
    "go straight": (go_straight, {}),
}
# --8<-- [end:robots]
assert straight_action == 25

# %% [markdown]
# ## Against every built-in worker policy

# %%
# --8<-- [start:table]
HUMAN_POLICIES = ("orca", "social_force", "constant_velocity", "linear", "static")
rows = {}
for robot_name, (robot, options) in robots.items():
    for human_policy in HUMAN_POLICIES:
        result = evaluate(
            robot, n_humans=5, episodes=EPISODES, human_policy=human_policy, **options
        )
        rows[f"{robot_name} / {human_policy}"] = result.summary

lines = [
    format_markdown_row(name, row, header=(i == 0)) for i, (name, row) in enumerate(rows.items())
]
print("\n".join(lines))
# --8<-- [end:table]
assert len(rows) == 10 and all(tuple(row) == SUMMARY_KEYS for row in rows.values())
assert all(row["episodes"] == EPISODES for row in rows.values())
for row in rows.values():  # every episode ends in exactly one outcome
    assert abs(row["success_rate"] + row["collision_rate"] + row["timeout_rate"] - 1) < 1e-9
# Nobody moves: the straight line from (0, -4) to (0, 4) is only blocked where a worker
# stands on it, and an ORCA robot walks around still workers.
assert rows["ORCA robot / static"]["collision_rate"] == 0.0
# The workers never see the robot: an ORCA robot among ORCA workers gets hit (CrowdNav).
assert rows["ORCA robot / orca"]["collision_rate"] > 0

# %% [markdown]
# ## Writing your own human policy
#
# A ``HumanPolicy`` maps a ``CrowdState`` (every tensor batched ``[B, N, ...]``) to worker
# velocities ``[B, N, 2]`` in one call. Register it to use it by name everywhere
# (``parallel_env``, ``evaluate``, the TorchRL environment). Here load-carrying workers
# walk at half speed.


# %%
# --8<-- [start:custom]
@casn_marl.register_human_policy("slow_carriers")
class SlowCarriers(HumanPolicy):
    """Straight to the goal; load-carrying workers at half their preferred speed."""

    name = "slow_carriers"

    def __init__(self, config=None, factor: float = 0.5):
        self.factor = factor

    def act(self, state: CrowdState) -> torch.Tensor:
        velocity = preferred_velocity(state)  # [B, N, 2], towards the goal at v_pref
        carrying = state.worker_type == casn_marl.WorkerType.LOAD_CARRYING  # [B, N]
        return torch.where(carrying[..., None], velocity * self.factor, velocity)


print("slow_carriers" in casn_marl.available_human_policies())  # True
slow = evaluate(go_straight, n_humans=5, episodes=EPISODES, human_policy="slow_carriers")
print(format_markdown_row("go straight / slow_carriers", slow.summary))
# --8<-- [end:custom]
assert "slow_carriers" in casn_marl.available_human_policies()

# %% [markdown]
# A plain callable works too, without registering it:


# %%
# --8<-- [start:callable]
def dawdle(state: CrowdState) -> torch.Tensor:
    """Everyone at 30% of the preferred velocity."""
    return 0.3 * preferred_velocity(state)


env = casn_marl.parallel_env(n_humans=5, human_policy=dawdle)
env.reset(seed=1000)
observations, *_ = env.step({"robot_0": 0})
print(torch.tensor(observations["worker_0"]["own"][2:4]).norm())  # 0.3 m/s
dawdling = evaluate(go_straight, n_humans=5, episodes=EPISODES, human_policy=dawdle)
# --8<-- [end:callable]
assert abs(float(torch.tensor(observations["worker_0"]["own"][2:4]).norm()) - 0.3) < 1e-5
assert dawdling.summary["episodes"] == EPISODES

# %% [markdown]
# ## Workers in activity stand still
#
# With ``static_in_activity=True`` the in-activity workers (large zone) work at a spot
# inside the crossing instead of walking; the human policy's commands for them are
# ignored.

# %%
# --8<-- [start:static]
world = casn_marl.CrowdWorld(casn_marl.CrowdConfig(static_in_activity=True), batch_size=4)
world.reset(torch.arange(1000, 1004))
in_activity = world.worker_type == casn_marl.WorkerType.IN_ACTIVITY
print(torch.equal(world.static, in_activity & world.active))  # True
static_row = evaluate(
    ORCARobot(), n_humans=5, episodes=EPISODES, robot_action="continuous", static_in_activity=True
)
print(format_markdown_row("ORCA robot / orca, static in-activity", static_row.summary))
# --8<-- [end:static]
assert torch.equal(world.static, in_activity & world.active)
assert static_row.summary["episodes"] == EPISODES

print(
    f"OK ablations episodes={EPISODES} rows={len(rows)} "
    f"orca_robot_orca_collision={rows['ORCA robot / orca']['collision_rate']:.2f} "
    f"orca_robot_static_collision={rows['ORCA robot / static']['collision_rate']:.2f} "
    f"slow_carriers={slow.summary['episodes']} static_in_activity={static_row.summary['episodes']}"
)
