"""Property-based bad input, second attack (issue 38): crowd files, crowd dicts through the
world and the views, env kwargs and trainer configs, with values that overflow float32.

Every generated input carries its expected class computed from the input alone and the
documented ranges (``casn_marl.config.LIMITS``, ``casn_marl.scenarios.MAX_CROWDS``,
``casn_marl.evaluation.MAX_CROWD_FILE_BYTES``, the trainer files' bounds): it is valid (and
its state stays finite), or it raises a clear error naming the field, the file or the
option, with the state unchanged. The outcomes join the tally of
``tests/inputs/test_bad_inputs.py`` (printed by ``conftest.py``); ``CASN_FUZZ=full`` runs
the full sizes.
"""

from __future__ import annotations

import contextlib
import io
import json
import math

import torch
from hypothesis import given
from hypothesis import strategies as st
from test_bad_inputs import NON_FINITE, _finite, run_case, sized

from casn_marl.config import LIMITS
from casn_marl.evaluation import MAX_CROWD_FILE_BYTES, load_crowds
from casn_marl.scenarios import MAX_CROWDS, TYPE_NAMES
from casn_marl.torchrl import CASNEnv
from casn_marl.world import CrowdWorld

FAST = "linear"  # a cheap human policy: these properties are about input, not motion
TOP = LIMITS["coordinate"]
#: Finite numbers past every range, most past float32 (3.4e38) or past a float at all.
OVERFLOW = st.sampled_from([2e19, 3.5e38, 1e39, 1e308, -1e39, 10**40, 10**400, -(10**400)])


# -- crowds -------------------------------------------------------------------------------------
COORD = st.one_of(
    st.floats(-TOP, TOP), st.sampled_from([TOP, -TOP, 0, 3]), st.integers(-int(TOP), int(TOP))
)
BAD_COORD = st.one_of(
    OVERFLOW,
    NON_FINITE,
    st.floats(TOP * 1.000001, 1e300),
    st.sampled_from([True, "1", None, [1.0]]),
)
POSITIVE_OK = {"v_pref": LIMITS["speed"], "radius": LIMITS["radius"]}


def _size(name: str):
    return st.one_of(st.floats(1e-3, POSITIVE_OK[name]), st.just(POSITIVE_OK[name]))


def _bad_size(name: str):
    return st.one_of(
        OVERFLOW,
        NON_FINITE,
        st.floats(max_value=0.0),
        st.floats(POSITIVE_OK[name] * 1.000001, 1e300),
        st.sampled_from([True, "1", None, [1.0]]),
    )


@st.composite
def _agent(draw, robot: bool):
    agent = {"position": [draw(COORD), draw(COORD)], "goal": [draw(COORD), draw(COORD)]}
    for name in ("v_pref", "radius"):
        if draw(st.booleans()):
            agent[name] = draw(_size(name))
    if not robot and draw(st.booleans()):
        agent["type"] = draw(st.sampled_from([*TYPE_NAMES, None]))  # None: drawn as if absent
    return agent


MUTATIONS = [
    "none",
    "none",
    "none",
    "coordinate",
    "coordinate",
    "shape",
    "size",
    "size",
    "type",
    "workers",
    "too_many",
    "missing",
    "unknown",
    "not_dict",
    "top",
]


@st.composite
def crowd_cases(draw, max_crowds: int, max_workers: int, limit: int):
    """``(crowds, tag, names)``: up to ``max_crowds`` crowds of up to ``max_workers``
    workers, with at most one bad field; ``limit`` is the workers a crowd may hold."""
    crowds = [
        {
            "robot": draw(_agent(True)),
            "workers": [draw(_agent(False)) for _ in range(draw(st.integers(0, max_workers)))],
        }
        for _ in range(draw(st.integers(1, max_crowds)))
    ]
    kind = draw(st.sampled_from(MUTATIONS))
    c = draw(st.integers(0, len(crowds) - 1))
    crowd = crowds[c]
    rows = crowd["workers"]
    i = draw(st.integers(0, len(rows) - 1)) if rows else None
    agent, at = (
        (crowd["robot"], f"crowds[{c}].robot")
        if i is None or draw(st.booleans())
        else (
            rows[i],
            f"crowds[{c}].workers[{i}]",
        )
    )
    if kind == "none":
        return crowds, "valid", []
    if kind == "coordinate":
        name = draw(st.sampled_from(["position", "goal"]))
        agent[name][draw(st.integers(0, 1))] = draw(BAD_COORD)
        return crowds, "bad", [f"{at}.{name}"]
    if kind == "shape":
        name = draw(st.sampled_from(["position", "goal"]))
        agent[name] = draw(st.sampled_from([[1.0], [1.0, 2.0, 3.0], [], 1.0, "ab", {"x": 1}]))
        return crowds, "bad", [f"{at}.{name}"]
    if kind == "size":
        name = draw(st.sampled_from(["v_pref", "radius"]))
        agent[name] = draw(_bad_size(name))
        return crowds, "bad", [f"{at}.{name}"]
    if kind == "type":
        if at.endswith(".robot"):
            agent["type"] = "normal"
            return crowds, "bad", [f"{at}: unknown field"]
        agent["type"] = draw(st.sampled_from(["boss", "Normal", 0, 2.0, ["normal"], True]))
        return crowds, "bad", [f"{at}.type"]
    if kind == "workers":
        crowd["workers"] = draw(st.sampled_from([5, None, "abc", {"a": 1}, 2.5, True]))
        return crowds, "bad", [f"crowds[{c}].workers"]
    if kind == "too_many":
        crowd["workers"] = [{"position": [0.0, 0.0], "goal": [1.0, 1.0]}] * (limit + 1)
        return crowds, "bad", [f"crowds[{c}].workers: {limit + 1} workers"]
    if kind == "missing":
        if draw(st.booleans()):
            del crowd[draw(st.sampled_from(["robot", "workers"]))]
            return crowds, "bad", [f"crowds[{c}]"]
        del agent[draw(st.sampled_from(["position", "goal"]))]
        return crowds, "bad", [f"{at}: missing"]
    if kind == "unknown":
        agent[draw(st.sampled_from(["colour", "pos", "velocity"]))] = 1
        return crowds, "bad", [f"{at}: unknown field"]
    if kind == "not_dict":
        value = draw(st.sampled_from([5, None, [1, 2], "crowd", 1.5]))
        if i is not None and draw(st.booleans()):
            rows[i] = value
            return crowds, "bad", [f"crowds[{c}].workers[{i}]"]
        crowds[c] = value
        return crowds, "bad", [f"crowds[{c}]"]
    return draw(st.sampled_from([{"crowds": crowds}, 5, None, "crowds"])), "bad", ["crowds"]


def _world_state(world):
    return {k: v.clone() for k, v in world.state_dict().items() if torch.is_tensor(v)}


def _finite_world(world):
    w = world
    if not _finite(w.position, w.velocity, w.goal, w.robot_position, w.robot_goal):
        return "non-finite state"
    return None


def _then_step(world, discrete: bool = True):
    """An accepted crowd must also step to a finite state and reward."""
    action = torch.zeros(world.batch_size, dtype=torch.int64)
    result = world.step(action if discrete else action[:, None].expand(-1, 2).to(world.dtype))
    if not _finite(result.reward):
        return "non-finite reward"
    return _finite_world(world)


# -- crowd files -------------------------------------------------------------------------------
FILE_KINDS = ["crowds"] * 8 + ["utf8", "deep", "truncated", "digits", "empty", "many", "big"]


@st.composite
def crowd_files(draw):
    """``(bytes or None, how, tag, names)`` of a crowd file; ``None`` with ``how="big"`` is
    a sparse file past the size limit, ``how="dir"`` a directory."""
    kind = draw(st.sampled_from(FILE_KINDS + ["dir"]))
    if kind == "crowds":
        crowds, tag, names = draw(crowd_cases(3, 3, LIMITS["humans"]))
        if tag == "valid" and draw(st.integers(0, 9)) == 0:
            return json.dumps(crowds, indent=1).encode(), "crowds", "valid", []
        if names == ["crowds"]:  # not a list at all
            names = ["expected a non-empty JSON list"]
        return json.dumps(crowds).encode(), "crowds", tag, names
    crowds, _, _ = draw(crowd_cases(1, 2, LIMITS["humans"]).filter(lambda c: c[1] == "valid"))
    text = json.dumps(crowds).encode()
    if kind == "utf8":
        at = draw(st.integers(0, len(text)))
        return (
            text[:at] + draw(st.sampled_from([b"\xff", b"\xc3", b"\xed\xa0\x80"])) + text[at:],
            kind,
            "bad",
            ["not UTF-8", "not JSON"],
        )
    if kind == "deep":  # the bytes are built in the test (a failure prints the case)
        return draw(st.sampled_from([10_000, 100_000])), kind, "bad", ["nested too deeply"]
    if kind == "truncated":
        return text[: draw(st.integers(0, len(text) - 1))], kind, "bad", ["not JSON", "expected"]
    if kind == "digits":
        return draw(st.integers(4301, 20_000)), kind, "bad", ["not JSON"]
    if kind == "empty":
        return draw(st.sampled_from([b"[]", b"{}", b"null", b'"x"'])), kind, "bad", ["expected"]
    if kind == "many":
        return crowds[0], kind, "bad", [f"{MAX_CROWDS + 1} crowds, above the limit"]
    return None, kind, "bad", ["bytes, above the limit", "not a regular file"]


@given(crowd_files())
@sized(ci=60, full=1500)
def test_crowd_files(tmp_path_factory, case):
    data, how, tag, names = case
    folder = tmp_path_factory.mktemp("crowds")
    path = folder / "crowds.json"
    if how == "dir":
        path.mkdir()
    elif how == "big":
        with open(path, "wb") as f:
            f.truncate(MAX_CROWD_FILE_BYTES + 1)
    elif how == "deep":
        path.write_bytes(b"[" * data + b"]" * data)
    elif how == "digits":
        path.write_bytes(b"[" + b"7" * data + b"]")
    elif how == "many":
        path.write_text(json.dumps([data] * (MAX_CROWDS + 1)))
    else:
        path.write_bytes(data)

    def call():
        try:
            return load_crowds(path)
        except ValueError as exc:  # every refusal names the file
            if not str(exc).startswith(f"{path}: "):
                raise TypeError(f"an error without the file's name: {exc}") from None
            raise

    def accepted(crowds):
        sizes = [len(c["workers"]) for c in crowds]
        world = CrowdWorld(
            batch_size=len(crowds), n_humans=0, max_humans=max(sizes), human_policy=FAST
        )
        world.reset_with_crowds(crowds, list(range(len(crowds))))
        return _then_step(world)

    snapshot = (lambda: None) if how in ("dir", "big") else path.read_bytes
    run_case("crowd files", tag, call, snapshot, names or [str(path)], accepted)


# -- crowd dicts through the world and the views -----------------------------------------------
CROWD_B, CROWD_N = 3, 3
_VIEWS: dict = {}


def _views():
    if not _VIEWS:
        import casn_marl

        slots = dict(n_humans=CROWD_N, max_humans=CROWD_N, human_policy=FAST)
        world = CrowdWorld(batch_size=CROWD_B, **slots)
        world.reset(list(range(CROWD_B)))
        env = CASNEnv(CROWD_B, seed=0, **slots)
        env.reset()
        pz = casn_marl.parallel_env(**slots)
        pz.reset(seed=0)
        _VIEWS.update(world=world, env=env, pz=pz)
    return _VIEWS


VIEW_CASES = st.sampled_from(["world", "env", "pz"]).flatmap(
    lambda v: st.tuples(st.just(v), crowd_cases(1 if v == "pz" else CROWD_B, CROWD_N, CROWD_N))
)


@given(VIEW_CASES)
@sized(ci=90, full=2500)
def test_crowd_dicts(case):
    view, (crowds, tag, names) = case
    views = _views()
    names = names or ["crowds"]
    if view == "pz":  # one crowd, in reset's options: None there plays a sampled crowd
        pz = views["pz"]
        world = pz.world
        crowd = crowds[0] if isinstance(crowds, list) else crowds
        if crowd is None:
            tag = "valid"
        elif names == ["crowds"]:
            names = ["crowds[0]"]  # the view wraps its one crowd in a list
        call = lambda: pz.reset(seed=7, options={"crowd": crowd})
        snapshot = lambda: {**_world_state(world), "seed": pz.episode_seed}
    else:
        target = views[view]
        world = target if view == "world" else target.world
        ids = list(range(len(crowds))) if isinstance(crowds, list) else [0]
        if view == "world":
            call = lambda: world.reset_with_crowds(crowds, ids, ids)
            snapshot = lambda: _world_state(world)
        else:
            call = lambda: target.reset_with_crowds(crowds, env_ids=ids, seeds=ids)
            snapshot = lambda: {
                **_world_state(world),
                "counter": target.state_dict()["episode_counter"].clone(),
            }
    run_case(f"crowd dicts ({view})", tag, call, snapshot, names, lambda _: _then_step(world))


# -- env kwargs ---------------------------------------------------------------------------------
def _real(low, high, open_low=True):
    """A strategy of valid values in ``(low, high]`` (``[low, high]``) and one of bad ones."""
    good = st.one_of(
        st.floats(low, high, exclude_min=open_low), st.just(high), st.just(float(high) * 0.5)
    )
    bad = st.one_of(
        OVERFLOW,
        NON_FINITE,
        st.floats(high * 1.000001 + 1e-9, 1e300),
        st.floats(max_value=low, exclude_max=not open_low) if low is not None else st.nothing(),
        st.sampled_from([True, "1", None, [1.0]]),
    )
    return good, bad


_R = LIMITS["reward"]
#: CASNEnv kwargs with their valid values (feasible crowds of 3 workers) and bad ones.
ENV_FIELDS = {
    "time_step": _real(LIMITS["time_step"][0], LIMITS["time_step"][1], open_low=False),
    "time_limit": (
        st.floats(1.5, LIMITS["time"]),
        st.one_of(_real(0, LIMITS["time"])[1], st.floats(1e-3, 1.0)),  # <= the 1 s margin
    ),
    "timeout_margin": (st.floats(0, 24), st.one_of(OVERFLOW, NON_FINITE, st.floats(25, 1e300))),
    "circle_radius": (st.floats(3, LIMITS["size"]), _real(0, LIMITS["size"])[1]),
    "square_width": (st.floats(8, LIMITS["size"]), _real(0, LIMITS["size"])[1]),
    "robot_radius": (st.floats(0.05, 0.4), _real(0, LIMITS["radius"])[1]),
    "human_radius": (st.floats(0.05, 0.4), _real(0, LIMITS["radius"])[1]),
    "robot_v_pref": _real(0, LIMITS["speed"]),
    "human_v_pref": _real(0, LIMITS["speed"]),
    "neighbor_dist": _real(0, LIMITS["size"]),
    "time_horizon": _real(0, LIMITS["time"]),
    "orca_safety_space": (st.floats(0, 0.5), _real(0, LIMITS["radius"], open_low=False)[1]),
    "uniform_zone": _real(0, LIMITS["radius"], open_low=False),
    "success_reward": (st.floats(-_R, _R), st.one_of(OVERFLOW, NON_FINITE, st.floats(_R * 1.01))),
    "collision_penalty": (st.floats(-_R, _R), st.one_of(OVERFLOW, NON_FINITE)),
    "worker_goal_reward": (
        st.floats(-_R, _R),
        st.one_of(OVERFLOW, st.floats(max_value=-_R * 1.01)),
    ),
    "discomfort_factor": (
        st.one_of(st.floats(0, _R), st.lists(st.floats(0, _R), min_size=3, max_size=3)),
        st.one_of(OVERFLOW, st.tuples(st.just(0.5), OVERFLOW, st.just(0.5))),
    ),
    "zones": (
        st.one_of(st.floats(0, LIMITS["radius"]), st.just((0.2, LIMITS["radius"], 0.4))),
        st.one_of(OVERFLOW, st.tuples(OVERFLOW, st.just(0.3), st.just(0.4))),
    ),
    "robot_start": (
        st.tuples(st.floats(-TOP, TOP), st.floats(-TOP, TOP)),
        st.one_of(st.tuples(OVERFLOW, st.just(0.0)), st.tuples(st.just(0.0), BAD_COORD)),
    ),
    "robot_goal": (
        st.tuples(st.sampled_from([TOP, -TOP, 4.0]), st.floats(-TOP, TOP)),
        st.tuples(BAD_COORD, st.just(4.0)),
    ),
    "max_humans": (
        st.integers(3, 8),
        st.one_of(st.integers(LIMITS["humans"] + 1, 10**400), OVERFLOW, st.just(1e39)),
    ),
    "max_neighbors": (
        st.integers(0, LIMITS["neighbors"]),
        st.one_of(st.integers(LIMITS["neighbors"] + 1, 10**400), st.just(1e39)),
    ),
    "num_envs": (
        st.integers(1, 3),
        st.one_of(st.integers(LIMITS["envs"] + 1, 10**30), st.just(10**9), st.just(1e39)),
    ),
    "max_steps": (st.integers(2, 200), st.one_of(st.integers(max_value=1), st.just(1e39))),
    "device": (
        st.just("cpu"),
        st.sampled_from([f"cuda:{torch.cuda.device_count() + 3}", "tpu", "", "meta", 3]),
    ),
}


@st.composite
def env_kwargs(draw):
    field = draw(st.sampled_from(sorted(ENV_FIELDS)))
    good, bad = ENV_FIELDS[field]
    is_bad = draw(st.integers(0, 2)) > 0
    value = draw(bad if is_bad else good)
    kwargs = {"num_envs": 2, "n_humans": 3, field: value}
    names = [f"{field}:"]
    if field == "max_humans":
        names.append("n_humans:")
    if field in ("time_limit", "time_step") and is_bad:
        names.append("timeout_margin:")  # a time_limit under the margin names both
    return kwargs, "bad" if is_bad else "valid", names


@given(env_kwargs())
@sized(ci=30, full=1500)
def test_env_kwargs(case):
    kwargs, tag, names = case

    def accepted(env):
        td = env.reset()
        out = env.step(td.set(("robot", "action"), torch.zeros(env.num_envs, 1, dtype=torch.int64)))
        if not _finite(out["next", "robot", "reward"]):
            return "non-finite reward"
        floats = [v for v in out["next"].values(True, True) if v.is_floating_point()]
        if not _finite(*floats):
            return "non-finite observation or info"
        return _finite_world(env.world)

    run_case("env kwargs", tag, lambda: CASNEnv(human_policy=FAST, **kwargs), dict, names, accepted)


@given(
    st.floats(LIMITS["time_step"][0], 1.0),
    st.floats(2.0, LIMITS["time"]),
)
@sized(ci=20, full=400)
def test_env_episode_length(time_step, time_limit):
    steps = math.ceil((time_limit - 1.0) / time_step - 1e-9) + 1
    tag = "bad" if steps > LIMITS["steps"] else "valid"
    run_case(
        "env kwargs",
        tag,
        lambda: CASNEnv(2, n_humans=1, time_step=time_step, time_limit=time_limit),
        dict,
        ["time_step:"],
        lambda env: None if env.config.max_steps == steps else "wrong max_steps",
    )


# -- trainer configs ----------------------------------------------------------------------------
REGISTERED = ("constant_velocity", "linear", "orca", "rvo2", "social_force", "static")
_NOT_INT = st.sampled_from(["5", 2.5, True, None, [1], {"a": 1}])
_BIG_INT = st.one_of(st.integers(10**13, 10**400), st.just(2**63))
#: (learner, dotted key, valid values, bad values). The bounds are the documented ones.
TRAINER_FIELDS = [
    ("ppo", "episodes", st.integers(1, 10**6), st.one_of(_BIG_INT, _NOT_INT, st.integers(-5, 0))),
    (
        "ppo",
        "frames",
        st.integers(1, 10**9),
        st.one_of(st.integers(2**50 + 1, 10**400), _NOT_INT.filter(lambda v: v is not None)),
    ),  # None: no frame budget
    ("ppo", "gamma", st.floats(0.01, 1), st.one_of(OVERFLOW, NON_FINITE, st.floats(1.0001, 1e9))),
    ("ppo", "imitation.episodes", st.integers(0, 3000), st.one_of(_BIG_INT, st.just(100_001))),
    ("ppo", "imitation.batch_size", st.integers(1, 1000), st.one_of(_BIG_INT, _NOT_INT)),
    ("ppo", "eval.episodes", st.integers(0, 1000), st.one_of(_BIG_INT, st.integers(max_value=-1))),
    (
        "ppo",
        "eval.n_humans",
        st.lists(st.integers(0, 20), max_size=3),
        st.one_of(
            st.lists(st.integers(LIMITS["humans"] + 1, 10**400), min_size=1, max_size=2),
            st.just([5, -1]),
            st.just(5),
            st.just([1e39]),
        ),
    ),
    ("ppo", "collector.num_envs", st.integers(1, 4096), st.one_of(_BIG_INT, _NOT_INT)),
    ("ppo", "collector.frames_per_batch", st.integers(1, 10**5), _BIG_INT),
    ("ppo", "collector.device", st.just("cpu"), st.sampled_from(["cuda:99", "nope", 3, ""])),
    ("ppo", "optim.minibatch_size", st.integers(1, 10**5), _BIG_INT),
    ("ppo", "optim.epochs", st.integers(1, 10), _BIG_INT),
    ("ppo", "optim.lr", st.floats(1e-6, 1), st.one_of(NON_FINITE, st.floats(max_value=0.0))),
    ("trpo", "optim.value_minibatch_size", st.integers(1, 10**5), _BIG_INT),
    ("trpo", "loss.cg_iters", st.integers(1, 50), _BIG_INT),
    ("value", "optim.buffer_size", st.integers(1024, 10**6), _BIG_INT),  # >= its batch_size
    ("value", "optim.batch_size", st.integers(1, 10**4), _BIG_INT),
    ("ppo", "env.n_humans", st.integers(0, 10), st.one_of(_BIG_INT, st.integers(11, 10**6))),
    ("ppo", "env.max_humans", st.integers(10, 64), st.one_of(_BIG_INT, st.just(1025))),
    (
        "ppo",
        "env.curriculum",
        st.sampled_from(["none", "curricula/fixed_5.toml", None]),
        st.sampled_from([2.5, True, [1], {"a": 1}, 5]),
    ),
    (
        "ppo",
        "env.human_policy",
        st.sampled_from(["orca", "linear"]),
        st.one_of(_NOT_INT, st.text(max_size=8).filter(lambda t: t not in REGISTERED)),
    ),
    ("ppo", "learner", st.just("ppo"), st.sampled_from([[1], {"a": 1}, 5, "PPO", None])),
    ("ppo", "algo", st.sampled_from(["casn-ppo", "ppo"]), st.sampled_from([["x"], 5, "x"])),
]
#: env.world fields (CrowdConfig's): valid, bad.
for _name in ("time_step", "time_horizon", "neighbor_dist", "human_v_pref", "robot_v_pref"):
    TRAINER_FIELDS.append(("ppo", f"env.world.{_name}", ENV_FIELDS[_name][0], ENV_FIELDS[_name][1]))
for _name in ("circle_radius", "robot_goal", "zones", "success_reward"):
    _good, _bad = ENV_FIELDS[_name]
    TRAINER_FIELDS.append(
        (
            "ppo",
            f"env.world.{_name}",
            _good.map(lambda v: list(v) if isinstance(v, tuple) else v),
            _bad,
        )
    )
TRAINER_FIELDS.append(
    ("ppo", "env.world.n_humans", st.nothing(), st.integers(0, 10))  # set by env.n_humans
)
TRAINER_FIELDS.append(("ppo", "env.world.walls", st.nothing(), st.integers(0, 3)))


def _toml_safe(value) -> bool:
    """TOML holds ints in int64 and no None: --set reads such values as strings."""
    if isinstance(value, bool):
        return True
    if isinstance(value, int):
        return -(2**63) <= value < 2**63
    if isinstance(value, float):
        return True
    if isinstance(value, list | tuple):
        return all(_toml_safe(v) for v in value)
    return isinstance(value, str | dict)


@st.composite
def trainer_cases(draw):
    learner, key, good, bad = draw(st.sampled_from(TRAINER_FIELDS))
    is_bad = good.is_empty or draw(st.integers(0, 2)) > 0
    value = draw(bad if is_bad else good)
    overrides = {key: value}
    if key == "env.max_humans":
        overrides["env.n_humans"] = 5
    if key == "env.n_humans" and not is_bad:
        overrides["env.max_humans"] = 10
    if key in ("env.n_humans", "env.max_humans") or key.startswith("env.world"):
        overrides.setdefault("env.curriculum", "none")
    if key == "learner" and not is_bad:
        overrides["algo"] = ""
    names = [f"{key}:"]
    if key == "env.world.n_humans":
        names = ["env.world.n_humans: set by env.n_humans"]
    elif key == "env.world.walls":
        names = ["unknown config field"]
    elif key == "env.max_humans":
        names.append("env.n_humans:")
    elif key == "env.world.time_step":
        names.append("env.world.timeout_margin:")
    elif key == "learner":
        names.append("configures the 'ppo' learner, not")
    how = "cli" if is_bad and _toml_safe(value) and draw(st.integers(0, 3)) == 0 else "load"
    return learner, overrides, "bad" if is_bad else "valid", names, how


def _dotted(cfg, key):
    node = cfg
    for part in key.split("."):
        node = node[part] if isinstance(node, dict) else getattr(node, part)
    return node


@given(trainer_cases())
@sized(ci=90, full=2500)
def test_trainer_configs(tmp_path_factory, case):
    from casn_marl.cli import main
    from casn_marl.training.loading import load_config

    learner, overrides, tag, names, how = case
    source = f"trainers/{learner}.toml"
    out = tmp_path_factory.mktemp("runs") / "run"

    if how == "load":
        call = lambda: load_config(source, overrides)
    else:

        def call():
            # One episode and no evaluation, should a bad value slip through.
            argv = ["train", "--config", source, "--out", str(out), "--quiet", "--episodes", "1"]
            argv += ["--eval-episodes", "0", "--imitation-episodes", "0", "--num-envs", "2"]
            argv += ["--set", "collector.frames_per_batch=64"]
            for k, v in overrides.items():
                argv += [
                    "--set",
                    f"{k}={json.dumps(v) if not isinstance(v, bool) else str(v).lower()}",
                ]
            err = io.StringIO()
            with contextlib.redirect_stderr(err):
                code = main(argv)
            text = err.getvalue()
            if code == 2 and len(text.strip().splitlines()) == 1 and not out.exists():
                raise ValueError(text)
            raise AssertionError(f"exit {code}, run directory {out.exists()}: {text}")

    def accepted(cfg):
        key, value = next(iter(overrides.items()))
        got = _dotted(cfg, key)
        if key in ("learner", "algo"):
            return None
        if key == "env.curriculum" and value in ("none", None):
            return None if got is None else f"env.curriculum {got!r}"
        expected = list(value) if isinstance(value, tuple) else value
        return None if got == expected else f"{key} = {got!r}, not {expected!r}"

    names = [f"{source}: {n}" for n in names] if how == "load" else names
    run_case(f"trainer configs ({how})", tag, call, lambda: out.exists(), names, accepted)
