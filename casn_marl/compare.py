"""``casn compare``: our Tables 2 and 3 beside the paper's, and the paper's plots."""

from __future__ import annotations

import csv
import json
from pathlib import Path

from .metrics import SUMMARY_KEYS
from .shipped import DATA_DIR

__all__ = ["compare", "paper_tables", "beside_paper", "PAPER_COLUMNS"]

#: The paper's columns (``casn_marl/data/paper_tables.json``): our summary's, but for the
#: timeout rate and the episode count, which its tables do not give.
PAPER_COLUMNS = tuple(k for k in SUMMARY_KEYS if k not in ("timeout_rate", "episodes"))
_TABLES = {5: "table2_low_density_5_humans", 10: "table3_high_density_10_humans"}


def paper_tables() -> dict:
    """The paper's published figures: ``{5: {model: {column: value}}, 10: {...}}``."""
    data = json.loads((DATA_DIR / "paper_tables.json").read_text())
    cols = data["columns"]
    return {
        n: {m: dict(zip(cols, row)) for m, row in data[key].items()} for n, key in _TABLES.items()
    }


def beside_paper(name: str, algo: str, results: dict) -> str:
    """A Markdown table of one model's rows ``{n_humans: summary}`` beside the paper's
    row of the same algorithm (``algo``, e.g. ``casn-trpo``) where the paper has one."""
    paper = paper_tables()
    lines = [_header()]
    for n, summary in results.items():
        lines.append(_row(f"**{name}** ({n} workers)", summary))
        published = paper.get(int(n), {}).get(algo.upper())
        if published is not None:
            lines.append(_row(f"{algo.upper()} (paper, {n} workers)", published))
    return "\n".join(lines)


def _header() -> str:
    return "| model | " + " | ".join(PAPER_COLUMNS) + " |\n|---" + "|---" * len(PAPER_COLUMNS) + "|"


def _fmt(v) -> str:
    return "—" if v is None else f"{v:.2f}"


def _row(name, summary) -> str:
    return f"| {name} | " + " | ".join(_fmt(summary.get(k)) for k in PAPER_COLUMNS) + " |"


def _label(spec: str) -> str:
    p = Path(spec)
    if spec.startswith("pretrained:"):
        return spec
    if p.name == "policy.pt":
        return p.parent.name
    return p.name or spec


def compare(
    runs, *, episodes: int = 500, out: Path | None = None, include_orca: bool = True
) -> str:
    """Evaluate each policy at 5 and 10 workers and tabulate beside the paper.

    A run directory whose ``eval.json`` already holds ``episodes`` test cases at both
    densities is not evaluated again.

    Returns:
        Markdown: Table 2 (5 workers) and Table 3 (10 workers), ours then the paper's.
        With ``out``, also writes ``compare.md``, ``compare.json`` and the plots
        ``reward_curves.png`` (cumulative discounted reward against training episodes,
        the paper's Figure 2) and ``violations.png`` (violation frequency by zone).
    """
    from .evaluation import evaluate_policy

    specs = (["orca"] if include_orca else []) + list(runs)
    results: dict[str, dict] = {}
    for spec in specs:
        cached = Path(spec) / "eval.json"
        if cached.exists():
            data = json.loads(cached.read_text())
            if all(str(n) in data and data[str(n)]["episodes"] == episodes for n in (5, 10)):
                results[_label(spec)] = {n: data[str(n)] for n in (5, 10)}
                continue
        results["ORCA" if spec == "orca" else _label(spec)] = {
            n: evaluate_policy(spec, n, episodes)[1] for n in (5, 10)
        }
    paper = paper_tables()
    lines = []
    for n, title in (
        (5, "Table 2: low density (5 workers)"),
        (10, "Table 3: high density (10 workers)"),
    ):
        lines += [
            f"### {title}, {episodes} test cases (seeds 1000-{999 + episodes})",
            "",
            _header(),
        ]
        lines += [_row(f"**{name}** (ours)", r[n]) for name, r in results.items()]
        lines += [_row(f"{name} (paper)", row) for name, row in paper[n].items()]
        lines.append("")
    text = "\n".join(lines)
    if out is not None:
        out = Path(out)
        out.mkdir(parents=True, exist_ok=True)
        (out / "compare.md").write_text(text)
        (out / "compare.json").write_text(
            json.dumps(
                {name: {str(n): s for n, s in r.items()} for name, r in results.items()}, indent=2
            )
        )
        _plots(specs, results, out)
    return text


def _plots(specs, results, out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4))
    drawn = False
    for spec in specs:
        path = Path(spec) / "episodes.csv"
        if not path.exists():
            continue
        with open(path) as fh:
            rows = list(csv.DictReader(fh))
        if not rows:
            continue
        returns = [float(r["discounted_return"]) for r in rows]
        window = max(1, len(returns) // 50)
        smooth = [
            sum(returns[max(0, i - window + 1) : i + 1])
            / len(returns[max(0, i - window + 1) : i + 1])
            for i in range(len(returns))
        ]
        ax.plot(range(len(smooth)), smooth, label=_label(spec))
        drawn = True
    ax.set_xlabel("training episode")
    ax.set_ylabel("cumulative discounted reward")
    ax.set_title("Training curves (paper's Figure 2)")
    if drawn:
        ax.legend()
    fig.tight_layout()
    fig.savefig(out / "reward_curves.png", dpi=100)
    plt.close(fig)

    fig, axes = plt.subplots(1, 2, figsize=(9, 3.5), sharey=True)
    zones = ("small", "medium", "large")
    for ax, n in zip(axes, (5, 10)):
        width = 0.8 / max(1, len(results))
        for i, (name, r) in enumerate(results.items()):
            vals = [r[n].get(f"violation_freq_{z}") or 0.0 for z in zones]
            ax.bar([j + i * width for j in range(3)], vals, width, label=name)
        ax.set_xticks([j + 0.4 - width / 2 for j in range(3)], zones)
        ax.set_title(f"{n} workers")
        ax.set_xlabel("work zone")
    axes[0].set_ylabel("violation frequency")
    axes[0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out / "violations.png", dpi=100)
    plt.close(fig)
