"""Human policies: the registry, the built-ins, and user-supplied policies."""

import pytest
import torch
from tensordict.nn import TensorDictModule

from casn_marl import (
    CrowdConfig,
    CrowdWorld,
    HumanPolicy,
    available_human_policies,
    register_human_policy,
)
from casn_marl.humans import make_human_policy

BUILT_IN = ["orca", "rvo2", "social_force", "constant_velocity", "linear", "static"]


def test_registry_lists_the_built_ins():
    assert set(BUILT_IN) <= set(available_human_policies())
    with pytest.raises(ValueError, match="unknown 'nope'"):
        make_human_policy("nope", None)


def _world(policy, n=5, seed=11, **kw):
    w = CrowdWorld(batch_size=2, n_humans=n, human_policy=policy, **kw)
    w.reset(torch.tensor([seed, seed + 1]))
    return w


def _walk(policy, steps=12):
    """Two crowds of 5 walking ``steps`` steps (the robot stands still): the world and
    the workers' positions and velocities ``[steps + 1, B, N, 2]``."""
    w = _world(policy)
    pos, vel = [w.position.clone()], [w.velocity.clone()]
    for _ in range(steps):
        w.step(torch.zeros(2, dtype=torch.int64))
        pos.append(w.position.clone())
        vel.append(w.velocity.clone())
    return w, torch.stack(pos), torch.stack(vel)


def _min_gap(w, pos) -> float:
    """The smallest distance between two workers' discs over the walk (< 0: overlap)."""
    centres = torch.linalg.vector_norm(pos[:, :, :, None] - pos[:, :, None], dim=-1)
    gap = centres - (w.radius[:, :, None] + w.radius[:, None])
    return float(gap.masked_fill(torch.eye(pos.shape[2], dtype=torch.bool), torch.inf).min())


@pytest.mark.parametrize("policy", BUILT_IN)
def test_each_human_policy_moves_its_workers_as_it_says(policy):
    w, pos, vel = _walk(policy)
    dt = w.config.time_step
    moved = pos[1:] - pos[:-1]
    to_goal = w.goal - pos[:-1]
    heading = to_goal / torch.linalg.vector_norm(to_goal, dim=-1, keepdim=True)
    assert (torch.linalg.vector_norm(vel, dim=-1) <= w.v_pref + 1e-5).all()
    if policy == "static":
        assert torch.equal(pos[-1], pos[0]) and (vel == 0).all()
    elif policy == "linear":  # straight at the goal at v_pref (every goal is > 3 m away)
        assert torch.allclose(moved, heading * w.v_pref[..., None] * dt, atol=1e-5)
    elif policy == "constant_velocity":  # starts at the preferred velocity and keeps it
        assert torch.allclose(vel[1], heading[0] * w.v_pref[..., None], atol=1e-6)
        assert torch.allclose(vel[1:], vel[1].expand_as(vel[1:]))
        assert torch.allclose(moved, vel[1:] * dt, atol=1e-6)
    else:  # orca, rvo2, social_force: every worker nears its goal, and nobody touches
        progress = torch.linalg.vector_norm(w.goal - pos[0], dim=-1) - torch.linalg.vector_norm(
            w.goal - pos[-1], dim=-1
        )
        assert (progress > 0.5).all()
        assert _min_gap(w, pos) > 0
    if policy in ("linear", "constant_velocity"):
        # They ignore one another, and on these crowds walk through each other: the gap
        # check on the reactive policies is not vacuous.
        assert _min_gap(w, pos) < 0


def test_social_force_pushes_close_workers_apart():
    w = _world("social_force", n=2)
    # Two workers side by side heading the same way: the repulsion separates them.
    w.position[:, 0] = torch.tensor([0.0, 0.0])
    w.position[:, 1] = torch.tensor([0.7, 0.0])
    w.goal[:, 0] = torch.tensor([0.0, 10.0])
    w.goal[:, 1] = torch.tensor([0.7, 10.0])
    v = w.policy_actions()
    assert (v[:, 0, 0] < 0).all() and (v[:, 1, 0] > 0).all()
    assert (v.norm(dim=-1) <= w.v_pref + 1e-6).all()


def test_a_plain_callable_and_a_registered_class_plug_in():
    calls = []

    def drift(state):
        calls.append(state.batch_size)
        return torch.ones_like(state.velocity) * 0.1

    w = _world(drift)
    w.step(torch.zeros(2, dtype=torch.int64))
    assert calls == [2]
    assert torch.allclose(w.velocity[w.active], torch.full_like(w.velocity[w.active], 0.1))

    @register_human_policy("test_east")
    class East(HumanPolicy):
        def __init__(self, config, speed=0.5):
            self.speed = speed

        def act(self, state):
            v = torch.zeros_like(state.velocity)
            v[..., 0] = self.speed
            return v

    assert "test_east" in available_human_policies()
    w = _world("test_east")
    assert torch.allclose(w.policy_actions()[..., 0], torch.full((2, 5), 0.5))


def test_a_tensordict_module_plugs_in():
    class Half(torch.nn.Module):
        def forward(self, position, goal):
            return (goal - position) * 0.05

    module = TensorDictModule(
        Half(), in_keys=[("crowd", "position"), ("crowd", "goal")], out_keys=[("crowd", "action")]
    )
    w = _world(module)
    assert torch.allclose(w.policy_actions(), (w.goal - w.position) * 0.05)


def test_a_policy_returning_the_wrong_shape_is_named():
    w = _world(lambda s: torch.zeros(3, 3))
    with pytest.raises(ValueError, match="human_policy"):
        w.step(torch.zeros(2, dtype=torch.int64))


def test_inactive_and_static_workers_never_move_whatever_the_policy():
    w = CrowdWorld(
        batch_size=2,
        n_humans=[3, 6],
        max_humans=6,
        static_in_activity=True,
        human_policy=lambda s: torch.ones_like(s.velocity),
    )
    w.reset(torch.tensor([4, 5]))
    still = ~w.active | w.static
    before = w.position.clone()
    w.step(torch.zeros(2, dtype=torch.int64))
    assert torch.equal(w.position[still], before[still])


@pytest.mark.parametrize("visible", [False, True])
def test_orca_policy_matches_the_rvo2_reference_in_the_world(visible):
    pytest.importorskip("pyrvo")
    worlds = [
        CrowdWorld(batch_size=3, n_humans=[5, 10], human_policy=p, humans_see_robot=visible)
        for p in ("orca", "rvo2")
    ]
    for w in worlds:
        w.reset(torch.tensor([1000, 1001, 1002]))
    torch.manual_seed(1)
    for _ in range(30):
        a = torch.randint(0, 81, (3,))
        for w in worlds:
            w.step(a)
        assert torch.allclose(worlds[0].velocity, worlds[1].velocity, atol=1e-4)
        assert torch.allclose(worlds[0].position, worlds[1].position, atol=1e-3)


@pytest.mark.parametrize("name", ["orca", "rvo2"])
def test_orca_humans_take_the_configs_safety_space_unless_given(name):
    from casn_marl import CrowdConfig

    config = CrowdConfig(orca_safety_space=0.2)
    assert make_human_policy(name, config).safety_space == 0.2
    assert make_human_policy(name, config, safety_space=0.05).safety_space == 0.05
    assert make_human_policy(name, None).safety_space == 0.0


def test_orca_policy_compile_selects_the_compiled_solver_and_keeps_the_bank(monkeypatch):
    import casn_marl.orca
    from casn_marl.humans import ORCAPolicy
    from casn_marl.world.bank import banks_trajectories

    seen = []
    eager = casn_marl.orca.orca_velocities

    def spy(*args, compile=False, **kwargs):
        seen.append(compile)
        return eager(*args, **kwargs)  # the compiled path gives these bits (test_orca)

    monkeypatch.setattr(casn_marl.orca, "orca_velocities", spy)
    config = CrowdConfig(n_humans=4)
    compiled = ORCAPolicy(config, compile=True)
    world = CrowdWorld(config, 2, human_policy=compiled)
    twin = CrowdWorld(config, 2)
    for w in (world, twin):
        w.reset(torch.tensor([5, 6]))
    v = world.policy_actions()
    assert seen[-1] is True and torch.equal(v, twin.policy_actions()) and seen[-1] is False
    assert banks_trajectories(config, compiled)  # still banked and memoised: same bits
