"""Where a value-based robot (CASN-DQN, DQN, SARL) collides: trapped, or by choice.

Plays CrowdNav's test cases with a value policy's greedy lookahead and, at every step
where the chosen action collides, asks whether any of the 81 candidate actions would
not have collided in that step. Also plays the same cases with the lookahead scoring a
candidate that collides or reaches the goal by its reward alone (``terminal_scores=
"reward"``, the rule of the TD targets), where CrowdNav's lookahead, and ours by default,
adds ``gamma * V`` of the state it ends in. Usage::

    python benchmarks/lookahead_collisions.py runs/casn-dqn --n-humans 10 --episodes 500
"""

from __future__ import annotations

import argparse
import json
import time

import torch

from casn_marl.algorithms.sarl import sarl_lookahead
from casn_marl.evaluation import evaluate
from casn_marl.robot_policies import load_policy, policy_file, resolve_policy

SUMMARY = ("success_rate", "collision_rate", "timeout_rate", "violation_freq_large")


def play(value_net, world: dict, n_humans: int, episodes: int, terminal_scores: str) -> dict:
    """One evaluation in the policy's trained ``world``; ``terminal_scores`` is
    ``"bootstrap"`` (CrowdNav's) or ``"reward"``."""
    counts = {"collisions_with_a_safe_action": 0, "collisions_trapped": 0, "steps": 0}

    def act(world):
        r = sarl_lookahead(world, value_net, terminal_scores=terminal_scores)
        action = r.greedy_action  # [B]
        colliding = r.terminal & (r.reward < 0)  # [B, A]: timeouts score 0, successes 1
        live = ~world.done
        chosen = colliding.gather(1, action[:, None])[:, 0] & live
        safe = (~colliding).any(dim=1)
        counts["collisions_with_a_safe_action"] += int((chosen & safe).sum())
        counts["collisions_trapped"] += int((chosen & ~safe).sum())
        counts["steps"] += int(live.sum())
        return action, r.worker_velocity

    start = time.time()
    summary = evaluate(act, n_humans=n_humans, episodes=episodes, **world).summary
    return {
        "terminal_scores": terminal_scores,
        **{k: summary[k] for k in SUMMARY},
        **counts,
        "seconds": round(time.time() - start, 1),
    }


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("policy", help="a value-based run directory, policy.pt or pretrained:NAME")
    parser.add_argument("--n-humans", type=int, default=10)
    parser.add_argument("--episodes", type=int, default=500)
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    value_net, meta = load_policy(policy_file(args.policy))
    if meta["learner"] not in ("value", "sarl"):
        raise SystemExit(f"{args.policy}: not a value-based policy (learner {meta['learner']!r})")
    value_net.eval()
    world = resolve_policy(args.policy).trained_world()
    for terminal_scores in ("bootstrap", "reward"):
        row = play(value_net, world, args.n_humans, args.episodes, terminal_scores)
        print(json.dumps(row))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
