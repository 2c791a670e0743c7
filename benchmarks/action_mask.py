"""What ``robot_action_mask`` costs: ``CASNEnv(B)`` steps without the mask, with the
one-step mask, with the two-step one (``robot_action_mask_steps=2``, each prediction) and
with the zone shield over it (``robot_action_mask_zones``, one step and two), in one run.

The envs play the same layout and seeds with random robot actions and automatic resets
(``rand_action`` then ``step_and_maybe_reset``, as TorchRL's collectors), in interleaved
slices of about ``--slice`` seconds of process CPU time, so that load from elsewhere hits
them alike. It prints each env's steps per CPU second and its ratio to the unmasked one::

    python benchmarks/action_mask.py --layout site --num-envs 1024 --rounds 4
"""

from __future__ import annotations

import argparse
import time

import torch

from casn_marl.torchrl import CASNEnv


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--layout", default="site")
    parser.add_argument("--num-envs", type=int, default=1024)
    parser.add_argument("--n-humans", type=int, default=10)
    parser.add_argument("--rounds", type=int, default=4)
    parser.add_argument("--slice", type=float, default=3.0, help="CPU seconds per row and round")
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)

    variants = {
        "without the mask": {},
        "one step": {"robot_action_mask": True},
        "two steps, current velocities": {"robot_action_mask": True,
                                          "robot_action_mask_steps": 2},
        "two steps, the policy's commands": {"robot_action_mask": True,
                                             "robot_action_mask_steps": 2,
                                             "robot_action_mask_prediction": "policy"},
        "and the zone shield": {"robot_action_mask": True, "robot_action_mask_steps": 2,
                                "robot_action_mask_prediction": "policy",
                                "robot_action_mask_zones": True},
        "and the two-step zone shield": {"robot_action_mask": True,
                                         "robot_action_mask_steps": 2,
                                         "robot_action_mask_prediction": "policy",
                                         "robot_action_mask_zones": True,
                                         "robot_action_mask_zone_steps": 2},
    }  # fmt: skip
    rows = {}
    for name, world in variants.items():
        env = CASNEnv(args.num_envs, n_humans=args.n_humans, layout=args.layout, seed=0,
                      validate_inputs=False, **world)  # fmt: skip
        td = env.reset()
        for _ in range(20):  # into the episodes: the robots near workers and walls
            td = env.step_and_maybe_reset(env.rand_action(td))[1]
        rows[name] = {"env": env, "td": td, "steps": 0, "cpu": 0.0}
    for _ in range(args.rounds):
        for row in rows.values():
            env, td = row["env"], row["td"]
            t0 = time.process_time()
            while time.process_time() - t0 < args.slice:
                td = env.step_and_maybe_reset(env.rand_action(td))[1]
                row["steps"] += env.num_envs
            row["cpu"] += time.process_time() - t0
            row["td"] = td
    rate = {name: row["steps"] / row["cpu"] for name, row in rows.items()}
    print(f"CASNEnv({args.num_envs}) on {args.layout!r}, {args.n_humans} workers, "
          f"{args.threads} torch thread(s), {args.rounds} rounds; env-steps per CPU second")  # fmt: skip
    base = rate["without the mask"]
    for name, r in rate.items():
        print(f"  {name:34s} {r:10,.0f}   {r / base:.3f}x")


if __name__ == "__main__":
    main()
