"""``casn compare``: our Tables 2 and 3 beside the paper's, and the paper's plots."""

from __future__ import annotations

import csv
import json
from pathlib import Path

from .metrics import TABLE_KEYS
from .shipped import DATA_DIR

__all__ = [
    "compare",
    "paper_tables",
    "beside_paper",
    "seed_groups",
    "seed_summary",
    "PAPER_COLUMNS",
]

#: The paper's columns (``casn_marl/data/paper_tables.json``): our summary's, but for the
#: timeout rate and the episode count, which its tables do not give.
PAPER_COLUMNS = tuple(k for k in TABLE_KEYS if k not in ("timeout_rate", "episodes"))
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
    spread = summary.get("seed_range", {})

    def cell(k):
        if k not in spread or summary.get(k) is None:
            return _fmt(summary.get(k))
        low, high = spread[k]
        return f"{summary[k]:.2f} ({low:.2f}–{high:.2f})"

    return f"| {name} | " + " | ".join(cell(k) for k in PAPER_COLUMNS) + " |"


def _run_key(spec: str) -> str | None:
    """What a run directory was trained with, its seed left out (None: not a run
    directory). Runs with the same key are seeds of one row."""
    path = Path(spec) / "config.json"
    if not path.is_file():
        return None
    try:
        cfg = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError):
        return None
    if not isinstance(cfg, dict):
        return None
    cfg.pop("seed", None)
    return json.dumps(cfg, sort_keys=True)


def _run_human_policy(spec: str) -> str | None:
    """The workers' policy a run directory trained and evaluated among (None: unknown)."""
    path = Path(spec) / "config.json"
    if not _regular_file(path):
        return None
    try:
        env = json.loads(path.read_text()).get("env", {})
    except (OSError, UnicodeDecodeError, json.JSONDecodeError, RecursionError, AttributeError):
        return None
    return env.get("human_policy", "orca") if isinstance(env, dict) else None


def _run_in_layout(spec: str, layout) -> bool:
    """Whether a run directory's own evaluation played in ``layout`` (its
    ``env.world.layout``, ``open`` by default; any with ``layout`` None)."""
    if layout is None:
        return True
    from .layouts import same_layout

    path = Path(spec) / "config.json"
    if not _regular_file(path):
        return False
    try:
        world = json.loads(path.read_text()).get("env", {}).get("world", {})
        return same_layout(layout, world.get("layout", "open"))
    except (OSError, ValueError, AttributeError):
        return False  # unknown: evaluate it again


def seed_groups(specs) -> list[list[str]]:
    """``specs`` in groups of one row each, in order of first appearance: the run
    directories whose ``config.json`` differ only in ``seed`` share a group; anything
    else (``orca``, ``policy.pt``, ``pretrained:NAME``, a lone run) is a group of one."""
    groups: dict[str, list[str]] = {}
    for spec in specs:
        key = _run_key(spec)
        groups.setdefault(spec if key is None else key, []).append(spec)
    return list(groups.values())


def seed_summary(summaries: list[dict]) -> dict:
    """The mean of several seeds' summaries, with ``seed_range`` ``{key: (min, max)}`` and
    ``seeds`` (their count); keys missing from a seed (None) are left out of both."""
    out: dict = {"seeds": len(summaries)}
    spread = {}
    for k in summaries[0]:
        values = [s.get(k) for s in summaries]
        if not all(isinstance(v, int | float) and not isinstance(v, bool) for v in values):
            out[k] = summaries[0][k] if len(set(map(repr, values))) == 1 else None
            continue
        out[k] = sum(values) / len(values)
        spread[k] = (min(values), max(values))
    out["seed_range"] = spread
    return out


def _label(spec: str) -> str:
    p = Path(spec)
    if spec.startswith("pretrained:"):
        return spec
    if p.name == "policy.pt":
        return p.parent.name
    return p.name or spec


def compare(
    runs,
    *,
    episodes: int = 500,
    out: Path | None = None,
    include_orca: bool = True,
    human_policy: str = "orca",
    device="cpu",
    layout=None,
) -> str:
    """Evaluate each policy at 5 and 10 workers and tabulate beside the paper.

    A run directory whose ``eval.json`` already holds ``episodes`` test cases at both
    densities, played among the workers' ``human_policy`` (its ``env.human_policy``) and
    in the ``layout`` asked for, is not evaluated again. ``device`` is the torch device of
    the evaluation's worlds. ``layout`` (a layout name or file) plays every policy in that
    site; None plays each in the one it trained in (``open`` for the ORCA robot).

    Run directories trained alike but for their seed (:func:`seed_groups`) make one row:
    the mean over the seeds, each figure followed by the lowest and highest seed's, and
    one training curve, the seeds' mean inside the band of their lowest and highest.

    Returns:
        Markdown: Table 2 (5 workers) and Table 3 (10 workers), ours then the paper's.
        With ``out``, also writes ``compare.md``, ``compare.json`` (per row; a seed
        group's also per seed) and the plots ``reward_curves.png`` (cumulative
        discounted reward against training episodes, the paper's Figure 2) and
        ``violations.png`` (violation frequency by zone).
    """
    from .evaluation import evaluate_policy

    # A run named twice is one run, not two seeds.
    specs = list(dict.fromkeys((["orca"] if include_orca else []) + list(runs)))
    per_spec: dict[str, dict] = {}
    for spec in specs:
        cached = None
        if _run_human_policy(spec) == human_policy and _run_in_layout(spec, layout):
            cached = _cached_eval(Path(spec) / "eval.json", episodes)
        if cached is not None:
            per_spec[spec] = cached
            continue
        per_spec[spec] = {
            n: evaluate_policy(spec, n, episodes, human_policy, device, layout=layout)[1]
            for n in (5, 10)
        }
    groups = seed_groups(specs)
    results: dict[str, dict] = {}
    seeds_of: dict[str, dict] = {}
    for group in groups:
        if len(group) == 1:
            name = "ORCA" if group[0] == "orca" else _label(group[0])
        else:
            algo = json.loads((Path(group[0]) / "config.json").read_text()).get("algo", "")
            name = f"{(algo or _label(group[0])).upper()}, {len(group)} seeds"
        while name in results:  # two runs/<x>/policy.pt, say: one row each
            name += "'"
        if len(group) == 1:
            results[name] = per_spec[group[0]]
            continue
        results[name] = {n: seed_summary([per_spec[g][n] for g in group]) for n in (5, 10)}
        seeds_of[name] = {_label(g): {str(n): per_spec[g][n] for n in (5, 10)} for g in group}
    paper = paper_tables()
    lines = []
    for n, title in (
        (5, "Table 2: low density (5 workers)"),
        (10, "Table 3: high density (10 workers)"),
    ):
        where = "" if layout is None else f", layout {layout}"
        lines += [
            f"### {title}{where}, {episodes} test cases (seeds 1000-{999 + episodes})",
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
        rows = {}
        for name, r in results.items():
            rows[name] = {str(n): s for n, s in r.items()}
            if name in seeds_of:
                rows[name]["per_seed"] = seeds_of[name]
        (out / "compare.json").write_text(json.dumps(rows, indent=2))
        _plots(groups, results, out)
    return text


#: The largest ``eval.json`` and ``episodes.csv`` :func:`compare` reads.
MAX_RUN_FILE_BYTES = 1 << 30


def _regular_file(path: Path) -> bool:
    """Whether ``path`` is a regular file compare may read (not a FIFO, a device or a
    link to one; not over :data:`MAX_RUN_FILE_BYTES`). False where it does not exist.

    Raises:
        ValueError: it exists but is no such file.
    """
    if not path.exists() and not path.is_symlink():
        return False
    if not path.is_file():
        raise ValueError(f"{path}: not a regular file")
    if path.stat().st_size > MAX_RUN_FILE_BYTES:
        raise ValueError(f"{path}: over {MAX_RUN_FILE_BYTES >> 20} MiB")
    return True


def _cached_eval(path: Path, episodes: int) -> dict | None:
    """The summaries ``{5: ..., 10: ...}`` of a run's ``eval.json`` when it holds
    ``episodes`` test cases at both densities, else None.

    Raises:
        ValueError: a malformed file, naming it and the entry.
    """
    if not _regular_file(path):
        return None
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError, RecursionError) as exc:
        raise ValueError(f"{path}: not JSON ({type(exc).__name__})") from None
    if not isinstance(data, dict):
        raise ValueError(f"{path}: expected an object of summaries by worker count")
    if not all(isinstance(data.get(str(n)), dict) for n in (5, 10)):
        return None  # not evaluated at both densities: evaluate again
    out = {}
    for n in (5, 10):
        summary = data[str(n)]
        for key in (*PAPER_COLUMNS, "episodes"):
            value = summary.get(key)
            if value is not None and (
                isinstance(value, bool) or not isinstance(value, int | float)
            ):
                raise ValueError(f"{path}: {n}.{key} = {value!r}; expected a number")
        if summary.get("episodes") != episodes:
            return None
        out[n] = summary
    return out


def _curve(spec) -> list[float] | None:
    """A run's discounted return per training episode, smoothed over 1/50 of the run.

    Raises:
        ValueError: a malformed ``episodes.csv``, naming it and the row.
    """
    path = Path(spec) / "episodes.csv"
    if not _regular_file(path):
        return None
    returns = []
    with open(path, newline="", encoding="utf-8", errors="replace") as fh:
        reader = csv.DictReader(fh)
        if "discounted_return" not in (reader.fieldnames or ()):
            raise ValueError(f"{path}: no discounted_return column")
        try:
            for row in reader:
                returns.append(float(row["discounted_return"]))
        except (TypeError, ValueError, csv.Error):
            raise ValueError(
                f"{path}: row {reader.line_num}: discounted_return is not a number"
            ) from None
    if not returns:
        return None
    window = max(1, len(returns) // 50)
    sums = [0.0]
    for r in returns:
        sums.append(sums[-1] + r)
    return [
        (sums[i + 1] - sums[max(0, i - window + 1)]) / (i + 1 - max(0, i - window + 1))
        for i in range(len(returns))
    ]


def _plots(groups, results, out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4))
    drawn = False
    for group, name in zip(groups, results, strict=True):
        curves = [c for c in map(_curve, group) if c is not None]
        if not curves:
            continue
        # Seeds run different episode counts (a frame budget): the common stretch.
        length = min(map(len, curves))
        x = range(length)
        if len(curves) == 1:
            ax.plot(x, curves[0][:length], label=name)
        else:
            at = list(zip(*(c[:length] for c in curves)))
            mean = [sum(v) / len(v) for v in at]
            (line,) = ax.plot(x, mean, label=f"{name} (mean, min-max band)")
            ax.fill_between(
                x,
                [min(v) for v in at],
                [max(v) for v in at],
                color=line.get_color(),
                alpha=0.25,
                linewidth=0,
            )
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
