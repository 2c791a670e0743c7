"""``casn ablate``: robot policies against every worker policy, on the same test cases.

Each row plays CrowdNav's test cases (seeds from 1000) with one robot policy among
workers driven by one human policy; only the workers' policy changes between the rows of
a robot, so the table shows how much of a score is due to how the workers move. The
table is the paper's columns (:func:`~casn_marl.metrics.summarize`); the plot shows the
success rate and the large-zone violation frequency per worker policy.
"""

from __future__ import annotations

import csv
from collections.abc import Sequence
from pathlib import Path

from .metrics import SUMMARY_KEYS, format_markdown_row

__all__ = ["ablate", "ablation_table", "plot_ablation", "write_csv"]


def ablate(
    policies: Sequence[str],
    human_policies: Sequence[str],
    n_humans: Sequence[int] = (10,),
    episodes: int = 500,
    device="cpu",
    progress=None,
) -> list[dict]:
    """Evaluate every ``(robot policy, human policy, workers)`` triple.

    Args:
        policies: robot policy specs (``"orca"``, a run directory, a ``policy.pt``,
            ``"pretrained:NAME"``); all are loaded before the first evaluation, so a bad
            one fails at once.
        human_policies: registered worker policy names
            (:func:`~casn_marl.humans.available_human_policies`).
        n_humans: worker counts.
        episodes: test cases per row (seeds 1000 onwards).
        device: torch device of the worlds.
        progress: called with each finished row, or None.

    Returns:
        One dict per row: ``policy``, ``human_policy``, ``n_humans``, ``seconds`` and the
        :data:`~casn_marl.metrics.SUMMARY_KEYS`.
    """
    from .evaluation import evaluate_policy
    from .humans import available_human_policies
    from .robot_policies import resolve_policy

    if not policies:
        raise ValueError("--policy: give at least one robot policy")
    if not human_policies:
        raise ValueError("--human-policy: give at least one worker policy")
    known = available_human_policies()
    unknown = [h for h in human_policies if h not in known]
    if unknown:
        raise ValueError(f"--human-policy: unknown {unknown}; registered: {sorted(known)}")
    if episodes < 1:
        raise ValueError(f"--episodes: expected 1 or more test cases, got {episodes}")
    if not n_humans or min(n_humans) < 1:
        raise ValueError(f"--n-humans: expected worker counts of 1 or more, got {list(n_humans)}")
    robots = [(spec, resolve_policy(spec)) for spec in policies]
    rows = []
    for spec, robot in robots:
        for n in n_humans:
            for human in human_policies:
                _, summary, seconds = evaluate_policy(robot, n, episodes, human, device)
                row = {"policy": spec, "human_policy": human, "n_humans": n, "seconds": seconds}
                row.update({k: summary[k] for k in SUMMARY_KEYS})
                rows.append(row)
                if progress is not None:
                    progress(row)
    return rows


def ablation_table(rows: Sequence[dict]) -> str:
    """The rows as one Markdown table, labelled ``policy / human policy (N workers)``."""
    lines = []
    for i, row in enumerate(rows):
        name = f"{row['policy']} / {row['human_policy']} ({row['n_humans']} workers)"
        lines.append(format_markdown_row(name, row, header=i == 0))
    return "\n".join(lines)


def plot_ablation(rows: Sequence[dict], path) -> Path:
    """Success rate and large-zone violation frequency per worker policy, one bar per
    robot policy, one column of panels per worker count; written to ``path`` (PNG)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    humans = list(dict.fromkeys(r["human_policy"] for r in rows))
    robots = list(dict.fromkeys(r["policy"] for r in rows))
    counts = list(dict.fromkeys(r["n_humans"] for r in rows))
    metrics = (("success_rate", "success rate"), ("violation_freq_large", "large-zone violations"))
    fig, axes = plt.subplots(
        len(metrics), len(counts), figsize=(4.5 * len(counts), 6), squeeze=False, sharex=True
    )
    x, width = np.arange(len(humans)), 0.8 / len(robots)
    by = {(r["policy"], r["human_policy"], r["n_humans"]): r for r in rows}
    for col, n in enumerate(counts):
        for line, (key, label) in enumerate(metrics):
            ax = axes[line][col]
            for k, robot in enumerate(robots):
                values = [by[(robot, h, n)][key] if (robot, h, n) in by else np.nan for h in humans]
                ax.bar(x + (k - (len(robots) - 1) / 2) * width, values, width, label=robot)
            ax.set_ylabel(label)
            ax.set_title(f"{n} workers" if line == 0 else "")
            ax.set_xticks(x, humans, rotation=30, ha="right")
    axes[0][0].legend(fontsize="small")
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def write_csv(rows: Sequence[dict], path) -> Path:
    """The rows as CSV (one line per row, the dict's keys as header)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    return path
