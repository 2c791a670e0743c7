"""One benchmark on two checkouts of the package, alternated in one run: the after/before ratio.

    python benchmarks/before_after.py BEFORE_DIR [AFTER_DIR] [--rounds 2] -- env_step.py --warmup 2

Runs ``benchmarks/SCRIPT`` (``env_step.py`` or ``train_step.py``, with the arguments after
``--``) from ``AFTER_DIR`` (default: this checkout) with ``PYTHONPATH`` set to each checkout
in turn, ``--rounds`` times each, alternating, so that load from elsewhere on a shared
machine hits both alike. Each run's table is read back and every row's best rate is
printed for both, with the ratio after / before. The script itself is always the after
checkout's, so both sides run the same measurement.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent


def run_once(script: Path, tree: Path, args: list[str]) -> dict[str, float]:
    """``{row: rate}`` of one run of ``script`` against the package in ``tree``."""
    env = dict(os.environ, PYTHONPATH=str(tree))
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "rows"
        if script.name == "env_step.py":
            extra = ["--json", str(out)]
        else:
            extra = ["--csv", str(out)]
        subprocess.run([sys.executable, str(script), *args, *extra], env=env, check=True, cwd=tree)
        if script.name == "env_step.py":
            rows = json.loads(out.read_text())["rows"]
            return {f"{r['path']} B={r['batch_size']}": r["env_steps_per_s"] for r in rows}
        with out.open() as f:
            return {r["path"]: float(r["frames_per_s"]) for r in csv.DictReader(f)}


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    split = argv.index("--") if "--" in argv else len(argv)
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("before", type=Path)
    p.add_argument("after", type=Path, nargs="?", default=HERE.parent)
    p.add_argument("--rounds", type=int, default=2)
    args = p.parse_args(argv[:split])
    rest = argv[split + 1 :]
    if not rest:
        p.error("name the benchmark after --, e.g. -- env_step.py --warmup 2")
    script = HERE / rest[0]
    best: dict[str, dict[str, float]] = {"before": {}, "after": {}}
    for _ in range(args.rounds):
        for side, tree in (("before", args.before), ("after", args.after)):
            for row, rate in run_once(script, tree.resolve(), rest[1:]).items():
                best[side][row] = max(rate, best[side].get(row, 0.0))
    print(f"\n{script.name} {' '.join(rest[1:])}: best of {args.rounds} alternated runs each")
    print("| row | before | after | after / before |")
    print("|---|---:|---:|---:|")
    for row, before in best["before"].items():
        after = best["after"].get(row)
        if after is None:
            print(f"| {row} | {before:,.0f} | (absent) | |")
        else:
            print(f"| {row} | {before:,.0f} | {after:,.0f} | {after / before:.2f}x |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
