"""Crowd-step throughput: batched torch ORCA against RVO2 (pyrvo) the ways CrowdNav uses it.

One crowd step = preferred velocities (towards the goal, capped at v_pref = 1), ORCA new
velocities, then ``p += v * dt``, for CrowdNav's circle-crossing humans (radius 0.3 + 0.01,
max speed 1, time_step 0.25, neighbor_dist 10, max_neighbors 10, time_horizon 5; starts on
a radius-4 circle, goal the mirror point). Methods:

* ``torch`` / ``torch+compile``: :func:`casn_marl.orca.orca_velocities` on all ``B`` envs.
* ``rvo2-crowdnav``: CrowdNav's ORCA policy pattern: for every human at every step a fresh
  ``RVOSimulator`` with itself and all the other humans (their preferred velocity 0, goals
  unknown) is built and stepped, and only that human's velocity is used.
* ``rvo2-crowdnav-reuse``: the same, but each human keeps its simulator and re-feeds it
  (what ``crowd_sim``'s ``ORCA.predict`` does after its first call).
* ``rvo2-shared``: one pyrvo simulator per environment, re-fed with the state and stepped
  once per env step.

The RVO2 references are per-env sequential Python, so their cost per env-step does not
depend on ``B``: they run on a few envs over the same ``--steps`` and are reported per
env-step. Usage::

    python benchmarks/crowd_step.py [--batch-sizes 1 64 1024 4096] [--humans 5 10]
        [--steps 40] [--compile] [--device cpu] [--threads T] [--clock wall|cpu]
        [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import math
import platform
import time

import numpy as np
import torch

from casn_marl.orca import orca_velocities

try:
    import pyrvo
except ImportError:  # the references need the optional pyrvo extra
    pyrvo = None

TIME_STEP = 0.25
NEIGHBOR_DIST = 10.0
MAX_NEIGHBORS = 10
TIME_HORIZON = 5.0
TIME_HORIZON_OBST = 5.0
RADIUS = 0.3
INFLATION = 0.01  # CrowdNav's ORCA adds 0.01 m to every radius
V_PREF = 1.0
CIRCLE_RADIUS = 4.0
DISCOMFORT = 0.2

_clock = time.perf_counter  # --clock cpu: time.process_time (CPU seconds of this process)


def circle_crossing(b: int, n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """CrowdNav's ``generate_circle_crossing_human`` for ``b`` envs: ``[b, n, 2]`` starts
    and goals (rejection against the robot at (0, -4) -> (0, 4) and earlier humans)."""
    rng = np.random.default_rng(seed)
    start = np.zeros((b, n, 2))
    for e in range(b):
        others = [((0.0, -CIRCLE_RADIUS), (0.0, CIRCLE_RADIUS))]  # the robot's start, goal
        for i in range(n):
            while True:
                angle = rng.random() * 2 * math.pi
                p = (
                    CIRCLE_RADIUS * math.cos(angle) + (rng.random() - 0.5) * V_PREF,
                    CIRCLE_RADIUS * math.sin(angle) + (rng.random() - 0.5) * V_PREF,
                )
                min_dist = 2 * RADIUS + DISCOMFORT
                if all(
                    math.dist(p, s) >= min_dist and math.dist(p, g) >= min_dist for s, g in others
                ):
                    break
            others.append((p, (-p[0], -p[1])))
            start[e, i] = p
    return start.astype(np.float32), -start.astype(np.float32)


def pref_velocity_np(pos: np.ndarray, goal: np.ndarray) -> np.ndarray:
    d = goal - pos
    speed = np.linalg.norm(d, axis=-1, keepdims=True)
    return np.where(speed > V_PREF, d / np.maximum(speed, 1e-12) * V_PREF, d)


# --------------------------------------------------------------------------------------
# the batched torch crowd
# --------------------------------------------------------------------------------------


def run_torch(start, goal, steps, *, device, compile):
    """Seconds for ``steps`` crowd steps of ``B`` envs."""
    pos = torch.as_tensor(start, device=device)
    goal_t = torch.as_tensor(goal, device=device)
    b, n, _ = pos.shape
    vel = torch.zeros_like(pos)
    radii = torch.full((b, n), RADIUS + INFLATION, device=device)
    speed = torch.full((b, n), V_PREF, device=device)
    active = torch.ones(b, n, dtype=torch.bool, device=device)

    def step(pos, vel):
        d = goal_t - pos
        dist = torch.linalg.vector_norm(d, dim=-1, keepdim=True)
        pref = torch.where(dist > V_PREF, d / dist.clamp_min(1e-12) * V_PREF, d)
        vel = orca_velocities(
            pos,
            vel,
            pref,
            radii,
            speed,
            active,
            time_step=TIME_STEP,
            neighbor_dist=NEIGHBOR_DIST,
            max_neighbors=MAX_NEIGHBORS,
            time_horizon=TIME_HORIZON,
            compile=compile,
        )
        return pos + vel * TIME_STEP, vel

    sync = torch.cuda.synchronize if pos.device.type == "cuda" else (lambda: None)
    sync()
    t0 = _clock()
    for _ in range(steps):
        pos, vel = step(pos, vel)
    sync()
    return _clock() - t0


def agreement(history, device, compile=False) -> float:
    """Max |dv| of the torch ORCA against RVO2 on every state of an RVO2 rollout."""
    worst = 0.0
    for pos, vel, pref, new in history:
        t = [torch.as_tensor(a, dtype=torch.float32, device=device) for a in (pos, vel, pref)]
        b, n, _ = t[0].shape
        ours = orca_velocities(
            *t,
            torch.full((b, n), RADIUS + INFLATION, device=device),
            torch.full((b, n), V_PREF, device=device),
            torch.ones(b, n, dtype=torch.bool, device=device),
            time_step=TIME_STEP,
            neighbor_dist=NEIGHBOR_DIST,
            max_neighbors=MAX_NEIGHBORS,
            time_horizon=TIME_HORIZON,
            compile=compile,
        )
        worst = max(worst, float((ours.cpu().double() - torch.as_tensor(new)).abs().max()))
    return worst


# --------------------------------------------------------------------------------------
# RVO2 references (pyrvo)
# --------------------------------------------------------------------------------------


def _add(sim, p, v, max_speed):
    return sim.add_agent(
        (float(p[0]), float(p[1])),
        NEIGHBOR_DIST,
        MAX_NEIGHBORS,
        TIME_HORIZON,
        TIME_HORIZON_OBST,
        RADIUS + INFLATION,
        max_speed,
        (float(v[0]), float(v[1])),
    )


def run_rvo2_shared(start, goal, steps):
    """One simulator per env, re-fed each step.

    Returns ``(seconds, history)``, ``history`` a list of per-step ``(positions,
    velocities, preferred velocities, new velocities)`` arrays ``[B, N, 2]``.
    """
    b, n, _ = start.shape
    pos = start.astype(np.float64).copy()
    vel = np.zeros_like(pos)
    history = []
    t0 = _clock()
    sims = []
    for e in range(b):
        sim = pyrvo.RVOSimulator(
            TIME_STEP,
            NEIGHBOR_DIST,
            MAX_NEIGHBORS,
            TIME_HORIZON,
            TIME_HORIZON_OBST,
            RADIUS + INFLATION,
            V_PREF,
        )
        for i in range(n):
            _add(sim, pos[e, i], vel[e, i], V_PREF)
        sims.append(sim)
    new = np.zeros_like(vel)
    for _ in range(steps):
        pref = pref_velocity_np(pos, goal)
        for e, sim in enumerate(sims):
            for i in range(n):
                sim.set_agent_position(i, (pos[e, i, 0], pos[e, i, 1]))
                sim.set_agent_velocity(i, (vel[e, i, 0], vel[e, i, 1]))
                sim.set_agent_pref_velocity(i, (pref[e, i, 0], pref[e, i, 1]))
            sim.do_step()
            for i in range(n):
                v = sim.get_agent_velocity(i)
                new[e, i] = (v.x, v.y)
        history.append((pos, vel, pref, new.copy()))
        vel = new.copy()
        pos = pos + vel * TIME_STEP
    return _clock() - t0, history


def run_rvo2_crowdnav(start, goal, steps, *, reuse):
    """CrowdNav's ORCA policy: each human solves its own RVO2 step (itself = agent 0,
    the others with preferred velocity 0). ``reuse`` keeps one simulator per human."""
    b, n, _ = start.shape
    pos = start.astype(np.float64).copy()
    vel = np.zeros_like(pos)
    sims = {}
    t0 = _clock()
    for _ in range(steps):
        pref = pref_velocity_np(pos, goal)
        new = np.zeros_like(vel)
        for e in range(b):
            for i in range(n):
                order = [i] + [j for j in range(n) if j != i]
                sim = sims.get((e, i)) if reuse else None
                if sim is None:
                    sim = pyrvo.RVOSimulator(
                        TIME_STEP,
                        NEIGHBOR_DIST,
                        MAX_NEIGHBORS,
                        TIME_HORIZON,
                        TIME_HORIZON_OBST,
                        RADIUS + INFLATION,
                        V_PREF,
                    )
                    for j in order:
                        _add(sim, pos[e, j], vel[e, j], V_PREF)
                    if reuse:
                        sims[(e, i)] = sim
                else:
                    for k, j in enumerate(order):
                        sim.set_agent_position(k, (pos[e, j, 0], pos[e, j, 1]))
                        sim.set_agent_velocity(k, (vel[e, j, 0], vel[e, j, 1]))
                sim.set_agent_pref_velocity(0, (pref[e, i, 0], pref[e, i, 1]))
                for k in range(1, n):
                    sim.set_agent_pref_velocity(k, (0.0, 0.0))
                sim.do_step()
                v = sim.get_agent_velocity(0)
                new[e, i] = (v.x, v.y)
        vel = new
        pos = pos + vel * TIME_STEP
    return _clock() - t0, None


# --------------------------------------------------------------------------------------
# main
# --------------------------------------------------------------------------------------


def _fmt(x: float) -> str:
    return f"{x:,.0f}" if x >= 100 else f"{x:,.1f}"


def main(argv=None) -> list[dict]:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--batch-sizes", type=int, nargs="+", default=[1, 64, 1024, 4096])
    parser.add_argument("--humans", type=int, nargs="+", default=[5, 10])
    parser.add_argument("--steps", type=int, default=40, help="crowd steps per measurement")
    parser.add_argument("--compile", action="store_true", help="also time compile=True")
    parser.add_argument("--device", default="cpu", help="device of the torch crowd")
    parser.add_argument(
        "--threads", type=int, default=None, help="torch CPU threads (default: torch's choice)"
    )
    parser.add_argument(
        "--clock",
        choices=("wall", "cpu"),
        default="wall",
        help="wall-clock, or this process's CPU time (steadier on a shared "
        "machine; with one thread it is per-core throughput)",
    )
    parser.add_argument("--ref-envs", type=int, default=16, help="envs for rvo2-shared")
    parser.add_argument(
        "--ref-envs-crowdnav", type=int, default=4, help="envs for the CrowdNav references"
    )
    parser.add_argument("--json", default=None, help="also write the rows to this file")
    args = parser.parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)
    global _clock
    _clock = time.process_time if args.clock == "cpu" else time.perf_counter

    print(
        f"# crowd_step: torch {torch.__version__}, {torch.get_num_threads()} threads, "
        f"device {args.device}, {platform.processor() or platform.machine()}, "
        f"steps {args.steps}, dt {TIME_STEP}, {args.clock} clock"
    )
    rows: list[dict] = []
    for n in args.humans:
        refs: dict[str, float] = {}
        if pyrvo is not None:
            start, goal = circle_crossing(args.ref_envs, n, seed=1)
            sec, ref_hist = run_rvo2_shared(start, goal, args.steps)
            refs["rvo2-shared"] = args.ref_envs * args.steps / sec
            print(
                f"# N={n}: max |dv| torch vs RVO2 on the {args.ref_envs} x {args.steps} "
                f"states of the rvo2-shared rollout: {agreement(ref_hist, args.device):.3g}"
            )
            start, goal = circle_crossing(args.ref_envs_crowdnav, n, seed=2)
            for name, reuse in (("rvo2-crowdnav", False), ("rvo2-crowdnav-reuse", True)):
                sec, _ = run_rvo2_crowdnav(start, goal, args.steps, reuse=reuse)
                refs[name] = args.ref_envs_crowdnav * args.steps / sec
        for name, eps in refs.items():
            rows.append(
                dict(
                    humans=n,
                    batch=None,
                    method=name,
                    env_steps_per_s=eps,
                    agent_steps_per_s=eps * n,
                )
            )
        methods = [("torch", False)] + ([("torch+compile", True)] if args.compile else [])
        for name, compile in methods:
            if compile:  # compile once per N (the batch size is dynamic)
                start, goal = circle_crossing(2, n, seed=3)
                t0 = time.perf_counter()
                run_torch(start, goal, 1, device=args.device, compile=True)
                print(f"# N={n}: compile (first call) {time.perf_counter() - t0:.1f} s")
                if pyrvo is not None:
                    print(
                        f"# N={n}: max |dv| torch+compile vs RVO2 on the same states: "
                        f"{agreement(ref_hist, args.device, compile=True):.3g}"
                    )
            for b in args.batch_sizes:
                start, goal = circle_crossing(b, n, seed=4)
                run_torch(
                    start[: min(b, 64)], goal[: min(b, 64)], 2, device=args.device, compile=compile
                )  # warm-up
                sec = run_torch(start, goal, args.steps, device=args.device, compile=compile)
                eps = b * args.steps / sec
                row = dict(
                    humans=n, batch=b, method=name, env_steps_per_s=eps, agent_steps_per_s=eps * n
                )
                for ref, ref_eps in refs.items():
                    row[f"x_{ref}"] = eps / ref_eps
                rows.append(row)

    refs_cols = [
        r for r in ("rvo2-crowdnav", "rvo2-shared") if any(row["method"] == r for row in rows)
    ]
    header = "| N | B | method | env-steps/s | agent-steps/s |" + "".join(
        f" vs {r} |" for r in refs_cols
    )
    print()
    print(header)
    print("|" + "---|" * (5 + len(refs_cols)))
    for row in rows:
        b = "any (per env)" if row["batch"] is None else str(row["batch"])
        ratios = "".join(f" {row[f'x_{r}']:.1f}x |" if f"x_{r}" in row else " |" for r in refs_cols)
        print(
            f"| {row['humans']} | {b} | {row['method']} | {_fmt(row['env_steps_per_s'])} | "
            f"{_fmt(row['agent_steps_per_s'])} |{ratios}"
        )
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(rows, fh, indent=2)
    return rows


if __name__ == "__main__":
    main()
