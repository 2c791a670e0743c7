"""The construction-site table of docs/results.md: robot policies on every site layout.

Each policy plays ``--cases`` test cases per layout at ``--n-humans`` workers, in
``--blocks`` disjoint blocks of seeds (block ``k`` starts at ``1000 + k * 100_000``), and
the table gives each figure's mean over the blocks with their lowest and highest value.
A policy given as ``A,B,C`` (the policies of several training seeds) is one row: each
seed's mean over the blocks, then their mean with the lowest and highest seed:

    python benchmarks/sites_table.py --policies orca pretrained:casn-trpo pretrained:casn-site \
        --layouts corridor room site --cases 500 --blocks 3 --out runs/sites_table
    python benchmarks/sites_table.py --policies runs/s2000,runs/s2001,runs/s2002 --blocks 1
    python benchmarks/sites_table.py --policies pretrained:casn-site \
        --world robot_action_mask_steps=2 robot_action_mask_prediction=policy

``--world KEY=VALUE ...`` sets ``CrowdConfig`` fields over each policy's trained world
(values read as TOML, else as strings).

It writes ``sites_table.md`` and ``sites_table.json`` under ``--out`` and prints the table.
"""

from __future__ import annotations

import argparse
import json
import time
import tomllib
from pathlib import Path

import torch

from casn_marl.algorithms.critic_lookahead import PLAYS
from casn_marl.compare import seed_summary
from casn_marl.evaluation import evaluate_policy
from casn_marl.robot_policies import resolve_policy

# (summary key, column title, digits)
COLUMNS = (
    ("success_rate", "success", 3),
    ("collision_rate_worker", "coll. workers", 3),
    ("collision_rate_equipment", "coll. equipment", 3),
    ("collision_rate_obstacle", "coll. obstacles", 3),
    ("timeout_rate", "timeout", 3),
    ("avg_duration_s", "duration (s)", 2),
    ("violation_freq_small", "viol. small", 3),
    ("violation_freq_medium", "viol. medium", 3),
    ("violation_freq_large", "viol. large", 3),
    ("violation_freq_equipment", "viol. equipment", 3),
)


def _cell(summary: dict, key: str, digits: int) -> str:
    value = summary.get(key)
    if value is None:
        return "–"
    lo, hi = summary.get("seed_range", {}).get(key, (value, value))
    if summary.get("seeds", 1) == 1 or lo == hi:
        return f"{value:.{digits}f}"
    return f"{value:.{digits}f} ({lo:.{digits}f}–{hi:.{digits}f})"


def _setting(text: str) -> tuple:
    """``KEY=VALUE`` as ``(key, value)``, the value read as TOML (else kept a string)."""
    key, sep, value = text.partition("=")
    if not sep or not key:
        raise argparse.ArgumentTypeError(f"--world: expected KEY=VALUE, got {text!r}")
    try:
        return key, tomllib.loads(f"v = {value}")["v"]
    except tomllib.TOMLDecodeError:
        return key, value


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--policies", nargs="+", default=["orca", "pretrained:casn-trpo"])
    parser.add_argument("--layouts", nargs="+", default=["corridor", "room", "site"])
    parser.add_argument("--n-humans", type=int, default=10)
    parser.add_argument("--cases", type=int, default=500)
    parser.add_argument("--blocks", type=int, default=3)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--out", type=Path, default=Path("runs/sites_table"))
    parser.add_argument("--world", nargs="*", type=_setting, default=[], metavar="KEY=VALUE")
    parser.add_argument(
        "--play", choices=PLAYS, default=None,
        help="how an actor-critic policy acts (default: its run's eval.play)",
    )  # fmt: skip
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)

    results: dict = {}
    header = "| layout | policy | " + " | ".join(t for _, t, _ in COLUMNS) + " |"
    lines = [header, "|" + "---|" * (len(COLUMNS) + 2)]
    for layout in args.layouts:
        for spec in args.policies:
            t0 = time.process_time()
            seeds = []  # per training seed: its blocks
            for member in spec.split(","):
                seeds.append(
                    [
                        evaluate_policy(
                            resolve_policy(member, args.play), args.n_humans, args.cases,
                            first_seed=1000 + k * 100_000, layout=layout,
                            world=dict(args.world),
                        )[1]
                        for k in range(args.blocks)
                    ]
                )  # fmt: skip
            if len(seeds) == 1:  # the spread over the blocks
                summary = seed_summary(seeds[0])
            else:  # the spread over the seeds, each the mean of its blocks
                means = [seed_summary(b) for b in seeds]
                own = ("seeds", "seed_range")  # the blocks' spread, not the seeds'
                summary = seed_summary(
                    [{k: v for k, v in m.items() if k not in own} for m in means]
                )
            summary["cpu_s"] = time.process_time() - t0
            results.setdefault(layout, {})[spec] = {"mean": summary, "blocks": seeds}
            cells = " | ".join(_cell(summary, k, d) for k, _, d in COLUMNS)
            lines.append(f"| {layout} | `{spec}` | {cells} |")
            print(lines[-1], f"({summary['cpu_s']:.0f} s CPU)", flush=True)
    table = "\n".join(lines)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "sites_table.md").write_text(
        f"{args.cases} test cases per layout and block, {args.blocks} blocks, "
        f"{args.n_humans} workers; mean (lowest–highest block)\n\n{table}\n"
    )
    (args.out / "sites_table.json").write_text(json.dumps(results, indent=1, default=str))
    print(table)


if __name__ == "__main__":
    main()
