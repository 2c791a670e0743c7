"""Training on a site with moving equipment: the networks read the vehicles' rows, and the
saved policy rebuilds with them."""

from __future__ import annotations

import pytest
import torch
from tiny_runs import TINY_BATCH, tiny_config

from casn_marl.robot_policies import load_policy
from casn_marl.training import train
from casn_marl.training.envs import make_env


@pytest.mark.slow
@pytest.mark.parametrize("algo", ["casn-trpo", "casn-dqn", "casn-dqn-q"])
def test_a_site_run_reads_the_equipment_rows_and_its_policy_keeps_them(tmp_path, algo):
    cfg = tiny_config(algo, frames=TINY_BATCH, **{"env.world.layout": "site"})
    env = make_env(cfg)
    out = tmp_path / "r"
    train(cfg, out, progress=False)
    actor, meta = load_policy(out / "policy.pt")
    assert ("robot", "observation", "equipment") in actor.in_keys
    td = env.reset()
    before = actor(td.clone())
    # the vehicles' rows change what the network computes
    moved = td.clone()
    moved["robot", "observation", "equipment"] = moved["robot", "observation", "equipment"] + 1.0
    after = actor(moved)
    keys = {"casn-trpo": "logits", "casn-dqn": "state_value", "casn-dqn-q": "action_value"}
    key = ("robot", keys[algo])
    assert not torch.allclose(before[key], after[key])
