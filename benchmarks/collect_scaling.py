"""Collection frames/s of 1 against K worker processes, same policy and B per worker, one run.

    python benchmarks/collect_scaling.py [--workers 2] [--num-envs 1024] [--steps 16]
                                         [--rounds 3] [--backend multi|ray]

Both collectors are the ones ``casn train --collector multi|ray`` builds
(:func:`casn_marl.training.collectors.make_collector`): the CASN-TRPO actor (the SARL
categorical policy, at its initial weights, sampling) over ``--num-envs`` envs of 10 ORCA
workers in each worker, ``--steps`` steps a batch, one torch thread a worker. Both stay
up for the whole run and their timed batches alternate (``--rounds`` rounds of
``--batches`` each, after one untimed batch), so a change in the machine's load falls on
both; an idle collector's workers wait on their pipe and take no CPU. The figure is
frames/s over the timed batches, and the ratio K workers / 1 worker.

Beside it, for ``multi`` on Linux, the CPU time the collector's processes (the workers
and this one) spent per 1,000 frames, read from ``/proc``: it does not depend on what
else runs on the machine, so equal figures for 1 and K workers say that K workers would
collect K times as fast on K free cores.
"""

from __future__ import annotations

import argparse
import os
import platform
import time
from pathlib import Path

import torch

from casn_marl.models import make_actor_critic
from casn_marl.training.collectors import make_collector
from casn_marl.training.config import load_config
from casn_marl.training.envs import make_env
from casn_marl.world import worker_row_dim

ROOT = Path(__file__).resolve().parents[1]


def scaling_config(backend: str, workers: int, num_envs: int, steps: int):
    """CASN-TRPO's trainer file at 10 ORCA workers, ``workers * num_envs * steps`` frames."""
    return load_config(
        ROOT / "trainers" / "trpo.toml",
        {
            "env.curriculum": None,
            "env.n_humans": 10,
            "env.max_humans": 10,
            "collector.backend": backend,
            "collector.workers": workers,
            "collector.num_envs": num_envs,
            "collector.frames_per_batch": workers * num_envs * steps,
        },
    )


def start(backend: str, workers: int, num_envs: int, steps: int):
    """The collector and its first (untimed) batch."""
    cfg = scaling_config(backend, workers, num_envs, steps)
    env = make_env(cfg, num_envs=1)  # the trainer's env: specs only, the workers build theirs
    torch.manual_seed(0)
    actor, _ = make_actor_critic(
        env.full_action_spec_unbatched, worker_dim=worker_row_dim(env.config.observe_worker_type)
    )
    collector = make_collector(cfg, env, actor)
    iterator = iter(collector)
    next(iterator)
    return collector, iterator, cfg.collector.frames


def cpu_seconds(collector) -> float | None:
    """User + system CPU seconds of this process and ``collector``'s worker processes
    (``multi`` on Linux; None elsewhere)."""
    procs = getattr(collector, "procs", None)
    if procs is None or not Path("/proc/self/stat").exists():
        return None
    total = 0.0
    for pid in [os.getpid(), *(p.pid for p in procs)]:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        total += (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    return total


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--workers", type=int, default=2, help="K, against 1 (default 2)")
    p.add_argument("--num-envs", type=int, default=1024, help="B per worker (default 1024)")
    p.add_argument("--steps", type=int, default=16, help="steps per batch (default 16)")
    p.add_argument("--rounds", type=int, default=3, help="alternating rounds (default 3)")
    p.add_argument("--batches", type=int, default=2, help="timed batches a round (default 2)")
    p.add_argument("--backend", choices=["multi", "ray"], default="multi")
    args = p.parse_args()
    if args.workers < 2:
        p.error(f"--workers: expected 2 or more, got {args.workers}")
    if args.backend == "ray":
        import ray

        # Both collectors' actors at once: 1 + K CPUs of Ray's (an idle actor takes none
        # of the machine's).
        ray.init(num_cpus=1 + args.workers, include_dashboard=False, log_to_driver=False)

    threads = torch.get_num_threads()
    runs = {}
    for k in (1, args.workers):
        runs[k] = start(args.backend, k, args.num_envs, args.steps)
        torch.set_num_threads(threads)  # MultiSyncCollector lowers this process's count
    seconds = dict.fromkeys(runs, 0.0)
    cpu = dict.fromkeys(runs, 0.0)
    frames = dict.fromkeys(runs, 0)
    for _ in range(args.rounds):
        for k, (collector, iterator, batch_frames) in runs.items():
            c, t = cpu_seconds(collector), time.perf_counter()
            for _ in range(args.batches):
                next(iterator)
            seconds[k] += time.perf_counter() - t
            cpu[k] = None if c is None else cpu[k] + cpu_seconds(collector) - c
            frames[k] += args.batches * batch_frames
    for collector, _, _ in runs.values():
        collector.shutdown()

    rate = {k: frames[k] / seconds[k] for k in runs}
    print(
        f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
        f"torch {torch.__version__}, backend {args.backend}, B = {args.num_envs} per worker, "
        f"{args.steps} steps a batch, 10 ORCA workers, CASN-TRPO actor"
    )
    print("| workers | frames/s | vs 1 worker | CPU s per 1k frames |")
    print("|---:|---:|---:|---:|")
    for k in runs:
        per_k = "n/a" if cpu[k] is None else f"{1000 * cpu[k] / frames[k]:.3f}"
        print(f"| {k} | {rate[k]:,.0f} | {rate[k] / rate[1]:.2f}x | {per_k} |")


if __name__ == "__main__":
    main()
