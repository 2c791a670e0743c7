"""Safe under ``fork``: forked children of a process that used the world compute on one
torch thread.

torch's intra-op pool (OpenMP) does not survive ``fork``: a child that runs a parallel
torch kernel after its parent started the pool waits forever for threads it does not
have, with 0 CPU time. Fork-based vectorisers (gymnasium's ``AsyncVectorEnv``, whose
default context on Linux is ``fork``, and SuperSuit's ``concat_vec_envs_v1(num_cpus>0)``)
meet it as soon as the parent stepped an env once. Importing ``casn_marl`` registers
:func:`one_thread_after_fork`, run in every forked child: it sets one torch thread, so
the child never touches the parent's pool; vectorised children are one env each, where a
single thread is what a step needs. Call ``torch.set_num_threads`` in the child (e.g. in
the env factory) to choose otherwise.
"""

from __future__ import annotations

import os

import torch

__all__ = ["one_thread_after_fork"]


def one_thread_after_fork() -> None:
    """Set one torch intra-op thread in a forked child (registered at import)."""
    torch.set_num_threads(1)


if hasattr(os, "register_at_fork"):  # POSIX only; spawn-based platforms need nothing
    os.register_at_fork(after_in_child=one_thread_after_fork)
