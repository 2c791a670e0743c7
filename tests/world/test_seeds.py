"""The seed scheme (casn_marl.seeds) is the one every part draws from."""

import torch

import casn_marl
from casn_marl import seeds
from casn_marl.torchrl import CASNEnv


def test_run_blocks_never_meet_the_test_split_or_each_other():
    bases = [
        seeds.run_seed_base(s, w)
        for s in (0, 1, seeds.MAX_RUN_SEED - 1)
        for w in (0, 1, seeds.MAX_WORKERS - 1, seeds.DEMONSTRATION_STREAM)
    ]
    assert min(bases) == seeds.TRAIN_SEED_OFFSET > seeds.TEST_SEED_OFFSET + 499
    ordered = sorted(bases)
    assert all(b - a >= seeds.WORKER_SEED_STRIDE for a, b in zip(ordered, ordered[1:]))
    assert max(bases) + seeds.WORKER_SEED_STRIDE <= 2**63 - 1


def test_casn_env_plays_the_batch_scheme():
    env = CASNEnv(4, n_humans=2, seed=1000)
    first = env.reset()["robot", "info", "episode_seed"].reshape(-1)
    assert (
        first.tolist()
        == seeds.batch_seeds(1000, torch.zeros(4, dtype=torch.int64), 4, torch.arange(4)).tolist()
    )
    assert env.next_seeds(torch.tensor([2])).tolist() == [1000 + 4 + 2]


def test_pettingzoo_view_plays_the_stream_scheme():
    env = casn_marl.parallel_env(n_humans=2)
    env.reset(seed=7)
    env.reset()
    env.reset()
    assert env.unwrapped.episode_seed == seeds.stream_seed(7, 2) == 7 + 2 * 2**32


def test_evaluation_cases_are_consecutive_seeds():
    assert seeds.case_seeds(seeds.TEST_SEED_OFFSET, 3, 4).tolist() == [1003, 1004, 1005, 1006]
