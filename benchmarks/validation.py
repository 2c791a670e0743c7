"""What CASNEnv's input validation (``validate_inputs``) costs per step.

Steps ``CASNEnv(B)`` with random valid actions, alternating steps with the checks on and
off (so that a busy machine slows both alike), and times the checks alone. Usage::

    python benchmarks/validation.py                       # B = 4096, 10 ORCA workers
    python benchmarks/validation.py --batch-size 1024 --steps 30
"""

from __future__ import annotations

import argparse
import time

import torch

from casn_marl.torchrl import CASNEnv, checks


def measure(batch_size: int, steps: int, **config) -> dict[str, float]:
    env = CASNEnv(batch_size, n_humans=10, max_humans=10, seed=0, **config)
    b, n = batch_size, env.config.max_humans
    continuous = env.config.robot_action == "continuous"

    def act(td):
        if continuous:
            td.set(("robot", "action"), torch.rand(b, 1, 2) * 2 - 1)
        else:
            td.set(("robot", "action"), torch.randint(0, 81, (b, 1)))
        if env.workers_as_agents:
            td.set(("worker", "action"), torch.rand(b, n, 2) * 2 - 1)
        return td

    td = env.reset()
    times: dict[bool, list[float]] = {True: [], False: []}
    for i in range(2 * steps):
        env.validate_inputs = bool(i % 2)
        td = act(td)
        start = time.perf_counter()
        out, td = env.step_and_maybe_reset(td)
        times[env.validate_inputs].append(time.perf_counter() - start)
    td = act(td)
    start = time.perf_counter()
    for _ in range(50):
        checks.checked_actions(env, td)
    check = (time.perf_counter() - start) / 50
    step = sorted(times[False])[len(times[False]) // 2]
    return {"step_s": step, "check_s": check, "share": check / step}


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--batch-size", type=int, default=4096)
    parser.add_argument("--steps", type=int, default=10)
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    for label, config in (
        ("discrete robot, ORCA workers", {}),
        (
            "continuous robot, worker actions",
            dict(robot_action="continuous", workers_as_agents=True),
        ),
    ):
        r = measure(args.batch_size, args.steps, **config)
        print(
            f"B={args.batch_size} {label}: step {r['step_s'] * 1e3:.1f} ms, "
            f"checks {r['check_s'] * 1e3:.3f} ms ({100 * r['share']:.2f} %)"
        )


if __name__ == "__main__":
    main()
