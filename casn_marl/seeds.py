"""The seed scheme: where every episode's seed comes from, in one place.

An episode's crowd is a pure function of its seed (:mod:`casn_marl.rng`), so a seed names
a test case. Every part of the package draws its seeds from the functions below:

- **CrowdNav's splits.** Validation cases are seeds 0-99, test cases 1000-1499 (case ``i``
  is seed ``TEST_SEED_OFFSET + i``), and training plays seeds from 2000 on, so it never
  plays a validation or test case.
- **A training run** with run seed ``S`` gives collector worker ``w`` (a process or a
  Ray actor) the block that starts at :func:`run_seed_base` ``(S, w)``:
  ``2000 + S * RUN_SEED_STRIDE + w * WORKER_SEED_STRIDE``. Each block holds
  ``WORKER_SEED_STRIDE = 2**29`` episodes; the block ``w = DEMONSTRATION_STREAM`` holds the
  imitation demonstrations. Runs with different seeds, the workers of one run and its
  demonstrations never play the same crowd.
- **A batched env** (:class:`~casn_marl.torchrl.CASNEnv`) with base ``s`` gives env ``b``'s
  ``k``-th automatic episode the seed :func:`batch_seeds` ``= s + k * num_envs + b``.
- **A TorchRL ``ParallelEnv`` worker** ``w`` that builds its env with base ``s`` (the
  same ``EnvCreator`` or function in every worker) plays the base :func:`worker_stream`
  ``= s + w * WORKER_SEED_STRIDE``: workers never replay each other, worker 0 plays ``s``.
- **The PettingZoo view** reset with seed ``S`` plays the stream ``S + k * 2**32``
  (:func:`stream_seed`, ``k = 0, 1, ...``) on its unseeded resets; two streams of seeds
  in ``[0, 2**32)`` never meet.
"""

from __future__ import annotations

import torch

__all__ = [
    "VALIDATION_SEED_OFFSET",
    "TEST_SEED_OFFSET",
    "TRAIN_SEED_OFFSET",
    "MAX_WORKERS",
    "WORKER_SEED_STRIDE",
    "DEMONSTRATION_STREAM",
    "RUN_SEED_STRIDE",
    "MAX_RUN_SEED",
    "SEED_STREAM_STRIDE",
    "case_seeds",
    "run_seed_base",
    "batch_seeds",
    "stream_seed",
    "worker_stream",
]

#: CrowdNav's seed offsets: validation cases 0-99, test cases 1000-1499, training 2000+.
VALIDATION_SEED_OFFSET = 0
TEST_SEED_OFFSET = 1000
TRAIN_SEED_OFFSET = 2000

#: The most collector workers one run may have (their seed blocks stay within int64).
MAX_WORKERS = 1024
#: Episodes in one collector worker's block of a run.
WORKER_SEED_STRIDE = 2**29
#: The block of a run that holds its imitation demonstrations.
DEMONSTRATION_STREAM = MAX_WORKERS
#: One run seed's blocks: one per worker and one for the demonstrations.
RUN_SEED_STRIDE = (MAX_WORKERS + 1) * WORKER_SEED_STRIDE
#: Run seeds are below this, so that every episode seed fits in int64.
MAX_RUN_SEED = 2**22

#: The PettingZoo view's stride between the episodes of one seed's stream.
SEED_STREAM_STRIDE = 2**32


def case_seeds(first_seed: int, start: int, count: int, device=None) -> torch.Tensor:
    """``[count]`` int64 seeds of test cases ``start, ..., start + count - 1`` of the split
    that begins at ``first_seed`` (1000 for CrowdNav's test split, 0 for validation)."""
    # The offset after the arange: its end, one past the last seed, may not fit in int64.
    return torch.arange(count, device=device) + (first_seed + start)


def run_seed_base(seed: int, worker: int = 0) -> int:
    """The first episode seed of collector ``worker`` of the run seeded ``seed``
    (``worker = DEMONSTRATION_STREAM``: the imitation demonstrations)."""
    return TRAIN_SEED_OFFSET + seed * RUN_SEED_STRIDE + worker * WORKER_SEED_STRIDE


def batch_seeds(base: int, episode: torch.Tensor, num_envs: int, env_ids) -> torch.Tensor:
    """Automatic episode seeds of a batch of ``num_envs`` envs: ``base + episode * num_envs
    + env_ids``, for episode counters ``episode`` and env indices ``env_ids`` (int64 tensors
    that broadcast, e.g. ``[E]`` each, or ``[B, 1]`` against ``[1, K]``)."""
    return base + episode * num_envs + env_ids


def stream_seed(seed: int, index) -> int | torch.Tensor:
    """Episode ``index`` (an int or an int64 tensor) of the stream of ``seed``:
    ``seed + index * 2**32``."""
    return seed + index * SEED_STREAM_STRIDE


def worker_stream(base: int, worker: int) -> int:
    """The base of episode seeds of process worker ``worker`` (0, 1, ...) whose env was
    built with ``base``: ``base + worker * WORKER_SEED_STRIDE``, wrapped into int64."""
    seed = base + worker * WORKER_SEED_STRIDE
    return (seed + 2**63) % 2**64 - 2**63
