"""``casn``: train, evaluate, compare, ablate and render (``casn --help``)."""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

from .cli_options import (
    cases_option,
    check_device,
    check_layout,
    device_option,
    human_policy_option,
    layout_option,
    policy_args,
    renamed_option,
    subcommand,
)

__all__ = ["main"]


def _use_threads(args) -> None:
    """``--threads``: torch's CPU threads for this command."""
    import torch

    if args.threads < 1:
        raise ValueError(f"--threads: expected a positive count, got {args.threads}")
    # Small networks: one thread is as fast per core, and far faster when the machine's
    # cores are shared (docs/performance.md).
    torch.set_num_threads(args.threads)


def _threads_option(parser) -> None:
    parser.add_argument("--threads", type=int, default=1, help="torch CPU threads (default 1)")


def cmd_train(args) -> int:
    from .training import train
    from .training.base import ALGORITHMS, DEFAULT_ALGO
    from .training.loading import load_config, parse_overrides

    _use_threads(args)
    if args.eval_episodes is not None:  # checked now, not once the run has trained
        from .checks import Int
        from .training.base import MAX_EVAL_EPISODES

        Int(low=0, high=MAX_EVAL_EPISODES)("--eval-episodes", args.eval_episodes)
    # --eval-episodes 0 skips the evaluation, so its worker counts need not fit.
    evaluate = None if args.eval_episodes is None else args.eval_episodes > 0
    if args.resume:
        _check_resume_flags(args)
        out = Path(args.resume)
        _check_resume_layout(args.layout, out)
        result = train(
            None,
            out,
            resume=True,
            progress=not args.quiet,
            episodes=args.episodes,
            frames=args.frames,
            evaluate=evaluate,
            ray_address=args.ray_address,  # never the checkpoint's
        )
    else:
        config = Path(args.config) if args.config else _default_config(args.algo or DEFAULT_ALGO)
        overrides = {
            "episodes": args.episodes,
            "frames": args.frames,
            "seed": args.seed,
            "logger": args.logger,
            "checkpoint_every": args.checkpoint_every,
            "env.curriculum": args.curriculum,
            "env.max_humans": args.max_humans,
            "env.human_policy": args.human_policy,
            "env.world.layout": args.layout,
            "collector.num_envs": args.num_envs,
            "collector.device": args.device,
            "collector.backend": args.collector,
            "collector.workers": args.collector_workers,
            "collector.ray_address": args.ray_address,
            "imitation.episodes": args.imitation_episodes,
        }
        if args.curriculum == "none":  # --n-humans applies without a curriculum only
            overrides["env.n_humans"] = 5 if args.n_humans is None else args.n_humans
        elif args.n_humans is not None:
            print(
                "casn: warning: --n-humans is read only with --curriculum none; ignored "
                "(the curriculum, or the trainer file's env.n_humans, sets the crowd)",
                file=sys.stderr,
            )
        overrides = {k: v for k, v in overrides.items() if v is not None}
        overrides.update(parse_overrides(args.set or []))
        if args.algo:  # the paper's name of a (learner, reward) pair, kept for the tables
            learner, reward = ALGORITHMS[args.algo]
            overrides.update(learner=learner, reward=reward, algo=args.algo)
        cfg = load_config(config, overrides)
        out = Path(args.out or f"runs/{cfg.algo}")
        result = train(cfg, out, progress=not args.quiet, evaluate=evaluate)
    cfg = result.cfg
    print(
        f"trained {out} in {result.wall_s:.0f} s ({result.episodes} episodes, {result.frames} frames)"
    )
    episodes = cfg.eval.episodes if args.eval_episodes is None else args.eval_episodes
    if episodes:
        from .compare import beside_paper
        from .evaluation import evaluate_policy

        results, rows = {"wall_s": result.wall_s}, {}
        for n in cfg.eval.n_humans:
            _, summary, secs = evaluate_policy(str(out), n, episodes, cfg.env.human_policy)
            results[str(n)] = dict(summary, eval_s=secs)
            rows[n] = summary
            print(
                f"evaluated {episodes} test cases at {n} workers in {secs:.0f} s", file=sys.stderr
            )
        (out / "eval.json").write_text(json.dumps(results, indent=2))
        print(beside_paper(out.name, cfg.algo, rows))
    return 0


#: ``casn train`` options a resumed run cannot take: its configuration is the
#: checkpoint's (only the budget, ``--episodes`` and ``--frames``, may grow).
_NOT_ON_RESUME = (
    ("--collector", "collector", "its collector"),
    ("--collector-workers", "collector_workers", "its collector"),
    ("--algo", "algo", "its learner"),
    ("--config", "config", "its configuration"),
    ("--set", "set", "its configuration"),
    ("--seed", "seed", "its seeds"),
    ("--num-envs", "num_envs", "its envs"),
    ("--device", "device", "its device"),
    ("--human-policy", "human_policy", "its workers"),
    ("--curriculum", "curriculum", "its curriculum"),
    ("--n-humans", "n_humans", "its crowds"),
    ("--max-humans", "max_humans", "its crowds"),
    ("--imitation-episodes", "imitation_episodes", "its warm start"),
    ("--checkpoint-every", "checkpoint_every", "its checkpoints"),
    ("--logger", "logger", "its logger"),
    ("--out", "out", "its directory (--resume's)"),
)


def _check_resume_flags(args) -> None:
    """Refuse, in one line, an option ``--resume`` would otherwise ignore."""
    for flag, name, kept in _NOT_ON_RESUME:
        if getattr(args, name, None) is not None:
            raise ValueError(
                f"{flag}: a resumed run keeps {kept} from its checkpoint; leave {flag} out "
                "(--episodes and --frames may raise its budget)"
            )


def _check_resume_layout(layout: str | None, out: Path) -> None:
    """``--layout`` on ``--resume``: only the run's own layout (``env.world.layout`` of
    its ``config.json``, ``open`` by default) is accepted."""
    if layout is None:
        return
    from .layouts import same_layout

    try:
        env = json.loads((out / "config.json").read_text(encoding="utf-8")).get("env", {})
        run_layout = env.get("world", {}).get("layout", "open")
    except (OSError, ValueError, AttributeError):
        raise ValueError(
            f"--layout: cannot read the layout of the run in {out} (its config.json); "
            "leave --layout out"
        ) from None
    if not same_layout(layout, run_layout):
        raise ValueError(
            f"--layout: a resumed run keeps its layout {run_layout!r} from its checkpoint, "
            f"not {layout!r}; leave --layout out"
        )


def _default_config(algo: str) -> Path:
    """``trainers/<learner>.toml`` of an ``--algo`` name."""
    from .shipped import shipped_file
    from .training.base import ALGORITHMS

    path = shipped_file(f"trainers/{ALGORITHMS[algo][0]}.toml")
    if not path.is_file():
        raise ValueError(f"--config: trainers/{ALGORITHMS[algo][0]}.toml not found; pass --config")
    return path


def cmd_evaluate(args) -> int:
    _use_threads(args)
    from .evaluation import evaluate_policy
    from .metrics import SUMMARY_KEYS, collision_line, format_markdown_row

    if args.cases < 1:
        raise ValueError(f"--cases: expected 1 or more test cases, got {args.cases}")
    if args.n_humans < 1:
        raise ValueError(f"--n-humans: expected 1 or more workers, got {args.n_humans}")
    if not -(2**63) <= args.first_seed <= 2**63 - args.cases:
        raise ValueError(
            f"--first-seed: {args.first_seed} + {args.cases} test cases leaves the int64 seeds"
        )
    crowds, layout = None, args.layout
    if args.crowds is not None:
        from .evaluation import load_crowd_file
        from .layouts import same_layout

        crowds, file_layout = load_crowd_file(args.crowds)
        if layout is not None and not same_layout(layout, file_layout):
            raise ValueError(
                f"--layout: {layout!r}, but the crowds of {args.crowds} are for layout "
                f"{file_layout!r} (the file's 'layout'); leave --layout out or give that one"
            )
        layout = file_layout
    elif args.per_episode:
        raise ValueError("--per-episode: needs --crowds FILE.json")
    out: list = []
    spec = args.policy
    if args.play is not None:
        from .robot_policies import resolve_policy

        spec = resolve_policy(args.policy, args.play)
    policy, summary, secs = evaluate_policy(
        spec, args.n_humans, args.cases, args.human_policy, args.device,
        args.first_seed, crowds=crowds, result=out, layout=layout,
    )  # fmt: skip
    episodes = args.cases if crowds is None else len(crowds)
    where = "given crowds" if crowds is not None else f"{args.n_humans} workers"
    played = layout or policy.trained_world().get("layout", "open")
    if played != "open":
        where += f", layout {played}"
    # With the JSON on stdout, the table row goes to stderr.
    row_to = sys.stderr if args.json == "-" else sys.stdout
    print(format_markdown_row(f"{policy.name} ({where})", summary), file=row_to)
    print(collision_line(summary), file=sys.stderr)
    print(f"{episodes} episodes in {secs:.1f} s", file=sys.stderr)
    if args.per_episode:
        from .evaluation import episode_records

        lines = [json.dumps(r) for r in episode_records(out[0].episodes)]
        Path(args.per_episode).write_text("\n".join(lines) + "\n")
    if args.json:
        text = json.dumps({k: summary[k] for k in SUMMARY_KEYS}, indent=2)
        if args.json == "-":
            print(text)
        else:
            Path(args.json).write_text(text)
    return 0


def cmd_compare(args) -> int:
    _use_threads(args)
    from .compare import compare

    table = compare(
        policy_args(args, many=True),
        episodes=args.cases,
        out=Path(args.out),
        include_orca=not args.no_orca,
        human_policy=args.human_policy,
        device=args.device,
        **_passed(args, "layout"),
    )
    print(table)
    return 0


def cmd_ablate(args) -> int:
    _use_threads(args)
    from .ablation import ablate, ablation_table, plot_ablation, write_csv

    def progress(row):
        print(
            f"{row['policy']} / {row['human_policy']} ({row['n_humans']} workers): "
            f"success {row['success_rate']:.2f} in {row['seconds']:.1f} s",
            file=sys.stderr,
        )

    rows = ablate(args.policy, args.human_policy, args.n_humans, args.cases, args.device, progress)
    table = ablation_table(rows)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "ablation.md").write_text(table + "\n")
    write_csv(rows, out / "ablation.csv")
    plot_ablation(rows, out / "ablation.png")
    print(table)
    print(f"wrote {out / 'ablation.md'}, ablation.csv and ablation.png", file=sys.stderr)
    return 0


def cmd_render(args) -> int:
    _use_threads(args)
    import importlib.util

    from .render import render_episode

    if (
        Path(args.out).suffix.lower() == ".mp4"
        and importlib.util.find_spec("imageio_ffmpeg") is None
    ):
        # Before playing the episode, and as a user error (exit 2), not an internal one.
        raise ValueError(
            "--out: writing .mp4 needs the imageio-ffmpeg package "
            "(pip install imageio-ffmpeg, or the render extra); write a .gif instead"
        )
    path = render_episode(
        policy_args(args, many=False),
        seed=args.first_seed,
        n_humans=args.n_humans,
        out=args.out,
        human_policy=args.human_policy,
        device=args.device,
        **_passed(args, "layout"),
    )
    print(f"wrote {path}")
    return 0


def cmd_train_default(args) -> int:
    """``make train``: a short CASN-TRPO through the 5->10 curriculum, then the table."""
    # Through the train parser, so every other option keeps `casn train`'s default.
    out = args.out or time.strftime("runs/make-train-%Y%m%d-%H%M%S")
    train_args = build_parser().parse_args(
        ["train", "--algo", args.algo, "--curriculum", args.curriculum, "--out", out]
        + ["--frames", str(args.frames), "--imitation-episodes", str(args.imitation_episodes)]
        + ["--eval-episodes", str(args.eval_episodes), "--threads", str(args.threads)]
        + [
            f"--{k.replace('_', '-')}={v}"
            for k, v in _passed(args, "device", "human_policy").items()
        ]
    )
    return cmd_train(train_args)


def _passed(args, *names: str) -> dict:
    """``{name: value}`` of the options among ``names`` that were given."""
    return {n: getattr(args, n) for n in names if getattr(args, n) is not None}


def build_parser() -> argparse.ArgumentParser:
    from .training.base import ALGORITHMS, DEFAULT_ALGO

    p = argparse.ArgumentParser(
        prog="casn",
        description="Train, evaluate, compare, ablate and render CASN robot policies "
        "(casn <command> --help lists its options).",
    )
    sub = p.add_subparsers(dest="command", required=True)

    t = subcommand(
        sub,
        "train",
        help="train a robot policy on CASNEnv",
        description="Train a robot policy on CASNEnv into a new run directory (or continue one "
        "with --resume),\nthen evaluate it at the trainer file's eval.n_humans and print its rows "
        "beside the paper's.\nEvery option left out takes the trainer file's value.",
        examples="  casn train --algo casn-trpo --out runs/casn-trpo\n"
        "  casn train --algo casn-dqn --curriculum none --n-humans 10 --seed 2001\n"
        "  casn train --config trainers/ppo.toml --set optim.lr=1e-4 --device cuda\n"
        "  casn train --config trainers/casn-site.toml --out runs/casn-site\n"
        "  casn train --algo casn-trpo --layout corridor --out runs/casn-trpo-corridor\n"
        "  casn train --resume runs/casn-trpo --frames 2000000",
    )
    t.add_argument(
        "--algo",
        choices=sorted(ALGORITHMS),
        help=f"the paper's name of a (learner, reward) pair (default {DEFAULT_ALGO}, or "
        "--config's)",
    )
    t.add_argument(
        "--config",
        help="trainer TOML (default trainers/<learner>.toml of --algo: value.toml for "
        "casn-dqn, dqn, sarl and casn-sarl, trpo.toml for casn-trpo and trpo, ppo.toml for "
        "casn-ppo and ppo, dqn.toml for casn-dqn-q and dqn-q)",
    )
    t.add_argument(
        "--curriculum",
        help="curriculum TOML (default the trainer file's env.curriculum), or 'none': "
        "a fixed crowd of --n-humans workers",
    )
    t.add_argument(
        "--n-humans",
        type=int,
        help="workers per episode with --curriculum none (default 5); ignored, with a "
        "warning, otherwise",
    )
    t.add_argument("--max-humans", type=int, help="worker slots (the largest stage must fit)")
    layout_option(
        t,
        "sets env.world.layout; default the trainer file's, open; a curriculum stage's "
        "layout replaces it in that stage",
    )
    human_policy_option(t, None, "default the trainer file's env.human_policy, orca")
    t.add_argument(
        "--episodes",
        type=int,
        help="training episodes (default the trainer file's episodes); the budget is "
        "checked after each collected batch, so a run may finish a few more",
    )
    t.add_argument(
        "--frames",
        type=int,
        help="stop after this many collected frames too (default none), checked after each batch",
    )
    t.add_argument("--num-envs", type=int, help="batched envs (default collector.num_envs)")
    t.add_argument(
        "--imitation-episodes",
        type=int,
        help="ORCA demonstrations cloned first (default imitation.episodes)",
    )
    t.add_argument(
        "--checkpoint-every", type=int, help="batches between checkpoints (default the file's)"
    )
    t.add_argument(
        "--seed", type=int, help="run seed (default the trainer file's); not an episode seed"
    )
    device_option(t, None, "default collector.device")
    t.add_argument(
        "--collector",
        choices=["single", "multi", "ray"],
        help="who collects: this process, K processes on this machine (TorchRL's "
        "MultiSyncCollector) or K Ray actors (RayCollector; needs the ray extra: "
        'pip install -e ".[ray]" in a clone) (default collector.backend, single)',
    )
    t.add_argument(
        "--collector-workers",
        type=int,
        metavar="K",
        help="processes or Ray actors, each with --num-envs envs (default collector.workers, 1)",
    )
    t.add_argument(
        "--ray-address",
        metavar="ADDR",
        help="with --collector ray: join this cluster, 'auto' or host:port (default: start "
        "a local Ray of K CPUs); with --resume, the cluster to join again (never the "
        "checkpoint's)",
    )
    t.add_argument(
        "--logger",
        choices=["csv", "tensorboard", "wandb"],
        help="TorchRL logger (default the file's); tensorboard and wandb need their "
        "packages installed",
    )
    t.add_argument("--out", help="run directory (default runs/<algo>)")
    t.add_argument("--resume", help="continue the run in this directory")
    t.add_argument(
        "--eval-episodes",
        type=int,
        help="test cases evaluated afterwards at eval.n_humans (default eval.episodes; 0: none)",
    )
    _threads_option(t)
    t.add_argument(
        "--set",
        action="append",
        metavar="KEY=VALUE",
        help="override any trainer TOML field by its dotted name, e.g. --set optim.lr=1e-4 "
        "(repeatable)",
    )
    t.add_argument("--quiet", action="store_true", help="no progress bar")
    t.set_defaults(fn=cmd_train)

    e = subcommand(
        sub,
        "evaluate",
        help="evaluate on CrowdNav's test seeds 1000-1499",
        description="Play CrowdNav's test cases (seeds from --first-seed), or the crowds of a "
        "JSON file,\nwith one robot policy, and print the paper's row (Tables 2 and 3).",
        examples="  casn evaluate --policy orca --n-humans 5\n"
        "  casn evaluate --policy pretrained:casn-trpo --n-humans 10 --cases 100 --json -\n"
        "  casn evaluate --policy runs/casn-trpo --human-policy social_force --device cuda\n"
        "  casn evaluate --policy orca --crowds crowds.json --per-episode per_episode.jsonl\n"
        "  casn evaluate --policy pretrained:casn-trpo --layout corridor --n-humans 10\n"
        "  casn evaluate --policy pretrained:casn-site --play actor --n-humans 10\n"
        "  casn evaluate --policy orca --layout my_site.toml --cases 100",
    )
    e.add_argument(
        "--policy", default="orca", help="robot policy: orca | RUN_DIR | policy.pt | "
        "pretrained:NAME (default orca)"
    )  # fmt: skip
    e.add_argument(
        "--play",
        choices=("actor", "lookahead"),
        help="how a TRPO or PPO policy acts: its actor's mode, or a lookahead on its critic "
        "with the actor as a prior (default: its run's eval.play)",
    )
    e.add_argument("--n-humans", type=int, default=5, help="workers (default 5)")
    layout_option(
        e,
        "default the one the policy trained in, open; with --crowds, the file's, which "
        "--layout must then name",
    )
    cases_option(e)
    e.add_argument(
        "--first-seed", type=int, default=1000, help="the first test case's seed (default 1000)"
    )
    human_policy_option(e)
    device_option(e)
    e.add_argument(
        "--json",
        nargs="?",
        const="-",
        help="write the summary as JSON to this file (no file: to stdout)",
    )
    e.add_argument(
        "--crowds",
        metavar="FILE.json",
        help="play the crowds of this JSON file (one episode each, seeds from --first-seed) "
        'instead of sampled test cases: a list, or {"layout": NAME|FILE, "crowds": [...]}',
    )
    e.add_argument(
        "--per-episode",
        metavar="OUT.jsonl",
        help="with --crowds: one JSON line per crowd, in order (outcome, nav_time, steps, "
        "violation counts per zone)",
    )
    _threads_option(e)
    e.set_defaults(fn=cmd_evaluate)

    c = subcommand(
        sub,
        "compare",
        help="Tables 2 and 3 beside the paper's, with plots",
        description="Evaluate robot policies at 5 and 10 workers (the ORCA robot too, unless "
        "--no-orca) and\nwrite Tables 2 and 3 beside the paper's, with the training curves and "
        "violations plots.\nRuns trained alike but for their seed make one row.",
        examples="  casn compare --policy pretrained:casn-trpo pretrained:casn-dqn\n"
        "  casn compare --policy runs/casn-trpo-s* --cases 100 --out runs/compare-seeds\n"
        "  casn compare --policy runs/trpo-social-force --human-policy social_force\n"
        "  casn compare --policy pretrained:casn-trpo runs/casn-site --layout site",
    )
    c.add_argument(
        "--policy",
        nargs="+",
        help="robot policies: run directories, policy.pt files or pretrained:NAME "
        "(default none: the ORCA row alone)",
    )
    c.add_argument(
        "old_policy",
        nargs="*",
        default=[],
        metavar="runs",
        help="deprecated: the robot policies as positionals; use --policy",
    )
    cases_option(c)
    human_policy_option(c)
    device_option(c)
    c.add_argument("--out", default="runs/compare", help="output folder (default runs/compare)")
    c.add_argument("--no-orca", action="store_true", help="leave out the ORCA baseline row")
    layout_option(c, "every policy in the same one; default each policy's own, open")
    _threads_option(c)
    c.set_defaults(fn=cmd_compare)

    a = subcommand(
        sub,
        "ablate",
        help="robot policies against each worker policy, on the same test cases",
        description="Evaluate every (robot policy, worker policy, worker count) triple on the "
        "same test cases,\nand write the table, a CSV and a plot.",
        examples="  casn ablate --policy orca pretrained:casn-trpo --n-humans 10\n"
        "  casn ablate --policy pretrained:casn-dqn --human-policy orca static --cases 100",
    )
    a.add_argument(
        "--policy",
        nargs="+",
        default=["orca"],
        help="robot policies: orca | RUN_DIR | policy.pt | pretrained:NAME (default orca)",
    )
    a.add_argument(
        "--human-policy",
        nargs="+",
        default=["orca", "social_force", "constant_velocity", "linear", "static"],
        help="worker policies (default orca social_force constant_velocity linear static)",
    )
    a.add_argument(
        "--n-humans", type=int, nargs="+", default=[10], help="worker counts (default 10)"
    )
    cases_option(a, "test cases per row (default 500)")
    device_option(a)
    a.add_argument(
        "--out",
        default="runs/ablation",
        help="folder for ablation.md, .csv and .png (default runs/ablation)",
    )
    _threads_option(a)
    a.set_defaults(fn=cmd_ablate)

    r = subcommand(
        sub,
        "render",
        help="render one test episode to MP4 or GIF",
        description="Play one test case with a robot policy and draw it, each worker's zone "
        "included,\nto a GIF (or an MP4, with imageio-ffmpeg).",
        examples="  casn render --policy pretrained:casn-trpo --n-humans 10 --out casn.gif\n"
        "  casn render --policy orca --first-seed 1007 --human-policy social_force\n"
        "  casn render --policy orca --layout site --n-humans 10 --out site.gif",
    )
    r.add_argument(
        "--policy", help="robot policy: orca | RUN_DIR | policy.pt | pretrained:NAME "
        "(default orca)"
    )  # fmt: skip
    r.add_argument(
        "old_policy",
        nargs="?",
        metavar="policy",
        help="deprecated: the robot policy as a positional; use --policy",
    )
    renamed_option(
        r, "--first-seed", "--seed", type=int, default=1000, help="the episode's seed (default "
        "1000, the first test case)"
    )  # fmt: skip
    r.add_argument("--n-humans", type=int, default=5, help="workers (default 5)")
    layout_option(r, "default the one the policy trained in, open")
    human_policy_option(r)
    device_option(r)
    r.add_argument("--out", default="episode.gif", help="a .gif or .mp4 path (default episode.gif)")
    _threads_option(r)
    r.set_defaults(fn=cmd_render)

    d = subcommand(
        sub,
        "train-default",
        help="what make train runs: a short CASN-TRPO, then its evaluation",
        description="What make train runs: casn train --algo casn-trpo for 480,000 frames "
        "through the 5-to-10\nworker curriculum, then a 200-case evaluation at 5 and 10 workers "
        "beside the paper's rows.",
        examples="  casn train-default\n"
        "  casn train-default --frames 100000 --eval-episodes 50 --out runs/quick",
    )
    # CASN-TRPO: its warm start is a good robot within minutes, and its evaluation takes
    # seconds (the value learner's lookahead needs minutes for 200 cases at 10 workers).
    d.add_argument(
        "--algo", default=DEFAULT_ALGO, choices=sorted(ALGORITHMS), help="(default %(default)s)"
    )
    d.add_argument(
        "--frames", type=int, default=480_000, help="training frames (default %(default)s)"
    )
    d.add_argument(
        "--imitation-episodes",
        type=int,
        default=1000,
        help="ORCA demonstrations cloned first (default %(default)s)",
    )
    d.add_argument(
        "--curriculum",
        default="curricula/density_5_to_10_quick.toml",
        help="curriculum TOML (default %(default)s)",
    )
    d.add_argument(
        "--eval-episodes",
        type=int,
        default=200,
        help="test cases at 5 and 10 workers afterwards (default %(default)s)",
    )
    d.add_argument(
        "--threads",
        type=int,
        # Both cores of a 2-core box: the updates gain from a second thread, the env step
        # (small ops) does not lose (docs/performance.md).
        default=min(2, os.cpu_count() or 1),
        help="torch CPU threads (default: 2, or 1 on a 1-core machine)",
    )
    human_policy_option(d, None, "default the trainer file's, orca")
    device_option(d, None, "default the trainer file's collector.device, cpu")
    d.add_argument("--out", help="run directory (default runs/make-train-<date-time>)")
    d.set_defaults(fn=cmd_train_default)
    return p


def main(argv=None) -> int:
    """Run ``casn``; user errors exit 2 with one line naming the option or file, never a
    traceback (``CASN_DEBUG=1`` shows one for anything unexpected)."""
    args = build_parser().parse_args(argv)
    try:
        check_device(getattr(args, "device", None))
        check_layout(getattr(args, "layout", None))
        return args.fn(args)
    except (ValueError, OSError) as exc:
        print(f"casn: error: {_one_line(exc)}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("casn: interrupted", file=sys.stderr)
        return 130
    except Exception as exc:
        if os.environ.get("CASN_DEBUG"):
            raise
        print(
            f"casn: internal error: {type(exc).__name__}: {_one_line(exc)} "
            "(CASN_DEBUG=1 shows the traceback)",
            file=sys.stderr,
        )
        return 1


def _one_line(exc: BaseException) -> str:
    return " ".join(str(exc).split()) or type(exc).__name__


if __name__ == "__main__":
    sys.exit(main())
