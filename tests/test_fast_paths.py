"""Every fast path against its reference path: same seed, identical bits.

* :func:`~casn_marl.scenarios.sample_crowd` (all workers' first attempts drawn at once)
  against the plain sequential rejection loop below;
"""

import pytest
import torch

from casn_marl import CrowdConfig, sample_crowd
from casn_marl import scenarios as sc


def sequential_placement(config, crowd, seeds):
    """CrowdNav's retry loop as written: worker after worker, attempt after attempt (in
    rounds of 16 for speed), the first start/goal clear of the agents placed so far wins.

    Returns ``[E, N, 2]`` starts and goals.
    """
    e, n = crowd.active.shape
    dtype = crowd.radius.dtype
    side = sc._side_of(seeds, n, dtype)
    position = torch.zeros(e, n, 2, dtype=dtype)
    goal = torch.zeros(e, n, 2, dtype=dtype)
    for env in range(e):
        starts = [torch.tensor(config.robot_start, dtype=dtype)]
        goals = [torch.tensor(config.robot_goal, dtype=dtype)]
        radii = [torch.tensor(config.robot_radius, dtype=dtype)]
        for i in range(n):
            if not crowd.active[env, i]:
                continue
            for first in range(0, sc.MAX_ATTEMPTS, 16):
                s, g = sc._candidates(
                    config, seeds[env : env + 1], torch.tensor([i]),
                    torch.arange(first, first + 16), crowd.v_pref[env : env + 1, i : i + 1],
                    side[env : env + 1, i : i + 1], crowd.static[env : env + 1, i : i + 1], dtype,
                )  # fmt: skip
                hit = None
                for a in range(16):
                    cand_s, cand_g = s[0, 0, a], g[0, 0, a]
                    other = cand_s if config.scenario == "circle_crossing" else cand_g
                    clear = all(
                        bool(
                            torch.linalg.vector_norm(cand_s - ps) >= crowd.radius[env, i] + r + 0.2
                        )
                        and bool(
                            torch.linalg.vector_norm(other - pg) >= crowd.radius[env, i] + r + 0.2
                        )
                        for ps, pg, r in zip(starts, goals, radii, strict=True)
                    )
                    if clear:
                        hit = (cand_s, cand_g)
                        break
                if hit is not None:
                    break
            position[env, i], goal[env, i] = hit
            starts.append(hit[0])
            goals.append(hit[1])
            radii.append(crowd.radius[env, i])
    return position, goal


@pytest.mark.parametrize(
    "kwargs",
    [
        {"n_humans": 10},
        {"n_humans": (5, 10)},
        {"n_humans": 10, "scenario": "square_crossing"},
        {"n_humans": 6, "randomize_attributes": True, "static_in_activity": True},
        {"n_humans": 7, "scenario": "square_crossing", "static_in_activity": True},
    ],
)
def test_vectorised_sampling_is_the_sequential_loop(kwargs):
    config = CrowdConfig(**kwargs)
    seeds = torch.arange(1000, 1040)
    crowd = sample_crowd(config, seeds)
    position, goal = sequential_placement(config, crowd, seeds)
    assert torch.equal(crowd.position, position)
    assert torch.equal(crowd.goal, goal)


def test_sampling_is_batch_independent_across_first_pass_sizes():
    # Few envs draw 32 attempts per worker at once, many envs 16: the same crowds.
    config = CrowdConfig(n_humans=10)
    seeds = torch.arange(600) * 7919
    many = sample_crowd(config, seeds)
    for part in seeds.split(50):
        few = sample_crowd(config, part)
        rows = slice(int((seeds == part[0]).nonzero()), None)
        assert torch.equal(few.position, many.position[rows][: len(part)])
        assert torch.equal(few.goal, many.goal[rows][: len(part)])
