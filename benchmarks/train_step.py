"""End-to-end training frames/s of every learner beside a random-policy rollout, one run.

    python benchmarks/train_step.py [--num-envs 1024] [--batches 3] [--threads 1] [--compile-lookahead]

Each learner runs its real loop (its module's ``train``, e.g. ``casn_marl.training.ppo``:
collection, targets, updates, logging, checkpoints) at 10 ORCA workers without a
curriculum or a warm start; its rate is measured over the batches after the first (which pays start-up). The
reference is ``CASNEnv(num_envs).rollout`` under a uniformly random robot at the same B,
in the same process, so the ratio holds on a noisy, shared machine where absolute
figures do not. Two more rows say what bounds the learners: one pass of a SARL network
over a batch (each forward, backward or line-search pass of an update costs about that
per frame), and the value learner's lookahead alone (81 candidate next states built and
scored per frame it collects), the most that learner could reach. ``--compile-lookahead``
adds both value-learner rows again with the ``torch.compile``'d scoring
(``loss.compile_lookahead``), its compile untimed.
"""

from __future__ import annotations

import argparse
import csv
import platform
import tempfile
import time
from pathlib import Path

import torch

from casn_marl.actions import N_ACTIONS
from casn_marl.algorithms.sarl import CompiledValue, sarl_lookahead
from casn_marl.models import make_value_module
from casn_marl.torchrl import CASNEnv
from casn_marl.training import train
from casn_marl.training.config import ALGORITHMS, load_config

#: The learners timed, each with its trainer file's settings (``trainers/<learner>.toml``).
ALGOS = ("casn-ppo", "casn-trpo", "casn-dqn", "casn-dqn-q")
ROOT = Path(__file__).resolve().parents[1]
#: Wall time, or with ``--clock cpu`` this process's CPU time (for a shared machine; the
#: rows run on ``--threads`` torch threads, so read CPU-time rates with one).
CLOCK = time.perf_counter


def rollout_rate(env: CASNEnv, steps: int) -> float:
    """Random-policy env-steps/s of ``env`` (after one warm-up)."""
    env.rollout(2, break_when_any_done=False)
    t = CLOCK()
    env.rollout(steps, break_when_any_done=False)
    return env.batch_size[0] * steps / (CLOCK() - t)


def network_rate(env: CASNEnv, repeats: int = 3) -> float:
    """Frames/s of one SARL value-network forward pass at 10 workers, in one call over
    ``8 * B`` frames (a TRPO batch): what every pass of a learner over its batch costs."""
    batch = env.reset().expand(8, env.batch_size[0]).reshape(-1).clone()
    value = make_value_module()
    with torch.no_grad():
        value(batch)
        t = CLOCK()
        for _ in range(repeats):
            value(batch)
    return repeats * batch.shape[0] / (CLOCK() - t)


def lookahead_rate(env: CASNEnv, repeats: int = 2, compile: bool = False) -> float:
    """Frames/s of the value learner's action choice alone: SARL's lookahead on the
    env's world, 81 candidate next states built and scored per frame."""
    env.reset()
    value = make_value_module()
    if compile:
        value = CompiledValue(value)
    sarl_lookahead(env.world, value)
    t = CLOCK()
    for _ in range(repeats):
        sarl_lookahead(env.world, value)
    return repeats * env.batch_size[0] / (CLOCK() - t)


def training_rate(
    algo: str, num_envs: int, batches: int, out: Path, compile: bool = False
) -> float:
    """Frames/s of ``algo``'s loop, over its batches after the first (which compiles,
    with ``compile``: the value learner's ``loss.compile_lookahead``)."""
    learner = ALGORITHMS[algo][0]
    overrides = {
        "learner": learner,
        "algo": algo,
        "episodes": 10**9,
        "checkpoint_every": 10,  # as the trainer files: the timed batches end in one save
        "env.curriculum": None,
        "env.n_humans": 10,
        "env.max_humans": 10,
        "collector.num_envs": num_envs,
        "imitation.episodes": 0,
        "eval.episodes": 0,
    }
    if compile:
        overrides["loss.compile_lookahead"] = True
    cfg = load_config(ROOT / "trainers" / f"{learner}.toml", overrides)
    frames = cfg.collector.frames
    cfg.frames = frames
    train(cfg, out / algo, progress=False)  # batch 1: start-up
    t = CLOCK()
    train(None, out / algo, resume=True, progress=False, frames=frames * (batches + 1))
    return frames * batches / (CLOCK() - t)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--num-envs", type=int, default=1024)
    p.add_argument("--batches", type=int, default=2, help="timed batches per learner")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--algos", nargs="*", default=list(ALGOS))
    p.add_argument(
        "--compile-lookahead",
        action="store_true",
        help="add the value learner's rows with its torch.compile'd scoring",
    )
    p.add_argument("--clock", choices=("wall", "cpu"), default="wall", help="what times the rows")
    p.add_argument("--csv", help="also write the table here")
    args = p.parse_args()
    torch.set_num_threads(args.threads)
    global CLOCK
    CLOCK = time.process_time if args.clock == "cpu" else time.perf_counter
    b = args.num_envs
    print(
        f"# {platform.processor() or platform.machine()}, {torch.get_num_threads()} torch thread(s), B={b}"
    )
    env = CASNEnv(b, n_humans=10, max_humans=10, seed=0)
    reference = rollout_rate(env, 32)
    rows = [("random-policy CASNEnv rollout", reference, 1.0)]
    # What bounds the learners: every pass over a batch costs about one env step per
    # frame, and the value learner's lookahead scores 81 candidates per frame it collects.
    forward = network_rate(env)
    rows.append(
        ("one SARL network pass over the batch (no gradient)", forward, forward / reference)
    )
    look = lookahead_rate(env)
    rows.append(
        (f"value learner's bound: the lookahead alone ({N_ACTIONS} candidates a frame)", look,
         look / reference)
    )  # fmt: skip
    if args.compile_lookahead:
        look = lookahead_rate(env, compile=True)
        rows.append(("the lookahead alone, compiled scoring", look, look / reference))
    with tempfile.TemporaryDirectory() as tmp:
        for algo in args.algos:
            rate = training_rate(algo, b, args.batches, Path(tmp))
            rows.append((f"{algo} training", rate, rate / reference))
            if args.compile_lookahead and ALGORITHMS[algo][0] == "value":
                rate = training_rate(algo, b, args.batches, Path(tmp) / "compiled", compile=True)
                rows.append((f"{algo} training, loss.compile_lookahead", rate, rate / reference))
    print("| path | frames/s | vs rollout |")
    print("|---|---:|---:|")
    for name, rate, ratio in rows:
        print(f"| {name} | {rate:,.0f} | {ratio:.1%} |")
    if args.csv:
        with open(args.csv, "w", newline="") as fh:
            csv.writer(fh).writerows([("path", "frames_per_s", "ratio"), *rows])


if __name__ == "__main__":
    main()
