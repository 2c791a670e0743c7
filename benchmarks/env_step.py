"""Env-steps per second of every path of the simulator beside CrowdNav's, in one run.

Rows (10 ORCA workers, random robot actions, automatic resets, one torch thread):

* ``CrowdNav CrowdSim pattern``: :mod:`crowdnav_reference`, CrowdNav's ``CrowdSim`` step
  (one RVO2 simulator per human, Python agent objects) on ``pyrvo``: the 1x of the ratios;
* ``CrowdNav CrowdSim`` (with ``--crowdnav CHECKOUT``): CrowdNav's own, unmodified
  (:mod:`crowdnav_crowdsim`), on Python-RVO2 where one is given (``--rvo2``) or
  installed, and on the ``pyrvo`` stand-in, beside the pattern, which is also checked
  against each (the same human positions, rewards and ends under the same actions). Our
  rows are then also given as ratios to CrowdNav's own: on Python-RVO2 where it ran,
  else on the stand-in;
* ``parallel_env`` (B = 1): the PettingZoo view stepped as a PettingZoo user does
  (``step({robot: a})``, ``reset()`` when ``agents`` is empty; the case counter plays
  consecutive seeds);
* ``PettingZooWrapper(parallel_env)`` (B = 1): TorchRL's wrapper around it, in
  TorchRL's loop;
* ``CASNEnv(B)``: ``rand_action`` then ``step_and_maybe_reset``, the loop of TorchRL's
  ``rollout`` and collectors (storing the steps left out).

With ``--layout NAME`` (a shipped layout or a TOML file) the PettingZoo view and every
``CASNEnv(B)`` also run on that layout, beside their rows in the open world, and the
rates on the layout are printed as ratios to the open ones.

Each row first runs ``--warmup`` seconds untimed (0 times from right after construction
and the first reset), then the rows run in interleaved slices of about ``--slice``
seconds, round after round, so that load from elsewhere on a shared machine hits all of
them alike: the ratios are what to read. Everything inside the timed slices counts: the
crowd bank simulating prefetched episodes as they are reached, resets, prefetching.
For ``CASNEnv`` at the largest B the share of the time spent starting episodes (partial
resets and prefetching) is reported too. Usage::

    python benchmarks/env_step.py                      # the table of docs/performance.md
    python benchmarks/env_step.py --batch-sizes 32 1024 4096 --rounds 4 --json out.json
    python benchmarks/env_step.py --layout site --no-wrapper --clock cpu  # site / open
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time

import numpy as np
import torch

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

from crowdnav_crowdsim import crowdsim, python_rvo2  # noqa: E402
from crowdnav_reference import CrowdSimPattern, holonomic_actions  # noqa: E402

from casn_marl import CrowdConfig  # noqa: E402
from casn_marl.humans import ORCAPolicy  # noqa: E402
from casn_marl.pettingzoo_env import ROBOT, CASNParallelEnv  # noqa: E402
from casn_marl.torchrl import CASNEnv  # noqa: E402

#: The clock of the timed slices: wall time, or with ``--clock cpu`` this process's CPU time
#: (every row runs on one thread), which load from other processes disturbs far less.
CLOCK = time.perf_counter


class Row:
    """A loop to time in slices: ``run(k)`` advances ``k`` steps of ``b`` envs."""

    def __init__(self, name: str, b: int, run, steps_per_call: int):
        self.name, self.b, self.run, self.k = name, b, run, steps_per_call
        self.seconds = 0.0
        self.env_steps = 0

    def slice(self, seconds: float) -> None:
        start = CLOCK()
        while CLOCK() - start < seconds:
            self.run(self.k)
            self.env_steps += self.b * self.k
        self.seconds += CLOCK() - start

    @property
    def rate(self) -> float:
        return self.env_steps / self.seconds


def _random_walk(env, actions, reset):
    """``run(k)``: ``k`` steps of a CrowdSim-style ``env`` under uniformly random
    ``actions``; an ended episode starts the next case by ``reset(case)``."""
    rng = np.random.default_rng(0)
    state = {"case": 0}

    def run(k):
        for _ in range(k):
            _, _, done, _ = env.step(actions[rng.integers(81)])
            if done:
                state["case"] += 1
                reset(state["case"])

    return run


def crowdnav_row(n: int) -> Row:
    env = CrowdSimPattern(n)
    env.reset(0)
    run = _random_walk(env, holonomic_actions(), env.reset)
    return Row("CrowdNav `CrowdSim` pattern (pyrvo)", 1, run, 20)


def _binding(rvo2) -> str:
    return "Python-RVO2" if rvo2 is not None else "pyrvo stand-in"


def crowdsim_row(checkout: str, n: int, rvo2=None) -> Row:
    """CrowdNav's own CrowdSim (:mod:`crowdnav_crowdsim`) on Python-RVO2 ``rvo2`` (None:
    the pyrvo stand-in), stepped as the pattern row."""
    env, action_xy, use = crowdsim(checkout, n, rvo2)
    actions = [action_xy(*a) for a in holonomic_actions()]
    walk = _random_walk(env, actions, lambda case: env.reset("test", case % 500))  # test_size

    def run(k):
        use()
        walk(k)

    return Row(f"CrowdNav `CrowdSim` (vita-epfl/CrowdNav, {_binding(rvo2)})", 1, run, 20)


def crowdsim_agreement(checkout: str, n: int, rvo2=None, cases: int = 10):
    """The pattern against the real CrowdSim (on ``rvo2``, as :func:`crowdsim_row`) on
    test cases ``0..cases-1`` under the same random actions: ``(max |position
    difference| of any human, steps, steps whose reward or end differ)``."""
    env, action_xy, _ = crowdsim(checkout, n, rvo2)  # bound to rvo2 until the next env
    pattern, actions = CrowdSimPattern(n), holonomic_actions()
    worst, steps, differ = 0.0, 0, 0
    for case in range(cases):
        env.reset("test", case)
        pattern.reset(case)
        for i in np.random.default_rng(case).integers(81, size=100):
            _, r_real, done_real, _ = env.step(action_xy(*actions[i]))
            _, r_pattern, done_pattern, _ = pattern.step(actions[i])
            steps += 1
            differ += (r_real != r_pattern) or (done_real != done_pattern)
            for a, b in zip(env.humans, pattern.humans):
                worst = max(worst, abs(a.px - b.px), abs(a.py - b.py))
            if done_real or done_pattern:
                break
    return worst, steps, differ


def _on(layout: str) -> str:
    return "" if layout == "open" else f" on `{layout}`"


def pettingzoo_row(n: int, layout: str = "open") -> Row:
    env = CASNParallelEnv(n_humans=n, max_humans=n, layout=layout)
    rng = np.random.default_rng(0)
    env.reset(seed=1000)

    def run(k):
        for _ in range(k):
            if not env.agents:
                env.reset()
            env.step({ROBOT: int(rng.integers(81))})

    return Row(f"`parallel_env` (PettingZoo view){_on(layout)}", 1, run, 20)


class _ScriptedWorkers(CASNParallelEnv):
    """The PettingZoo env, ignoring the worker actions that PettingZooWrapper always sends."""

    def step(self, actions):
        return super().step({ROBOT: actions[ROBOT]})


def _torchrl_loop(env):
    state = {"td": env.reset()}

    def run(k: int) -> None:
        td = state["td"]
        for _ in range(k):
            td = env.rand_action(td)
            _, td = env.step_and_maybe_reset(td)
        state["td"] = td

    return run


def wrapper_row(n: int) -> Row:
    from torchrl.envs import PettingZooWrapper

    pz = _ScriptedWorkers(n_humans=n, max_humans=n)
    env = PettingZooWrapper(pz, use_mask=True, done_on_any=False, seed=0)
    return Row("`PettingZooWrapper(parallel_env)`", 1, _torchrl_loop(env), 5)


def casn_row(b: int, n: int, compile: bool = False, layout: str = "open") -> tuple[Row, dict]:
    kwargs = {} if layout == "open" else {"layout": layout}
    if compile:
        config = CrowdConfig(n_humans=n, max_humans=n)
        kwargs["human_policy"] = ORCAPolicy(config, compile=True)
    env = CASNEnv(b, n_humans=n, max_humans=n, seed=0, validate_inputs=False, **kwargs)
    run = _torchrl_loop(env)  # constructs and resets (the first prefetch) here
    spent = {"starts": 0.0}
    start_episodes = env._start_episodes

    def timed_start(*args, **kwargs):  # partial resets, prefetching included
        t0 = CLOCK()
        start_episodes(*args, **kwargs)
        spent["starts"] += CLOCK() - t0

    env._start_episodes = timed_start
    name = ("`CASNEnv`, ORCA `compile=True`" if compile else "`CASNEnv`") + _on(layout)
    return Row(name, b, run, max(1, 256 // b) if b < 256 else 1), spent


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--batch-sizes", type=int, nargs="+", default=[32, 4096])
    parser.add_argument("--n-humans", type=int, default=10)
    parser.add_argument("--rounds", type=int, default=6, help="interleaved rounds")
    parser.add_argument("--slice", type=float, default=2.0, help="seconds per row and round")
    parser.add_argument("--warmup", type=float, default=0.0, help="untimed seconds per row")
    parser.add_argument("--no-wrapper", action="store_true", help="skip PettingZooWrapper")
    parser.add_argument(
        "--compile",
        action="store_true",
        help="also CASNEnv at the largest B with the torch.compile'd ORCA (compiled, and "
        "its first steps run, before the timed slices; the time is printed)",
    )
    parser.add_argument(
        "--crowdnav",
        default=None,
        metavar="CHECKOUT",
        help="a checkout of vita-epfl/CrowdNav: adds its own CrowdSim as a row (the ratios "
        "stay against the pattern, and a column gives them against CrowdSim) and checks the "
        "pattern against it",
    )
    parser.add_argument(
        "--rvo2",
        default=None,
        metavar="PATH",
        help="with --crowdnav: Python-RVO2's extension, or the directory its in-place build "
        "left it in, to run CrowdSim on as CrowdNav's users do (default: an installed "
        "rvo2, if any; CrowdSim always runs on the pyrvo stand-in too)",
    )
    parser.add_argument(
        "--layout",
        default="open",
        metavar="NAME",
        help="also run the PettingZoo view and CASNEnv on this layout (a shipped name or a "
        "TOML file), and print their rates as ratios to the open world's",
    )
    parser.add_argument("--threads", type=int, default=1, help="torch threads")
    parser.add_argument(
        "--clock",
        choices=("wall", "cpu"),
        default="wall",
        help="time the slices by wall time or by this process's CPU time (on a shared machine)",
    )
    parser.add_argument("--json", default=None, metavar="PATH", help="also write JSON here")
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    global CLOCK
    CLOCK = time.process_time if args.clock == "cpu" else time.perf_counter
    n = args.n_humans

    if args.rvo2 and not args.crowdnav:
        parser.error("--rvo2 needs --crowdnav")
    rows, agreement, own = [crowdnav_row(n)], {}, None
    if args.crowdnav:
        try:
            real = python_rvo2(args.rvo2)
        except (FileNotFoundError, ImportError) as error:
            parser.error(str(error))
        for rvo2 in [None] if real is None else [None, real]:
            own = crowdsim_row(args.crowdnav, n, rvo2)  # the last: on Python-RVO2, if any
            agreement[f"CrowdSim on {_binding(rvo2)}"] = crowdsim_agreement(args.crowdnav, n, rvo2)
            rows.append(own)
        own_label = f"CrowdSim on {_binding(real)}"
    rows.append(pettingzoo_row(n))
    pairs = []  # (the row on the layout, the same row in the open world)
    if args.layout != "open":
        pairs.append((pettingzoo_row(n, args.layout), rows[-1]))
        rows.append(pairs[-1][0])
    if not args.no_wrapper:
        rows.append(wrapper_row(n))
    spent, by_b = {}, {}
    for b in args.batch_sizes:
        by_b[b], spent[b] = casn_row(b, n)
        rows.append(by_b[b])
        if args.layout != "open":
            pairs.append((casn_row(b, n, layout=args.layout)[0], by_b[b]))
            rows.append(pairs[-1][0])
    compile_seconds = None
    if args.compile:
        t0 = time.perf_counter()
        compiled, _ = casn_row(max(args.batch_sizes), n, compile=True)
        compiled.run(3)  # compiles, and past the first reset's shapes
        compile_seconds = time.perf_counter() - t0
        rows.append(compiled)
    for row in rows:
        row.slice(args.warmup)
        row.seconds = row.env_steps = 0
    if spent:
        for s in spent.values():
            s["starts"] = 0.0
    for _ in range(args.rounds):
        for row in rows:
            row.slice(args.slice)

    ref = rows[0].rate
    print(
        f"{n} ORCA workers, random robot, {args.warmup:g} s warm-up, then {args.rounds} "
        f"rounds x {args.slice:g} s per row ({args.clock} clock); "
        f"torch {torch.__version__}, {torch.get_num_threads()} thread(s), "
        f"{platform.machine()}, {os.cpu_count()} CPUs\n"
    )
    # Every row against the pattern, and against CrowdNav's own CrowdSim where it ran.
    refs = [("CrowdNav" if own is None else "the pattern", ref)]
    if own is not None:
        refs.append((own_label, own.rate))
    print("| path | B | env-steps/s | " + " | ".join(f"vs {label}" for label, _ in refs) + " |")
    print("|---|---:|---:|" + "---:|" * len(refs))
    for row in rows:
        ratios = " | ".join(f"{row.rate / rate:,.2f}x" for _, rate in refs)
        print(f"| {row.name} | {row.b} | {row.rate:,.0f} | {ratios} |")
    big = max(args.batch_sizes)
    share = spent[big]["starts"] / by_b[big].seconds
    print(f"\nCASNEnv B = {big}: {share:.1%} of the time in starting episodes (resets, prefetch)")
    if compile_seconds is not None:
        print(f"compile=True: {compile_seconds:.0f} s to compile and take 3 steps, untimed")
    for on_layout, on_open in pairs:
        print(
            f"{on_layout.name}, B = {on_layout.b}: {on_layout.rate / on_open.rate:.2f}x the open rate"
        )
    for name, (worst, steps, differ) in agreement.items():
        print(
            f"The pattern against {name}, same actions, test cases 0-9: {steps} "
            f"steps, max |human position difference| {worst:.3g} m, {differ} steps with "
            "another reward or end"
        )
    if args.json:
        data = {
            "n_humans": n,
            "threads": torch.get_num_threads(),
            "rows": [
                {
                    "path": r.name,
                    "batch_size": r.b,
                    "env_steps_per_s": r.rate,
                    "vs_crowdnav": r.rate / ref,
                    **({"vs_crowdsim": r.rate / own.rate} if own is not None else {}),
                }
                for r in rows
            ],
            "start_share_at_largest_b": share,
        }
        if pairs:
            data["layout"] = args.layout
            data["layout_vs_open"] = [
                {"path": a.name, "batch_size": a.b, "ratio": a.rate / o.rate} for a, o in pairs
            ]
        if own is not None:
            data["crowdsim"] = own.name
            data["crowdsim_agreement"] = {
                name: dict(zip(("max_position_diff", "steps", "differ"), values))
                for name, values in agreement.items()
            }
        with open(args.json, "w") as f:
            f.write(json.dumps(data, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
