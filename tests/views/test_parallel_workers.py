"""Seeds in TorchRL's ParallelEnv workers: each worker plays its own stream."""

import pytest
import torch

from casn_marl.seeds import WORKER_SEED_STRIDE, worker_stream
from casn_marl.torchrl import CASNEnv
from casn_marl.torchrl.casn_env import parallel_worker_index


def test_worker_stream_is_disjoint_per_worker_and_wraps_in_int64():
    assert worker_stream(5, 0) == 5 and worker_stream(5, 3) == 5 + 3 * WORKER_SEED_STRIDE
    assert -(2**63) <= worker_stream(2**63 - 1, 2) < 2**63


def test_outside_a_parallel_worker_the_seed_is_the_one_given():
    assert parallel_worker_index() is None
    env = CASNEnv(2, n_humans=2, seed=7, human_policy="linear")
    assert env.parallel_worker is None and env.seed_base == 7


@pytest.mark.slow
def test_parallel_env_workers_built_with_one_seed_play_distinct_crowds():
    from torchrl.envs import EnvCreator, ParallelEnv

    make = EnvCreator(lambda: CASNEnv(2, n_humans=3, seed=0, human_policy="linear"))
    penv = ParallelEnv(3, make)
    try:
        td = penv.reset()
    finally:
        penv.close()
    seeds = td["robot", "info", "episode_seed"].squeeze(-1)
    expected = [[worker_stream(0, w) + b for b in range(2)] for w in range(3)]
    assert seeds.tolist() == expected
    first = td["robot", "observation", "workers"][:, 0]
    assert not torch.equal(first[0], first[1]) and not torch.equal(first[1], first[2])
