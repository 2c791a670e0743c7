"""Property-based bad input: every generated input is valid, has a documented
clipping meaning with every state finite, or raises a clear error (a ``ValueError`` or
``RuntimeError`` naming the field) with the state unchanged.

Covers the PettingZoo view, ``CASNEnv`` (steps, resets, the constructor),
``orca_velocities``, ``CrowdConfig`` and curricula. Each generated input carries its
expected class (``valid``, ``clip`` or ``bad``) computed from the input alone; the outcome
is tallied per class of API (the table ``conftest.py`` prints at the end of the run).

Sizes: the default (CI) run adds a few seconds to ``make test``; the full run, over 10,000
generated bad inputs, is::

    CASN_FUZZ=full .venv/bin/pytest tests/inputs/test_bad_inputs.py -p no:randomly
    CASN_FUZZ=full CASN_FUZZ_TALLY=tally.json .venv/bin/pytest tests/inputs/test_bad_inputs.py
"""

from __future__ import annotations

import math
import os
import time
from collections import Counter, defaultdict

import numpy as np
import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from tensordict import TensorDict

import casn_marl
from casn_marl.config import CrowdConfig
from casn_marl.curriculum import DensityCurriculum
from casn_marl.orca import orca_velocities
from casn_marl.torchrl import CASNEnv
from casn_marl.world import CrowdWorld

FULL = os.environ.get("CASN_FUZZ", "ci") == "full"
#: Outcome columns of the tally; a passing run has none in the last three.
TALLY_COLUMNS = (
    "tried",
    "bad",
    "clear error",
    "clipped",
    "valid",
    "silent accept",
    "corruption",
    "crash",
)
TALLY: dict[str, Counter] = defaultdict(Counter)


def sized(ci: int, full: int):
    """Hypothesis settings of one property: ``ci`` examples by default, ``full`` with
    ``CASN_FUZZ=full`` (random there, derandomized in CI so ``make test`` repeats)."""
    return settings(
        max_examples=full if FULL else ci,
        deadline=None,
        derandomize=not FULL,
        database=None,
        suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much],
    )


def _same(a, b) -> bool:
    if isinstance(a, dict):
        return a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    if isinstance(a, tuple | list):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b))
    if isinstance(a, torch.Tensor):
        return a.shape == b.shape and a.dtype == b.dtype and torch.equal(a, b)
    return a == b


def run_case(cls: str, tag: str, call, snapshot, names, accepted_ok) -> str:
    """Run ``call`` on an input of expected class ``tag`` and tally the outcome.

    Args:
        cls: the tally row.
        tag: ``"valid"``, ``"clip"`` (documented clipping) or ``"bad"``.
        call: the call under test.
        snapshot: the state to compare before and after (must be unchanged on error).
        names: strings one of which a clear error message must contain.
        accepted_ok: ``f(result) -> str | None``, a failure description of an accepted
            call's state (non-finite, not clipped...), None when it is fine.
    """
    before = snapshot()
    detail = ""
    try:
        result = call()
    except Exception as exc:  # noqa: BLE001 - classifying every exception is the point
        message = f"{type(exc).__name__}: {exc}"
        if not _same(before, snapshot()):
            outcome, detail = "corruption", f"state changed before {message}"
        elif isinstance(exc, ValueError | RuntimeError | OSError) and any(
            n in str(exc) for n in names
        ):
            outcome = "clear error" if tag == "bad" else "crash"
            detail = f"refused a {tag} input: {message}"
        else:
            outcome, detail = "crash", f"{message} (expected one of {names} named)"
    else:
        try:
            problem = accepted_ok(result)
        except Exception as exc:  # noqa: BLE001
            problem = f"accepted, then failed later: {type(exc).__name__}: {exc}"
        if problem:
            outcome, detail = "corruption", problem
        elif tag == "bad":
            outcome, detail = "silent accept", "a bad input was accepted"
        else:
            outcome = "clipped" if tag == "clip" else "valid"
    row = TALLY[cls]
    row["tried"] += 1
    row["bad"] += tag == "bad"
    row[outcome] += 1
    assert outcome in ("clear error", "clipped", "valid"), detail
    return outcome


def _finite(*tensors) -> bool:
    return all(bool(torch.isfinite(t).all()) for t in tensors)


# -- values -------------------------------------------------------------------------------------
NON_FINITE = st.sampled_from([math.nan, math.inf, -math.inf])
JUNK = st.sampled_from(
    [None, "1", "", b"1", "nan", [], {}, {"x": 1}, (), object(), 1 + 2j, [[1, 2], [3]]]
)
HUGE = st.floats(min_value=1e3, max_value=1e308).flatmap(
    lambda v: st.sampled_from([v, -v])
)  # finite, far outside any Box


@st.composite
def velocity_values(draw):
    """A worker velocity (or holonomic robot velocity) and its class."""
    kind = draw(st.sampled_from(["small", "int", "huge", "nonfinite", "shape", "junk", "bool"]))
    if kind == "small":
        v = draw(st.lists(st.floats(-1.0, 1.0), min_size=2, max_size=2))
        return draw(st.sampled_from([v, tuple(v), np.array(v), np.array(v, np.float32)])), "ok"
    if kind == "int":
        return draw(st.lists(st.integers(-1, 1), min_size=2, max_size=2)), "ok"
    if kind == "huge":
        v = [draw(HUGE), draw(st.floats(-1e308, 1e308))]
        return draw(st.sampled_from([v, v[::-1]])), "clip"
    if kind == "nonfinite":
        v = [draw(NON_FINITE), draw(st.floats(-1, 1))]
        return draw(st.sampled_from([v, v[::-1], np.array(v, np.float32)])), "bad"
    if kind == "shape":
        n = draw(st.sampled_from([0, 1, 3, 4]))
        v = draw(st.lists(st.floats(-1, 1), min_size=n, max_size=n))
        return draw(st.sampled_from([v, [v], np.array(v)[None]])), "bad"
    if kind == "bool":
        return [draw(st.booleans()), draw(st.booleans())], "bad"
    return draw(JUNK.filter(lambda j: j is not None)), "bad"


@st.composite
def discrete_values(draw):
    kind = draw(st.sampled_from(["ok", "ok_np", "ok_float", "range", "float", "junk", "big"]))
    if kind == "ok":
        v = draw(st.integers(0, 80))
        return draw(st.sampled_from([v, [v], np.array(v), np.array([v])])), "ok"
    if kind == "ok_np":
        return draw(st.sampled_from([np.int8, np.int32, np.uint8, np.int64]))(
            draw(st.integers(0, 80))
        ), "ok"
    if kind == "ok_float":  # an integral float names the same index (documented)
        return float(draw(st.integers(0, 80))), "ok"
    if kind == "range":
        return draw(st.one_of(st.integers(max_value=-1), st.integers(81, 2**62))), "bad"
    if kind == "float":
        f = draw(st.floats(allow_nan=True, allow_infinity=True))
        return f, "ok" if (math.isfinite(f) and f.is_integer() and 0 <= f < 81) else "bad"
    if kind == "big":
        return draw(st.sampled_from([2**63, 2**70, -(2**64)])), "bad"
    return draw(st.one_of(JUNK, st.booleans(), st.just([1, 2]), st.just([[3]]))), "bad"


# -- the PettingZoo view ------------------------------------------------------------------------
_PZ: dict[str, casn_marl.CASNParallelEnv] = {}


def _pz(mode: str):
    if mode not in _PZ:
        config = {
            "discrete": {},
            "holonomic": dict(robot_action="continuous"),
            "unicycle": dict(robot_action="continuous", kinematics="unicycle"),
        }[mode]
        _PZ[mode] = casn_marl.parallel_env(n_humans=3, **config)
    return _PZ[mode]


def _pz_state(env):
    return {
        "world": env.world.state_dict(),
        "agents": list(env.agents),
        "seed": env.episode_seed,
        "history": len(env._history),
    }


def _pz_accepted(env, capped: bool):
    def check(_):
        w = env.world
        if not _finite(w.position, w.velocity, w.robot_position, w.robot_velocity):
            return "non-finite state after an accepted step"
        speed = torch.linalg.vector_norm(w.velocity, dim=-1)
        if bool((speed > w.v_pref * (1 + 1e-5) + 1e-6).any()):
            return f"worker speed {speed.max():g} above v_pref"
        if capped and float(torch.linalg.vector_norm(w.robot_velocity)) > 1.0 + 1e-5:
            return "robot speed above v_pref"
        return None

    return check


@st.composite
def pz_actions(draw):
    """An action dict for the PettingZoo view, its class and the names an error may cite."""
    mode = draw(st.sampled_from(["discrete", "holonomic", "unicycle"]))
    tags, names, actions = [], [], {}
    robot = draw(st.sampled_from(["act", "act", "act", "missing", "none"]))
    if robot == "act":
        value, tag = draw(discrete_values() if mode == "discrete" else velocity_values())
        actions["robot_0"] = value
    else:
        tag = "bad"
        if robot == "none":
            actions["robot_0"] = None
    tags.append(tag)
    if tag == "bad":
        names.append("robot_0")
    for i in draw(st.lists(st.integers(0, 2), unique=True, max_size=3)):
        if draw(st.integers(0, 5)) == 0:
            actions[f"worker_{i}"] = None  # defers to the human policy
            continue
        value, tag = draw(velocity_values())
        actions[f"worker_{i}"] = value
        tags.append(tag)
        if tag == "bad":
            names.append(f"worker_{i}")
    if draw(st.integers(0, 9)) == 0:
        unknown = draw(st.sampled_from(["worker_3", "worker_99", "robot_1", "", 3, None]))
        actions[unknown] = [0.0, 0.0]
        tags.append("bad")
        names.append(repr(unknown))
    if draw(st.integers(0, 29)) == 0:  # not a dict at all
        actions = draw(st.sampled_from([[0], "robot_0", None, 3]))
        tags, names = ["bad"], ["actions"]
    tag = "bad" if "bad" in tags else "clip" if "clip" in tags else "valid"
    return mode, actions, tag, names


@given(pz_actions(), st.integers(0, 10_000))
@sized(ci=150, full=3500)
def test_pettingzoo_step(case, seed):
    mode, actions, tag, names = case
    env = _pz(mode)
    env.reset(seed=seed)
    run_case(
        "PettingZoo step",
        tag,
        lambda: env.step(actions),
        lambda: _pz_state(env),
        names,
        _pz_accepted(env, capped=mode == "holonomic"),
    )


SEEDS = st.one_of(
    st.integers(-(2**63), 2**63 - 1).map(lambda s: (s, "valid")),
    st.integers(0, 2**31).map(lambda s: (np.int64(s), "valid")),
    st.one_of(st.integers(min_value=2**63), st.integers(max_value=-(2**63) - 1)).map(
        lambda s: (s, "bad")
    ),
    st.floats(allow_nan=True).map(lambda s: (s, "bad")),
    st.one_of(st.booleans(), JUNK.filter(lambda j: j is not None)).map(lambda s: (s, "bad")),
)


@given(SEEDS)
@sized(ci=40, full=800)
def test_pettingzoo_reset_seed(case):
    seed, tag = case
    env = _pz("discrete")
    env.reset(seed=1)

    def accepted(_):
        if env.episode_seed != int(seed):
            return f"episode_seed {env.episode_seed} != {seed}"
        return None if _finite(env.world.position) else "non-finite crowd"

    run_case(
        "PettingZoo reset",
        tag,
        lambda: env.reset(seed=seed),
        lambda: _pz_state(env),
        ["seed"],
        accepted,
    )


# -- CASNEnv ------------------------------------------------------------------------------------
B, N = 4, 3
_ENVS: dict[str, CASNEnv] = {}


def _casn(mode: str) -> CASNEnv:
    if mode not in _ENVS:
        config = {
            "discrete": {},
            "continuous": dict(robot_action="continuous", workers_as_agents=True),
            "unicycle": dict(
                robot_action="continuous",
                kinematics="unicycle",
                workers_as_agents=True,
                human_policy="social_force",
            ),
        }[mode]
        _ENVS[mode] = CASNEnv(B, n_humans=N, max_humans=N, seed=0, **config)
    return _ENVS[mode]


def _casn_state(env: CASNEnv):
    state = env.state_dict()
    return {
        "world": state["world"],
        "counter": state["episode_counter"],
        "base": state["seed_base"],
        "done": (state["terminated"], state["truncated"]),
    }


_INT = [torch.int64, torch.int32, torch.uint8, torch.int8]
_FLOAT = [torch.float32, torch.float64, torch.float16]


@st.composite
def action_tensor(draw, key: str, mode: str):
    """An action tensor for ``key``, its class and the first env whose value is bad."""
    discrete = key == "robot" and mode == "discrete"
    lead = (B, 1) if key == "robot" else (B, N)
    good_shape = (B, 1) if discrete else (*lead, 2)
    shape = draw(st.sampled_from([good_shape] * 10 + [(*lead, 1), (*lead, 3), (*lead, 2, 1), lead]))
    dtype = draw(
        st.sampled_from(
            (_INT * 3 + _FLOAT + [torch.bool, torch.complex64])
            if discrete
            else (_FLOAT * 4 + [torch.int64, torch.bool, torch.complex64])
        )
    )
    if discrete:
        base = torch.randint(
            0, 81, shape, generator=torch.Generator().manual_seed(draw(st.integers(0, 99)))
        )
    else:
        base = torch.empty(shape).uniform_(
            -1, 1, generator=torch.Generator().manual_seed(draw(st.integers(0, 99)))
        )
    value = base.to(torch.float64)
    env_index = draw(st.integers(0, B - 1))
    inject = draw(st.sampled_from(["none"] * 4 + ["range", "nonfinite", "huge", "huge"]))
    if value.numel():
        flat = value[env_index].reshape(-1)
        if inject == "range":
            flat[0] = draw(st.sampled_from([-1, 81, 255, -81, 10**6]))
        elif inject == "nonfinite":
            flat[-1] = draw(NON_FINITE)
        elif inject == "huge":
            flat[0] = draw(HUGE)
    try:
        tensor = value.to(dtype) if dtype.is_floating_point or dtype.is_complex else value.to(dtype)
    except RuntimeError:
        tensor = base.to(dtype)
    # The class follows from the tensor alone.
    as_float = tensor.to(torch.complex128).real if tensor.is_complex() else tensor.double()
    bad_env = None
    if dtype == torch.bool or dtype.is_complex:
        tag = "bad"
    elif discrete:
        ok_shape = tensor.shape[0] == B and tensor.numel() == B
        out = (as_float < 0) | (as_float >= 81)
        if dtype not in _INT or not ok_shape:
            tag = "bad"
        elif bool(out.any()):
            tag, bad_env = "bad", int(out.reshape(B, -1).any(1).nonzero()[0])
        else:
            tag = "valid"
    else:
        ok_shape = tuple(tensor.shape) == ((B, 1, 2) if key == "robot" else (B, N, 2))
        nonfinite = ~torch.isfinite(as_float)
        if not ok_shape:
            tag = "bad"
        elif bool(nonfinite.any()):
            tag, bad_env = "bad", int(nonfinite.reshape(B, -1).any(1).nonzero()[0])
        elif bool((as_float.abs() > 1).any()):
            tag = "clip"
        else:
            tag = "valid"
    return tensor, tag, bad_env


@st.composite
def casn_step_inputs(draw):
    mode = draw(st.sampled_from(["discrete", "continuous", "unicycle"]))
    entries, tags, names = {}, [], []
    keys = ["robot"] + ([] if mode == "discrete" else ["worker"])
    meta = draw(st.integers(0, 14)) == 0  # the whole TensorDict on the meta device
    if meta:
        tags.append("bad")
        names.append("expected a tensor on cpu, got meta")
    for key in keys:
        how = draw(st.sampled_from(["tensor"] * 9 + ["missing"]))
        name = f"('{key}', 'action')"
        if how == "missing":
            tags.append("bad")
            names.append(name)
            continue
        tensor, tag, bad_env = draw(action_tensor(key, mode))
        entries[key] = tensor
        tags.append(tag)
        if tag == "bad":
            names.append(name)
            if bad_env is not None:  # a bad value: the error names the env and the value
                names[-1] = f"{name}: env {bad_env}"
    tag = "bad" if "bad" in tags else "clip" if "clip" in tags else "valid"
    # The first key checked (the robot's) decides the message; any named key will do.
    return mode, entries, meta, tag, names


@given(casn_step_inputs())
@sized(ci=120, full=3000)
def test_casn_env_step(case):
    mode, entries, meta, tag, names = case
    env = _casn(mode)
    td = env.reset()

    def call():
        step = td.clone()
        for key, value in entries.items():
            step.set((key, "action"), value)
        return env.step(step.to("meta") if meta else step)

    def accepted(out):
        w = env.world
        if not _finite(w.position, w.velocity, w.robot_position, w.robot_velocity):
            return "non-finite state"
        if not _finite(out["next", "robot", "reward"]):
            return "non-finite reward"
        speed = torch.linalg.vector_norm(w.velocity, dim=-1)
        if bool((speed > w.v_pref * (1 + 1e-5) + 1e-6).any()):
            return "worker speed above v_pref"
        robot_speed = torch.linalg.vector_norm(w.robot_velocity, dim=-1)
        if bool((robot_speed > w.robot_v_pref * (1 + 1e-5) + 1e-6).any()):
            return "robot speed above v_pref"
        return None

    run_case("CASNEnv step", tag, call, lambda: _casn_state(env), names, accepted)


@st.composite
def casn_reset_inputs(draw):
    """A reset TensorDict or reset_with_seeds arguments, with their class."""
    if draw(st.booleans()):
        mask_shape = draw(st.sampled_from([(B, 1)] * 4 + [(B,), (B, 2), (B, 1, 1)]))
        mask_dtype = draw(
            st.sampled_from([torch.bool] * 4 + [torch.float32, torch.int64, torch.uint8])
        )
        values = draw(st.lists(st.sampled_from([0.0, 1.0, 0.5, math.nan]), min_size=B, max_size=B))
        mask = torch.tensor(values).reshape(B, *([1] * (len(mask_shape) - 1))).expand(mask_shape)
        mask = mask.to(mask_dtype) if mask_dtype != torch.bool else mask.nan_to_num(1.0) > 0.25
        entries = {"_reset": mask}
        tag = "valid" if (mask_dtype == torch.bool and mask_shape == (B, 1)) else "bad"
        names = ["_reset"]
        if draw(st.integers(0, 3)) == 0:
            robot = draw(
                st.sampled_from(
                    [
                        torch.ones(B, 1, 1, dtype=torch.bool),
                        torch.ones(B, 1, 1),
                        torch.ones(B, 1, 2, dtype=torch.bool),
                    ]
                )
            )
            entries[("robot", "_reset")] = robot
            if robot.dtype != torch.bool or robot.shape != (B, 1, 1):
                tag = "bad"
                names.append("('robot', '_reset')")
        if draw(st.booleans()):
            seeds = draw(
                st.sampled_from(
                    [
                        torch.arange(B) + 5,
                        torch.arange(B, dtype=torch.int32) - 7,
                        torch.full((B,), 2**62),
                        torch.arange(B).reshape(B, 1),
                        torch.full((B,), math.nan),
                        torch.arange(B).double(),
                        torch.ones(B, dtype=torch.bool),
                        torch.arange(2 * B),
                    ]
                )
            )
            entries["episode_seed"] = seeds
            if seeds.dtype not in _INT or seeds.shape not in ((B,), (B, 1)):
                tag = "bad"
                names.append("episode_seed")
        return "td", entries, tag, names
    ids_kind = draw(st.sampled_from(["none", "subset", "subset", "range", "dup", "float"]))
    if ids_kind == "none":
        env_ids, n = None, B
    elif ids_kind == "subset":
        env_ids = draw(st.lists(st.integers(0, B - 1), unique=True, min_size=1, max_size=B))
        n = len(env_ids)
    elif ids_kind == "range":
        env_ids = [draw(st.sampled_from([-1, B, -B - 1, 2**40]))]
        n = 1
    elif ids_kind == "dup":
        env_ids, n = [0, 0], 2
    else:
        env_ids, n = [0.0], 1
    seed_kind = draw(
        st.sampled_from(["ints", "ints", "tensor", "np", "float", "big", "bool", "count"])
    )
    if seed_kind == "ints":
        seeds = draw(st.lists(st.integers(-(2**63), 2**63 - 1), min_size=n, max_size=n))
    elif seed_kind == "tensor":
        seeds = torch.arange(n, dtype=draw(st.sampled_from(_INT + _FLOAT)))
    elif seed_kind == "np":
        seeds = np.arange(
            n, dtype=draw(st.sampled_from([np.int64, np.int32, np.uint64, np.float64]))
        )
    elif seed_kind == "float":
        seeds = [draw(st.floats(allow_nan=True))] * n
    elif seed_kind == "big":
        seeds = [draw(st.sampled_from([2**63, 2**64 + 3, -(2**63) - 1]))] * n
    elif seed_kind == "bool":
        seeds = [True] * n
    else:
        seeds = list(range(n + 1))
    names = []
    ok_ids = ids_kind in ("none", "subset")
    if not ok_ids:
        names.append("env_ids")
    int_seeds = (
        seed_kind == "ints"
        or (seed_kind == "tensor" and seeds.dtype in _INT)
        or (seed_kind == "np" and seeds.dtype.kind in "iu")
    )
    if not int_seeds:
        names.append("seeds")
    if seed_kind == "count" and ok_ids:
        names.append("seeds")
    tag = "valid" if ok_ids and int_seeds and seed_kind != "count" else "bad"
    return "seeds", (seeds, env_ids), tag, names


@given(casn_reset_inputs())
@sized(ci=80, full=2000)
def test_casn_env_reset(case):
    how, entries, tag, names = case
    env = _casn("discrete")
    env.reset()

    if how == "td":

        def call():
            td = TensorDict(batch_size=[B])
            for key, value in entries.items():
                td.set(key, value)
            return env.reset(td)
    else:
        seeds, env_ids = entries

        def call():
            return env.reset_with_seeds(seeds, env_ids)

    def accepted(_):
        w = env.world
        if not _finite(w.position, w.goal, w.robot_position):
            return "non-finite crowd"
        if how == "seeds":
            ids = list(range(B)) if entries[1] is None else entries[1]
            expected = torch.as_tensor(np.asarray(entries[0]).astype(np.int64)).reshape(-1)
            if w.seed[ids].tolist() != expected.tolist():
                return f"seeds {w.seed[ids].tolist()} != {expected.tolist()}"
        return None

    run_case("CASNEnv reset", tag, call, lambda: _casn_state(env), names, accepted)


CTOR_FIELDS = {
    "num_envs": (
        st.integers(1, 3),
        st.one_of(st.integers(max_value=0), st.just(2.0), st.booleans(), st.just("2"), st.none()),
    ),
    "seed": (
        st.one_of(st.none(), st.integers(-(2**63), 2**63 - 1), st.integers(0, 9).map(np.int32)),
        st.one_of(
            st.integers(min_value=2**63),
            st.integers(max_value=-(2**63) - 1),
            st.floats(allow_nan=True),
            st.booleans(),
            st.just("7"),
        ),
    ),
    "dtype": (
        st.sampled_from([torch.float32, torch.float64]),
        st.sampled_from([torch.float16, torch.int64, torch.bool, "float32", None, float]),
    ),
    "device": (
        st.sampled_from(["cpu", torch.device("cpu")]),
        st.sampled_from(["meta", "nope", 3.5, None, "cpu:x"]),
    ),
    "workers_as_agents": (st.booleans(), st.sampled_from([1, 0, "yes", None, "False"])),
    "validate_inputs": (st.booleans(), st.sampled_from([1, "no", None])),
    "curriculum": (
        st.sampled_from([None, "curricula/density_5_to_10.toml"]),
        st.sampled_from([5, 1.5, ["5"], {"stage": []}, "no_such_file.toml", "curricula"]),
    ),
    "max_humans": (st.integers(3, 6), st.sampled_from([-1, 2, 3.0, True, "5", None])),
}


@st.composite
def ctor_inputs(draw):
    kwargs = {"num_envs": 2, "n_humans": 3, "max_humans": 3}
    # The constructor's own arguments, or a CrowdConfig field passed through it.
    config_fields = sorted(set(CONFIG_FIELDS) - {"n_humans", "max_humans"})
    field = draw(st.sampled_from(sorted(CTOR_FIELDS) * 2 + config_fields))
    good, bad = CTOR_FIELDS[field] if field in CTOR_FIELDS else CONFIG_FIELDS[field]
    is_bad = draw(st.integers(0, 3)) > 0
    kwargs[field] = draw(bad if is_bad else good)
    if field == "curriculum" and kwargs[field] == "curricula/density_5_to_10.toml":
        kwargs["max_humans"] = 10  # its last stage has 10 workers
    if field == "action_frame" and kwargs[field] == "goal":
        kwargs["kinematics"] = "holonomic"
    # n_humans=3 needs max_humans >= 3; max_humans=None means "the largest count" (valid).
    if field == "max_humans" and kwargs[field] is None:
        is_bad = False
    names = [field, "n_humans"] if field == "max_humans" else [field]
    if field == "curriculum":
        names.append(str(kwargs[field]))  # a missing file or a directory is named
    return kwargs, "bad" if is_bad else "valid", names


@given(ctor_inputs())
@sized(ci=25, full=600)
def test_casn_env_constructor(case):
    kwargs, tag, names = case

    def accepted(env):
        td = env.reset()
        if env.config.robot_action == "discrete":
            td.set(("robot", "action"), torch.zeros(env.num_envs, 1, dtype=torch.int64))
        else:
            td.set(("robot", "action"), torch.zeros(env.num_envs, 1, 2))
        if env.workers_as_agents:
            td.set(("worker", "action"), torch.zeros(env.num_envs, env.config.max_humans, 2))
        out = env.step(td)
        return None if _finite(out["next", "robot", "reward"], env.world.position) else "NaN"

    run_case("CASNEnv constructor", tag, lambda: CASNEnv(**kwargs), dict, names, accepted)


# -- orca_velocities ----------------------------------------------------------------------------
ORCA_ARGS = ("positions", "velocities", "pref_velocities", "radii", "max_speeds")


@st.composite
def orca_inputs(draw):
    b, n = draw(st.integers(0, 3)), draw(st.integers(0, 4))
    gen = torch.Generator().manual_seed(draw(st.integers(0, 999)))
    dtype = draw(st.sampled_from([torch.float32, torch.float64]))
    args = {
        "positions": torch.rand(b, n, 2, generator=gen, dtype=dtype) * 6 - 3,
        "velocities": torch.rand(b, n, 2, generator=gen, dtype=dtype) - 0.5,
        "pref_velocities": torch.rand(b, n, 2, generator=gen, dtype=dtype) * 2 - 1,
        "radii": torch.rand(b, n, generator=gen, dtype=dtype) * 0.3 + 0.1,
        "max_speeds": torch.rand(b, n, generator=gen, dtype=dtype) + 0.5,
        "active": torch.rand(b, n, generator=gen) > 0.3,
    }
    scalars = {"time_step": 0.25, "neighbor_dist": 10.0, "max_neighbors": 10, "time_horizon": 5.0}
    kind = draw(st.sampled_from(["none", "value", "value", "value", "dtype", "shape", "scalar"]))
    if kind == "value" and b * n == 0:
        kind = "none"  # no slot to write
    tag, names = "valid", []
    if kind == "value":
        name = draw(st.sampled_from(ORCA_ARGS))
        bi, ni = draw(st.integers(0, b - 1)), draw(st.integers(0, n - 1))
        bad = draw(st.one_of(NON_FINITE, st.floats(-1e30, -1e-30)))
        t = args[name]
        if t.dim() == 3:
            t[bi, ni, draw(st.integers(0, 1))] = bad
        else:
            t[bi, ni] = bad
        refused = not math.isfinite(bad) or t.dim() == 2  # negative: radii, max_speeds only
        if refused and bool(args["active"][bi, ni]):
            tag, names = "bad", [name]
    elif kind == "dtype":
        name = draw(st.sampled_from(ORCA_ARGS + ("active",)))
        args[name] = args[name].to(draw(st.sampled_from([torch.float16, torch.int64, torch.bool])))
        if name == "active" and args[name].dtype == torch.bool:
            pass
        elif name == "positions" and args[name].dtype == dtype:
            pass
        else:
            tag, names = "bad", [name, "positions"]
    elif kind == "shape":
        name = draw(st.sampled_from(ORCA_ARGS + ("active",)))
        old = args[name].shape
        args[name] = args[name][..., :1] if draw(st.booleans()) else args[name][:, None]
        if args[name].shape != old:
            tag, names = "bad", [name, "positions"]
    elif kind == "scalar":
        name = draw(st.sampled_from(sorted(scalars)))
        scalars[name] = draw(
            st.one_of(NON_FINITE, st.sampled_from([0, -1, -0.5, True, "1", None, 2.5, [1]]))
        )
        value = scalars[name]
        if name == "max_neighbors":
            ok = (isinstance(value, int) and not isinstance(value, bool) and value >= 0) or (
                isinstance(value, float) and value.is_integer() and value >= 0
            )
        else:
            ok = (
                isinstance(value, int | float)
                and not isinstance(value, bool)
                and math.isfinite(value)
                and value > 0
            )
        if not ok:
            tag, names = "bad", [name]
    return args, scalars, tag, names


@given(orca_inputs())
@sized(ci=100, full=2500)
def test_orca_velocities(case):
    args, scalars, tag, names = case

    def snapshot():  # the inputs are never written (NaN compared as a number)
        return {
            k: v.nan_to_num(12345.0) if v.is_floating_point() else v.clone()
            for k, v in args.items()
        }

    def accepted(out):
        if not _finite(out):
            return "non-finite velocity"
        if out.shape != args["positions"].shape:
            return "wrong output shape"
        return None

    run_case(
        "orca_velocities",
        tag,
        lambda: orca_velocities(**args, **scalars),
        snapshot,
        names,
        accepted,
    )


# -- CrowdConfig --------------------------------------------------------------------------------
BAD_NUMBER = st.one_of(NON_FINITE, st.booleans(), JUNK)
POS = (st.floats(0.05, 0.5), st.one_of(BAD_NUMBER, st.floats(max_value=0.0)))
CONFIG_FIELDS = {
    "n_humans": (
        st.one_of(st.integers(0, 5), st.lists(st.integers(0, 5), min_size=1, max_size=3)),
        st.one_of(
            st.integers(max_value=-1),
            st.floats(),
            st.booleans(),
            st.just([]),
            st.just([3, -1]),
            st.just([2, 2.5]),
            st.just("5"),
            st.just({"min": 1}),
            st.just(None),
        ),
    ),
    "max_humans": (
        st.integers(5, 8),
        st.one_of(
            st.integers(-5, 4), st.floats(), st.booleans(), JUNK.filter(lambda j: j is not None)
        ),
    ),
    "time_step": POS,
    "time_limit": (st.floats(10, 40), st.one_of(BAD_NUMBER, st.floats(max_value=1.0))),
    "timeout_margin": (
        st.floats(0, 2),
        st.one_of(BAD_NUMBER, st.floats(max_value=-1e-9), st.floats(25, 1e9)),
    ),
    "circle_radius": (st.floats(3, 6), st.one_of(BAD_NUMBER, st.floats(max_value=0.0))),
    "square_width": (st.floats(8, 12), st.one_of(BAD_NUMBER, st.floats(max_value=0.0))),
    "robot_radius": (st.floats(0.1, 0.4), st.one_of(BAD_NUMBER, st.floats(max_value=0.0))),
    "robot_v_pref": (st.floats(0.2, 2), st.one_of(BAD_NUMBER, st.floats(max_value=0.0))),
    "human_radius": (st.floats(0.1, 0.4), st.one_of(BAD_NUMBER, st.floats(max_value=0.0))),
    "human_v_pref": (st.floats(0.2, 2), st.one_of(BAD_NUMBER, st.floats(max_value=0.0))),
    "neighbor_dist": (st.floats(1, 20), st.one_of(BAD_NUMBER, st.floats(max_value=0.0))),
    "time_horizon": (st.floats(1, 10), st.one_of(BAD_NUMBER, st.floats(max_value=0.0))),
    "orca_safety_space": (st.floats(0, 0.2), st.one_of(BAD_NUMBER, st.floats(max_value=-1e-9))),
    "uniform_zone": (st.floats(0, 0.5), st.one_of(BAD_NUMBER, st.floats(max_value=-1e-9))),
    "gamma": (
        st.floats(0.01, 1),
        st.one_of(BAD_NUMBER, st.floats(max_value=0.0), st.floats(1.0001, 1e9)),
    ),
    "success_reward": (st.floats(-10, 10), BAD_NUMBER),
    "collision_penalty": (st.floats(-10, 10), BAD_NUMBER),
    "worker_goal_reward": (st.floats(-10, 10), BAD_NUMBER),
    "max_neighbors": (
        st.integers(0, 20),
        st.one_of(st.integers(max_value=-1), st.floats(), st.booleans(), JUNK),
    ),
    "randomize_attributes": (st.booleans(), st.one_of(st.integers(0, 1), st.just("False"), JUNK)),
    "static_in_activity": (st.booleans(), st.one_of(st.integers(0, 1), st.just("True"), JUNK)),
    "humans_see_robot": (st.booleans(), st.one_of(st.integers(0, 1), st.just("False"), JUNK)),
    "observe_worker_type": (st.booleans(), st.one_of(st.floats(), st.just("yes"), JUNK)),
    "scenario": (
        st.sampled_from(["circle_crossing", "square_crossing"]),
        st.one_of(st.text(max_size=5), st.integers(), JUNK),
    ),
    "reward": (
        st.sampled_from(["casn", "uniform"]),
        st.one_of(st.text(max_size=5).filter(lambda t: t not in ("casn", "uniform")), JUNK),
    ),
    "aggregation": (st.sampled_from(["worst", "sum"]), st.one_of(st.just("max"), JUNK)),
    "kinematics": (st.sampled_from(["holonomic", "unicycle"]), st.one_of(st.just("diff"), JUNK)),
    "robot_action": (st.sampled_from(["discrete", "continuous"]), st.one_of(st.just("box"), JUNK)),
    "action_frame": (st.sampled_from(["world", "goal"]), st.one_of(st.just("robot"), JUNK)),
    "zones": (
        st.one_of(st.floats(0, 0.5), st.lists(st.floats(0, 0.5), min_size=3, max_size=3)),
        st.one_of(
            BAD_NUMBER,
            st.floats(max_value=-1e-9),
            st.lists(st.floats(0, 1), min_size=0, max_size=2),
            st.lists(st.one_of(NON_FINITE, st.floats(max_value=-1e-9)), min_size=3, max_size=3),
        ),
    ),
    "type_mix": (
        st.sampled_from([(1, 0, 0), (0.2, 0.3, 0.5), [0.5, 0.5, 0.0], np.array([0.25, 0.25, 0.5])]),
        st.one_of(
            BAD_NUMBER,
            st.lists(st.floats(0, 1), min_size=3, max_size=3).filter(
                lambda p: abs(sum(p) - 1) > 1e-5
            ),
            st.just((math.nan, 0.5, 0.5)),
            st.just((-0.5, 1.0, 0.5)),
            st.just((0.5, 0.5)),
        ),
    ),
    "discomfort_factor": (
        st.one_of(st.floats(0, 2), st.lists(st.floats(0, 2), min_size=3, max_size=3)),
        st.one_of(BAD_NUMBER, st.floats(max_value=-1e-9), st.just((0.5, math.nan, 0.5))),
    ),
    "robot_start": (
        st.tuples(st.floats(-1, 1), st.floats(-5, -4)),
        st.one_of(
            BAD_NUMBER,
            st.tuples(NON_FINITE, st.floats(-4, 4)),
            st.lists(st.floats(-4, 4), max_size=1),
            st.just([0.0, -4.0, 1.0]),
            st.just("ab"),
        ),
    ),
    "robot_goal": (
        st.tuples(st.floats(-1, 1), st.floats(4, 5)),
        st.one_of(BAD_NUMBER, st.tuples(st.floats(-4, 4), NON_FINITE), st.just([True, 4.0])),
    ),
}


@st.composite
def config_inputs(draw):
    field = draw(st.sampled_from(sorted(CONFIG_FIELDS) + ["unknown"]))
    if field == "unknown":
        name = draw(st.sampled_from(["n_worker", "seed", "extra", "dt", "humans"]))
        return {name: 1}, "bad", ["unknown config field"]
    good, bad = CONFIG_FIELDS[field]
    is_bad = draw(st.integers(0, 3)) > 0
    kwargs = {field: draw(bad if is_bad else good)}
    names = [field]
    if field == "timeout_margin" and not is_bad:
        kwargs["time_limit"] = 25.0
    if field == "time_limit" and not is_bad:
        kwargs["timeout_margin"] = 1.0
    if field == "action_frame" and kwargs[field] == "goal":
        kwargs["kinematics"] = "holonomic"
    if field == "max_humans":
        names.append("n_humans")  # "n_humans: 5 exceeds max_humans=3"
    return kwargs, "bad" if is_bad else "valid", names


@given(config_inputs())
@sized(ci=120, full=2500)
def test_crowd_config(case):
    kwargs, tag, names = case

    def accepted(cfg):
        # A config that validates must also reset and step: nothing fails later.
        world = CrowdWorld(cfg, batch_size=2)
        world.reset([0, 1])
        action = (
            torch.zeros(2, dtype=torch.int64)
            if cfg.robot_action == "discrete"
            else torch.full((2, 2), 0.5)
        )
        result = world.step(action)
        if not _finite(result.reward, world.position, world.robot_position):
            return "non-finite reward or state after reset and step"
        return None

    run_case("CrowdConfig", tag, lambda: CrowdConfig.from_kwargs(**kwargs), dict, names, accepted)


# -- curricula ----------------------------------------------------------------------------------
STAGE_FIELDS = {
    "n_humans": (
        st.one_of(
            st.integers(0, 10),
            st.lists(st.integers(0, 10), min_size=1, max_size=4),
            st.tuples(st.integers(0, 5), st.integers(5, 10)).map(
                lambda t: {"min": t[0], "max": t[1]}
            ),
            st.lists(st.integers(0, 10), min_size=2, max_size=2, unique=True).map(
                lambda c: {"counts": c, "weights": [0.3, 0.7]}
            ),
        ),
        st.one_of(
            st.integers(11, 2**62),
            st.integers(max_value=-1),
            st.booleans(),
            st.floats(),
            st.just([]),
            st.just([5, True]),
            st.integers(11, 10**15).map(lambda m: {"min": 0, "max": m}),
            st.integers(1, 10**15).map(lambda m: {"min": -m, "max": 3}),
            st.just({"min": 7, "max": 5}),
            st.just({"min": 1.5, "max": 5}),
            st.just({"min": 1}),
            st.just({"counts": [5, 6], "weights": [math.nan, 1.0]}),
            st.just({"counts": [5, 6], "weights": [-1.0, 2.0]}),
            st.just({"counts": [5, 6], "weights": [0.0, 0.0]}),
            st.just({"counts": [5, 6], "weights": [1.0]}),
            st.just("5"),
        ),
    ),
    "type_mix": (
        st.sampled_from([{"normal": 1.0}, [0.2, 0.3, 0.5], {"normal": 0.5, "in_activity": 0.5}]),
        st.sampled_from(
            [
                {"walker": 1.0},
                [0.5, 0.5],
                [math.nan, 0.5, 0.5],
                [-1.0, 1.0, 1.0],
                [0.2, 0.2, 0.2],
                "x",
                1.0,
            ]
        ),
    ),
    "scenario": (
        st.sampled_from(["circle_crossing", "square_crossing"]),
        st.sampled_from(["x", 1, ["circle_crossing"]]),
    ),
    "window": (
        st.integers(1, 1000),
        st.one_of(st.integers(max_value=0), st.floats(), st.booleans(), st.just("5")),
    ),
    "min_frames": (
        st.integers(0, 10**6),
        st.one_of(st.integers(max_value=-1), st.floats(), st.booleans()),
    ),
    "replay": (
        st.floats(0, 0.99),
        st.one_of(
            NON_FINITE, st.floats(1, 1e9), st.floats(max_value=-1e-9), st.booleans(), st.just("0.2")
        ),
    ),
    "promote": (
        st.sampled_from(
            [{"success_rate": ">= 0.9"}, {"collision_rate": "<= 0.05", "timeout_rate": "< 1"}]
        ),
        st.sampled_from(
            [
                {"success": ">= 0.9"},
                {"success_rate": "0.9"},
                {"success_rate": ">= x"},
                {"success_rate": 0.9},
                "fast",
                [1],
            ]
        ),
    ),
    "unknown": (st.nothing(), st.sampled_from(["humans", "n_human", "seed"])),
}


@st.composite
def curriculum_inputs(draw):
    stage = {"n_humans": 5}
    field = draw(st.sampled_from(sorted(STAGE_FIELDS)))
    good, bad = STAGE_FIELDS[field]
    is_bad = field == "unknown" or draw(st.integers(0, 3)) > 0
    value = draw(bad if is_bad else good)
    if field == "unknown":
        stage[value] = 1
    else:
        stage[field] = value
    data = {"name": "fuzz", "stage": [stage]}
    if draw(st.integers(0, 4)) == 0:  # a first stage that ends by frames
        data["stage"].insert(0, {"n_humans": 5, "max_frames": 1000})
    return data, "bad" if is_bad else "valid", [field if field != "unknown" else value]


@given(curriculum_inputs())
@sized(ci=120, full=2500)
def test_curriculum(case):
    data, tag, names = case
    start = [0.0]

    def call():
        start[0] = time.perf_counter()
        try:
            return DensityCurriculum.from_dict(data, max_humans=10, source="fuzz.toml")
        finally:
            elapsed = time.perf_counter() - start[0]
            assert elapsed < 2.0, f"parsing took {elapsed:.1f} s"

    def accepted(cur):
        counts, _, _ = cur.draw(torch.arange(64))
        allowed = set(cur.current.counts)
        return None if set(counts.tolist()) <= allowed else "drew a count outside the stage"

    run_case("curriculum", tag, call, dict, names, accepted)


@pytest.mark.skipif(not FULL, reason="the size check of the full run")
def test_zz_full_run_tried_over_10000_bad_inputs():
    assert sum(row["bad"] for row in TALLY.values()) >= 10_000, dict(TALLY)
