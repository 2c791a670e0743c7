"""Batched evaluation and the ORCA robot baseline."""

import pytest
import torch

from casn_marl.evaluation import evaluate
from casn_marl.metrics import SUMMARY_KEYS

pytest.importorskip("casn_marl.orca")


def test_orca_robot_evaluation_is_batched_and_chunk_invariant():
    from casn_marl.baselines import ORCARobot

    whole = evaluate(ORCARobot(), n_humans=5, episodes=24, robot_action="continuous")
    chunks = evaluate(ORCARobot(), n_humans=5, episodes=24, batch_size=7, robot_action="continuous")
    assert tuple(whole.summary) == SUMMARY_KEYS and whole.summary["episodes"] == 24
    assert whole.summary == chunks.summary
    assert torch.equal(whole.episodes["seed"], torch.arange(1000, 1024))
    outcomes = (
        whole.episodes["success"].int()
        + whole.episodes["collision"].int()
        + whole.episodes["timeout"].int()
    )
    assert (outcomes == 1).all()  # exactly one outcome per episode
    # Workers ignore the invisible ORCA robot, so some episodes end in a collision.
    assert 0 < whole.summary["collision_rate"] < 1


def test_a_stopped_robot_times_out_at_crowdnavs_limit():
    res = evaluate(lambda w: torch.zeros(w.batch_size, dtype=torch.int64), n_humans=0, episodes=3)
    assert res.summary["timeout_rate"] == 1.0 and res.summary["avg_duration_s"] is None
    assert torch.allclose(res.episodes["nav_time"], torch.full((3,), 24.25))
