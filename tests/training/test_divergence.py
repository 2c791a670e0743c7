"""A run whose losses or weights turn NaN or inf stops with one clear error (``casn
train`` exits 2) and keeps its last finite checkpoint; it is never reported as success."""

import pytest
import torch
from tiny_runs import TINY_BATCH, tiny_config

from casn_marl.checkpoint import load_checkpoint
from casn_marl.cli import main
from casn_marl.training import train
from casn_marl.training.loop import Loop, TrainingDiverged


def _finite(tree) -> bool:
    if isinstance(tree, torch.Tensor):
        return not tree.is_floating_point() or bool(torch.isfinite(tree).all())
    if isinstance(tree, dict):
        return all(_finite(v) for v in tree.values())
    if isinstance(tree, list | tuple):
        return all(_finite(v) for v in tree)
    return True


def test_a_huge_learning_rate_is_a_one_line_error_not_a_nan_policy(tmp_path, capsys):
    """``--set optim.value_lr=1e308``: the critic turned NaN, ``value_loss`` was logged as
    nan and the run exited 0 with a NaN checkpoint."""
    out = tmp_path / "run"
    argv = ["train", "--algo", "casn-trpo", "--out", str(out), "--quiet", "--frames", "128"]
    argv += ["--curriculum", "none", "--n-humans", "3", "--num-envs", "4"]
    argv += ["--imitation-episodes", "0", "--eval-episodes", "0", "--checkpoint-every", "1"]
    argv += ["--set", "collector.frames_per_batch=32", "--set", "optim.value_minibatch_size=16"]
    assert main([*argv, "--set", "optim.value_lr=1e308"]) == 2
    err = capsys.readouterr().err
    assert "training diverged at batch 1: value_loss is nan" in err, err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err
    assert not (out / "policy.pt").exists() and not (out / "checkpoint.pt").exists()


@pytest.mark.parametrize("every", [1, 2])
def test_divergence_keeps_the_last_finite_checkpoint(tmp_path, monkeypatch, every):
    """Batch 3's update leaves NaN in the actor's weights (its losses were finite): the
    run stops there, checkpoint due or not, before the next collection samples from NaN
    logits. Batch 2's checkpoint stays, and no ``policy.pt`` is written."""
    init, end = Loop.__init__, Loop.end_batch

    def keep_policy(self, cfg, run, env, policy, state, progress):
        init(self, cfg, run, env, policy, state, progress)
        self.policy_under_test = policy

    def end_batch(self, scalars, learner_state):
        if self.batches == 3:
            with torch.no_grad():
                next(self.policy_under_test.parameters()).fill_(float("nan"))
        return end(self, scalars, learner_state)

    monkeypatch.setattr(Loop, "__init__", keep_policy)
    monkeypatch.setattr(Loop, "end_batch", end_batch)
    out = tmp_path / "r"
    cfg = tiny_config("casn-ppo", frames=4 * TINY_BATCH, checkpoint_every=every)
    with pytest.raises(TrainingDiverged, match=r"at batch 3: the policy's \S+ holds NaN.*batch 2"):
        train(cfg, out, progress=False)
    state = load_checkpoint(out / "checkpoint.pt")
    assert state["batches"] == 2 and _finite(state)
    assert not (out / "policy.pt").exists()


def test_a_checkpoint_with_a_nan_weight_is_never_written(tmp_path, monkeypatch):
    """A weight outside the policy (the critic's) turning NaN in the last update is
    caught before the checkpoint that would hold it."""
    end = Loop.end_batch

    def end_batch(self, scalars, learner_state):
        def poisoned():
            state = learner_state()
            if self.batches == 2:
                critic = next(k for k in state["loss"] if "critic" in k)
                state["loss"][critic] = torch.full_like(state["loss"][critic], float("inf"))
            return state

        return end(self, scalars, poisoned)

    monkeypatch.setattr(Loop, "end_batch", end_batch)
    out = tmp_path / "r"
    with pytest.raises(
        TrainingDiverged, match=r"at batch 2: loss\.\S*critic\S* holds NaN.*batch 1"
    ):
        train(tiny_config("casn-ppo", frames=2 * TINY_BATCH), out, progress=False)
    assert load_checkpoint(out / "checkpoint.pt")["batches"] == 1
