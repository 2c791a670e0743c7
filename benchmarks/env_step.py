"""Env-steps per second of CASNEnv beside PettingZooWrapper and the bare core.

Three ways to step N workers with a random robot policy, automatic resets included:

* ``CASNEnv(B)`` for each batch size B, in the loop TorchRL's ``rollout`` and collectors
  run (``rand_action``, ``step_and_maybe_reset``; storing the steps is left out);
* ``PettingZooWrapper(casn_marl.parallel_env(...))`` (B = 1, fewer steps), in the same
  loop. The wrapper sends an action for every agent; the workers' ones are dropped so that
  the workers run the scripted human policy, as in the other two rows;
* the bare core: a ``CrowdWorld.step`` loop that reads the robot observation (what any
  policy needs) and resets finished envs, for reference.

The CASNEnv and core loops of one batch size run in alternating chunks of steps, so that
a shared, busy machine slows both alike; their ratio is then meaningful even when the
absolute figures are not. Usage::

    python benchmarks/env_step.py --batch-sizes 1 64 1024 4096 --steps 60 --human-policy orca
    python benchmarks/env_step.py --json results.json   # also write the figures
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time

import torch
from torchrl.envs import PettingZooWrapper

from casn_marl.core import CrowdWorld
from casn_marl.pettingzoo_env import ROBOT, CASNParallelEnv
from casn_marl.torchrl import CASNEnv

WARMUP = 3


class _ScriptedWorkers(CASNParallelEnv):
    """The PettingZoo env, ignoring the worker actions that PettingZooWrapper always sends."""

    def step(self, actions):
        return super().step({ROBOT: actions[ROBOT]})


def _torchrl_loop(env):
    """A function running ``k`` steps of ``env`` as TorchRL's rollout does."""
    state = {"td": env.reset()}

    def run(k: int) -> None:
        td = state["td"]
        for _ in range(k):
            td = env.rand_action(td)
            _, td = env.step_and_maybe_reset(td)
        state["td"] = td

    return run


def _core_loop(b: int, n: int, policy: str):
    """A function running ``k`` steps of a bare ``CrowdWorld``."""
    world = CrowdWorld(batch_size=b, n_humans=n, max_humans=n, human_policy=policy)
    world.reset(torch.arange(b))
    state = {"next_seed": b}

    def run(k: int) -> None:
        for _ in range(k):
            world.robot_observation()
            result = world.step(torch.randint(0, 81, (b,)))
            if bool(result.done.any()):
                ids = result.done.nonzero().squeeze(1)
                seed = state["next_seed"]
                world.reset(torch.arange(seed, seed + ids.numel()), ids)
                state["next_seed"] = seed + ids.numel()

    return run


def _timed(run, k: int) -> float:
    start = time.perf_counter()
    run(k)
    return time.perf_counter() - start


def bench_pair(b: int, steps: int, chunk: int, n: int, policy: str) -> tuple[float, float]:
    """Env-steps/s of ``CASNEnv(b)`` and of the bare core, run in alternating chunks."""
    env = _torchrl_loop(CASNEnv(b, n_humans=n, max_humans=n, seed=0, human_policy=policy))
    core = _core_loop(b, n, policy)
    env(WARMUP)
    core(WARMUP)
    t_env = t_core = 0.0
    done = 0
    while done < steps:
        k = min(chunk, steps - done)
        t_core += _timed(core, k)
        t_env += _timed(env, k)
        done += k
    return b * steps / t_env, b * steps / t_core


def bench_wrapper(steps: int, n: int, policy: str) -> float:
    """Env-steps/s of ``PettingZooWrapper(parallel_env(...))``, one env."""
    pz = _ScriptedWorkers(n_humans=n, max_humans=n, human_policy=policy)
    run = _torchrl_loop(PettingZooWrapper(pz, use_mask=True, done_on_any=False, seed=0))
    run(WARMUP)
    return steps / _timed(run, steps)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--batch-sizes", type=int, nargs="+", default=[1, 64, 1024, 4096])
    parser.add_argument("--steps", type=int, default=60, help="steps per CASNEnv/core run")
    parser.add_argument("--chunk", type=int, default=10, help="steps per alternating chunk")
    parser.add_argument("--wrapper-steps", type=int, default=30, help="steps of the wrapper run")
    parser.add_argument("--n-humans", type=int, default=10)
    parser.add_argument("--human-policy", default="orca")
    parser.add_argument("--threads", type=int, default=None, help="torch threads")
    parser.add_argument(
        "--json",
        nargs="?",
        const="-",
        default=None,
        metavar="PATH",
        help="also write the figures as JSON to PATH (stdout without PATH)",
    )
    args = parser.parse_args(argv)
    if args.threads is not None:
        torch.set_num_threads(args.threads)
    n, policy = args.n_humans, args.human_policy

    wrapper = bench_wrapper(args.wrapper_steps, n, policy)
    rows = []
    for b in args.batch_sizes:
        casn, core = bench_pair(b, args.steps, args.chunk, n, policy)
        rows.append(
            {
                "batch_size": b,
                "casn_env": casn,
                "core": core,
                "vs_wrapper": casn / wrapper,
                "core_over_env": core / casn,
            }
        )

    print(
        f"N = {n} workers, human policy {policy!r}, {args.steps} steps (wrapper "
        f"{args.wrapper_steps}); torch {torch.__version__}, {torch.get_num_threads()} "
        f"threads, {platform.machine()}\n"
    )
    print("| what | B | env-steps/s | x wrapper | core / CASNEnv speed |")
    print("|---|---:|---:|---:|---:|")
    print(f"| PettingZooWrapper(parallel_env) | 1 | {wrapper:,.0f} | 1.0 | |")
    for row in rows:
        b, casn, core = row["batch_size"], row["casn_env"], row["core"]
        print(f"| CASNEnv | {b} | {casn:,.0f} | {casn / wrapper:,.1f} | {core / casn:.2f} |")
        print(f"| bare core | {b} | {core:,.0f} | {core / wrapper:,.1f} | |")
    if args.json is not None:
        data = {
            "n_humans": n,
            "human_policy": policy,
            "steps": args.steps,
            "wrapper_steps": args.wrapper_steps,
            "threads": torch.get_num_threads(),
            "wrapper": wrapper,
            "rows": rows,
        }
        text = json.dumps(data, indent=2)
        if args.json == "-":
            print(text)
        else:
            with open(args.json, "w") as f:
                f.write(text + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
