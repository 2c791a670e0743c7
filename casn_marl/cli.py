"""``casn``: train, evaluate, compare and render (``casn --help``)."""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

__all__ = ["main"]

PAPER_TABLES = Path(__file__).resolve().parent / "data" / "paper_tables.json"


def _evaluate_policy(spec, n_humans, episodes, human_policy="orca", device="cpu", first_seed=1000):
    from .evaluation import evaluate
    from .policies import resolve_policy

    policy = resolve_policy(spec) if isinstance(spec, str) else spec
    t0 = time.time()
    res = evaluate(
        policy,
        n_humans=n_humans,
        episodes=episodes,
        first_seed=first_seed,
        human_policy=human_policy,
        device=device,
        **policy.world_config(),
    )
    return policy, res.summary, time.time() - t0


def cmd_train(args) -> int:
    import torch

    from .metrics import format_markdown_row

    # Small networks on small batches: one thread is as fast, and far faster when the
    # machine's cores are shared (measured: a TRPO update 0.13 s vs 14 s on 2 busy cores).
    torch.set_num_threads(args.threads)
    from .training.config import RunConfig
    from .training.run import train

    overrides = dict(
        algo=args.algo,
        curriculum=args.curriculum,
        episodes=args.episodes,
        frames=args.frames,
        logger=args.logger,
        num_envs=args.num_envs,
        imitation_episodes=args.imitation_episodes,
        device=args.device,
        seed=args.seed,
        checkpoint_every=args.checkpoint_every,
        max_humans=args.max_humans,
    )
    if args.curriculum == "none":  # kept as a string: None means "not given" here
        overrides["n_humans"] = args.n_humans
    overrides.update(_parse_sets(args.set or []))
    out = Path(args.resume or args.out or f"runs/{args.algo}")
    if args.resume:
        run = None
    else:
        config = args.config or _default_config(args.algo)
        run = RunConfig.from_file(config, **{k: v for k, v in overrides.items() if v is not None})
    t0 = time.time()
    parts = train(
        run,
        out,
        resume=bool(args.resume),
        progress=not args.quiet,
        episodes=args.episodes,
        frames=args.frames,
    )
    wall = time.time() - t0
    print(f"trained {out} in {wall:.0f} s ({parts['episode_log'].episodes} episodes)")
    if args.eval_episodes:
        results = {"wall_s": wall}
        for n in (5, 10):
            _, summary, secs = _evaluate_policy(str(out), n, args.eval_episodes)
            results[str(n)] = summary
            print(format_markdown_row(f"{out.name} ({n} workers)", summary, header=n == 5))
        (out / "eval.json").write_text(json.dumps(results, indent=2))
    return 0


def _parse_sets(items: list[str]) -> dict:
    """``--set key=value`` pairs, each value read as TOML (``0.05``, ``true``, ``"orca"``)."""
    import tomllib

    out = {}
    for item in items:
        key, sep, raw = item.partition("=")
        if not sep or not key.strip():
            raise SystemExit(f"--set: expected KEY=VALUE, got {item!r}")
        try:
            out[key.strip()] = tomllib.loads(f"v = {raw}")["v"]
        except tomllib.TOMLDecodeError:
            out[key.strip()] = raw  # a bare string
    return out


def _default_config(algo: str) -> Path | None:
    from .training.common import resolve_path
    from .training.config import TRAINER_CONFIGS

    path = resolve_path(f"trainers/{TRAINER_CONFIGS[algo]}.toml")
    return path if path is not None and path.exists() else None


def cmd_evaluate(args) -> int:
    from .metrics import SUMMARY_KEYS, format_markdown_row

    policy, summary, secs = _evaluate_policy(
        args.policy, args.n_humans, args.episodes, args.human_policy, args.device, args.first_seed
    )
    print(format_markdown_row(f"{policy.name} ({args.n_humans} workers)", summary))
    print(f"{args.episodes} episodes in {secs:.1f} s", file=sys.stderr)
    if args.json:
        Path(args.json).write_text(json.dumps({k: summary[k] for k in SUMMARY_KEYS}, indent=2))
    return 0


def cmd_compare(args) -> int:
    from .compare import compare

    print(
        compare(
            args.runs, episodes=args.episodes, out=Path(args.out), include_orca=not args.no_orca
        )
    )
    return 0


def cmd_render(args) -> int:
    from .render import render_episode

    path = render_episode(args.policy, seed=args.seed, n_humans=args.n_humans, out=args.out)
    print(f"wrote {path}")
    return 0


def cmd_train_default(args) -> int:
    """``make train``: a short CASN-DQN through the 5->10 curriculum, then the table."""
    ns = argparse.Namespace(
        algo="casn-dqn",
        curriculum=args.curriculum,
        episodes=args.episodes,
        frames=None,
        logger="csv",
        num_envs=None,
        imitation_episodes=args.imitation_episodes,
        device="cpu",
        seed=None,
        checkpoint_every=None,
        config=_default_config("casn-dqn"),
        out=args.out,
        resume=None,
        quiet=False,
        eval_episodes=args.eval_episodes,
        n_humans=None,
        threads=1,
        max_humans=None,
        set=None,
    )
    return cmd_train(ns)


def build_parser() -> argparse.ArgumentParser:
    from .training.config import ALGORITHMS

    p = argparse.ArgumentParser(prog="casn", description=__doc__)
    sub = p.add_subparsers(dest="command", required=True)

    t = sub.add_parser("train", help="train a robot policy on CASNEnv")
    t.add_argument("--algo", choices=sorted(ALGORITHMS), default="casn-dqn")
    t.add_argument("--config", help="trainer TOML (default trainers/<learner>.toml)")
    t.add_argument("--curriculum", help="curriculum TOML, or 'none' with --n-humans")
    t.add_argument("--n-humans", type=int, default=5)
    t.add_argument("--max-humans", type=int, help="worker slots (the largest stage must fit)")
    t.add_argument("--episodes", type=int)
    t.add_argument("--frames", type=int)
    t.add_argument("--num-envs", type=int)
    t.add_argument("--imitation-episodes", type=int)
    t.add_argument("--checkpoint-every", type=int)
    t.add_argument("--seed", type=int)
    t.add_argument("--device")
    t.add_argument("--logger", choices=["csv", "tensorboard", "wandb"])
    t.add_argument("--out", help="run directory (default runs/<algo>)")
    t.add_argument("--resume", help="continue the run in this directory")
    t.add_argument(
        "--eval-episodes",
        type=int,
        default=500,
        help="test cases evaluated at 5 and 10 workers afterwards (0: none)",
    )
    t.add_argument("--threads", type=int, default=1, help="torch CPU threads (default 1)")
    t.add_argument(
        "--set",
        action="append",
        metavar="KEY=VALUE",
        help="override any trainer TOML field, e.g. --set eps_decay_episodes=1500 (repeatable)",
    )
    t.add_argument("--quiet", action="store_true")
    t.set_defaults(fn=cmd_train)

    e = sub.add_parser("evaluate", help="evaluate on CrowdNav's test seeds 1000-1499")
    e.add_argument("--policy", default="orca", help="orca | RUN_DIR | policy.pt | pretrained:NAME")
    e.add_argument("--n-humans", type=int, default=5)
    e.add_argument("--episodes", type=int, default=500)
    e.add_argument("--first-seed", type=int, default=1000)
    e.add_argument("--human-policy", default="orca")
    e.add_argument("--device", default="cpu")
    e.add_argument("--json", help="write the summary here")
    e.set_defaults(fn=cmd_evaluate)

    c = sub.add_parser("compare", help="Tables 2 and 3 beside the paper's, with plots")
    c.add_argument("runs", nargs="*", help="run directories, policy.pt files or pretrained:NAME")
    c.add_argument("--episodes", type=int, default=500)
    c.add_argument("--out", default="runs/compare")
    c.add_argument("--no-orca", action="store_true", help="leave out the ORCA baseline row")
    c.set_defaults(fn=cmd_compare)

    r = sub.add_parser("render", help="render one test episode to MP4 or GIF")
    r.add_argument("policy", help="orca | RUN_DIR | policy.pt | pretrained:NAME")
    r.add_argument("--seed", type=int, default=1000)
    r.add_argument("--n-humans", type=int, default=5)
    r.add_argument("--out", default="episode.gif")
    r.set_defaults(fn=cmd_render)

    d = sub.add_parser("train-default", help="what `make train` runs")
    # Measured: the ORCA warm start is what a short run learns most from (1,000
    # demonstrations: 0.94 success at 5 workers for SARL); the RL episodes cost ~2-3 s each.
    d.add_argument("--episodes", type=int, default=100)
    d.add_argument("--imitation-episodes", type=int, default=1000)
    d.add_argument("--curriculum", default="curricula/density_5_to_10_quick.toml")
    d.add_argument("--eval-episodes", type=int, default=200)
    d.add_argument("--out", default="runs/casn-dqn-default")
    d.set_defaults(fn=cmd_train_default)
    return p


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.fn(args)
    except (ValueError, FileNotFoundError) as exc:
        print(f"casn: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
