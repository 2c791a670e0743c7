"""ORCA with obstacles against ORCA without, on recorded world states, in one run.

States are recorded from :class:`~casn_marl.world.CrowdWorld` (10 ORCA workers, the robot
standing still) on the ``site`` layout (or ``--layout``) and in the open world, at every
batch size: the arguments of each ``orca_velocities`` call of a few steps. Each is then
solved, in interleaved rounds and on this process's CPU clock (one torch thread):

* ``open``: the open world's states, without obstacles;
* ``layout, reference``: the layout's states by the obstacle ORCA as first written
  (``tests/orca_obstacles_reference.py``, the same bits);
* ``layout``: by :func:`casn_marl.orca.orca_velocities` with the layout's obstacles;
* ``layout, numba``: the same with ``kernel="numba"`` (:mod:`casn_marl.orca_numba`, the
  same bits, checked), where numba is installed.

The ratios to ``open`` are what to read. Usage::

    python benchmarks/orca_obstacles.py                      # B = 1, 32, 1024, 4096
    python benchmarks/orca_obstacles.py --batch-sizes 32 1024 --profile 1024
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import torch

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.join(ROOT, "tests"))

import orca_obstacles_reference as reference  # noqa: E402

from casn_marl import (  # noqa: E402
    CrowdConfig,
    CrowdWorld,
    orca_numba,  # noqa: E402
)
from casn_marl import orca as orca_module  # noqa: E402


def record(layout: str, b: int, n: int, warmup: int, steps: int) -> list:
    """The ``(args, kwargs)`` of the world's ORCA calls over ``steps`` steps, after
    ``warmup`` untimed ones (the crowd under way)."""
    calls = []
    solve = orca_module.orca_velocities

    def spy(*args, **kwargs):
        calls.append((args, kwargs))
        return solve(*args, **kwargs)

    world = CrowdWorld(CrowdConfig(n_humans=n, max_humans=n, layout=layout), b)
    world.reset(torch.arange(b) + 1000)
    still = torch.zeros(b, dtype=torch.int64)
    for _ in range(warmup):
        world.step(still)
    orca_module.orca_velocities = spy
    try:
        for _ in range(steps):
            world.step(still)
    finally:
        orca_module.orca_velocities = solve
    return calls


def by_reference(args, kwargs):
    """The reference obstacle ORCA on one recorded call."""
    obst = kwargs["obstacles"].expand(args[0].shape[0])
    scalars = ("time_step", "neighbor_dist", "max_neighbors", "time_horizon", "time_horizon_obst")
    return reference.orca_with_obstacles(obst, *args, *(kwargs[k] for k in scalars))[0]


def by_kernel(args, kwargs):
    """The same call on the numba kernel."""
    return orca_module.orca_velocities(*args, **{**kwargs, "kernel": "numba"})


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--batch-sizes", type=int, nargs="+", default=[1, 32, 1024, 4096])
    parser.add_argument("--layout", default="site")
    parser.add_argument("--n-humans", type=int, default=10)
    parser.add_argument("--warmup-steps", type=int, default=8)
    parser.add_argument("--steps", type=int, default=4, help="recorded steps per batch size")
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--no-reference", action="store_true", help="skip the reference")
    parser.add_argument("--profile", type=int, default=None, metavar="B", help="cProfile at B")
    args = parser.parse_args(argv)
    torch.set_num_threads(1)

    print(
        f"{args.n_humans} ORCA workers, `{args.layout}` against `open`, {args.steps} recorded "
        f"steps, {args.rounds} rounds, process CPU time, torch {torch.__version__}, 1 thread\n"
    )
    numba = orca_numba.available()
    print(
        "| B | open (ms) | layout, reference (ms) | layout (ms) | layout, numba (ms) "
        "| reference / open | layout / open | numba / open |"
    )
    print("|---:|---:|---:|---:|---:|---:|---:|---:|")
    for b in args.batch_sizes:
        site = record(args.layout, b, args.n_humans, args.warmup_steps, args.steps)
        free = record("open", b, args.n_humans, args.warmup_steps, args.steps)
        kernels = {
            "open": (free, lambda a, k: orca_module.orca_velocities(*a, **k)),
            "layout": (site, lambda a, k: orca_module.orca_velocities(*a, **k)),
        }
        if not args.no_reference:
            kernels["reference"] = (site, by_reference)
        if numba:
            kernels["numba"] = (site, by_kernel)
        for a, k in site:  # the same bits, or the table would mean nothing
            if not args.no_reference:
                assert torch.equal(orca_module.orca_velocities(*a, **k), by_reference(a, k))
            if numba:
                assert torch.equal(orca_module.orca_velocities(*a, **k), by_kernel(a, k))
        spent = dict.fromkeys(kernels, 0.0)
        for _ in range(args.rounds):
            for name, (calls, solve) in kernels.items():
                t0 = time.process_time()
                for a, k in calls:
                    solve(a, k)
                spent[name] += time.process_time() - t0
        ms = {k: 1e3 * v / (args.rounds * len(kernels[k][0])) for k, v in spent.items()}
        cell = {k: f"{v:.2f}" for k, v in ms.items()}
        ratio = {k: f"{v / ms['open']:.1f}x" for k, v in ms.items()}
        print(
            f"| {b} | {cell['open']} | {cell.get('reference', '')} | {cell['layout']} | "
            f"{cell.get('numba', '')} | {ratio.get('reference', '')} | {ratio['layout']} | "
            f"{ratio.get('numba', '')} |"
        )
        if args.profile == b:
            import cProfile
            import pstats

            prof = cProfile.Profile()
            prof.enable()
            for a, k in site:
                orca_module.orca_velocities(*a, **k)
            prof.disable()
            pstats.Stats(prof, stream=sys.stderr).sort_stats("tottime").print_stats(15)
    return 0


if __name__ == "__main__":
    sys.exit(main())
