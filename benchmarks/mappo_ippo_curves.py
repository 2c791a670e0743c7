"""The workers' goal rate in runs of TorchRL's ``mappo_ippo.py`` on ``CASNEnv``, as a picture.

``mappo_ippo.py`` with ``logger.backend=csv`` writes one CSV per logged scalar under
``<run>/<experiment>/scalars/``. Its ``log_training`` averages every root
``("agents", "info")`` entry of a batch; ``CASNEnv`` repeats an episode's outcomes at the
reset that follows it, so ``train_info_arrived`` over ``train_info_ended`` is the goal rate
of the worker-episodes that ended in that batch. Usage::

    python benchmarks/mappo_ippo_curves.py --out docs/assets/mappo_ippo_curve.png \\
        "IPPO, lr 5e-4=runs/e5" "IPPO, lr 2e-4, zeros=runs/e7"
"""

from __future__ import annotations

import argparse
import csv
from pathlib import Path


def read_scalar(run: Path, name: str) -> dict[int, float]:
    """``{iteration: value}`` of the scalar ``name`` of a run directory."""
    (path,) = run.glob(f"*/scalars/{name}.csv")
    with path.open() as f:
        return {int(step): float(value) for step, value in csv.reader(f)}


def goal_rate(run: Path) -> list[tuple[int, float, float]]:
    """``[(frames, goal rate, loop time s)]`` of the iterations in which episodes ended."""
    arrived, ended = read_scalar(run, "train_info_arrived"), read_scalar(run, "train_info_ended")
    frames, time = read_scalar(run, "train_total_frames"), read_scalar(run, "train_total_time")
    return [(int(frames[i]), arrived[i] / ended[i], time[i]) for i in sorted(ended) if ended[i]]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+", help="LABEL=RUN_DIR (mappo_ippo.py's hydra.run.dir)")
    parser.add_argument("--out", type=Path, required=True, help="the PNG to write")
    args = parser.parse_args()
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 3.6))
    for spec in args.runs:
        label, _, run = spec.rpartition("=")
        curve = goal_rate(Path(run))
        ax.plot([c[0] for c in curve], [c[1] for c in curve], label=label or run)
        best = max(curve, key=lambda c: c[1])
        print(
            f"{label}: best {best[1]:.3f} at {best[0]} frames ({best[2]:.0f} s of its loop); "
            f"last {curve[-1][1]:.3f} at {curve[-1][0]} frames ({curve[-1][2]:.0f} s)"
        )
    ax.axhline(0.9, color="grey", ls="--", lw=0.8)
    ax.set_xlabel("frames")
    ax.set_ylabel("goal rate (episodes ended in the batch)")
    ax.set_ylim(0, 1.02)
    ax.set_title("TorchRL mappo_ippo.py on CASNEnv: 5 worker agents, ORCA robot")
    ax.legend(loc="lower right", fontsize=8)
    fig.tight_layout()
    fig.savefig(args.out, dpi=100)


if __name__ == "__main__":
    main()
