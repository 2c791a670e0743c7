"""Bad input raises a clear error before any state changes (issue 13, items 1-7)."""

from __future__ import annotations

import torch

from casn_marl.core import CrowdWorld


def _crowd(seed: int) -> torch.Tensor:
    world = CrowdWorld(n_humans=5, batch_size=1)
    world.reset([seed])
    return torch.cat([world.position.flatten(), world.goal.flatten(), world.worker_type.flatten()])


def test_seeds_that_fold_to_the_same_32_bits_give_distinct_crowds():
    crowds = [_crowd(s) for s in (0, -1, 2**32 + 1, 2**32, -(2**63), 2**63 - 1)]
    for i in range(len(crowds)):
        for j in range(i):
            assert not torch.equal(crowds[i], crowds[j]), (i, j)


def test_seeds_below_2_32_keep_their_crowds():
    from casn_marl.rng import uniform

    # Values of the hash before the high word entered it (CrowdNav's test seeds unchanged).
    got = uniform(torch.tensor([0, 1, 5, 1000, 2**32 - 1]), 1).tolist()
    assert got == [0.33246368169784546, 0.3466615080833435, 0.43116700649261475,
                   0.39387351274490356, 0.05145001411437988]  # fmt: skip
