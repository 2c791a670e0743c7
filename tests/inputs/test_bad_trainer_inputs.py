"""Bad trainer configurations and CLI input: refused on load, naming the field, the file
or the option, in one line, before any run directory exists (trainer config and
``--set``, the CLI's tracebacks)."""

import math

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from casn_marl.cli import main
from casn_marl.training.config import ConfigError, load_config

#: (trainer file, dotted field, a strategy of values that field must refuse)
_NOT_NUMBERS = st.sampled_from(["fast", "", "1e-3x", [1], {"a": 1}, True, False])
_NON_FINITE = st.sampled_from([math.inf, -math.inf, math.nan])
_NEGATIVE = st.floats(max_value=-1e-9, allow_nan=False, allow_infinity=False)
_NOT_POSITIVE_INT = st.one_of(st.integers(max_value=0), st.floats(0.5, 10.5), _NOT_NUMBERS)
_NOT_BOOL = st.sampled_from(["yes", "true", 1, 0, None, [True]])
BAD = [
    ("ppo", "optim.lr", st.one_of(_NEGATIVE, _NON_FINITE, _NOT_NUMBERS, st.just(0))),
    ("ppo", "optim.epochs", _NOT_POSITIVE_INT),
    ("ppo", "optim.minibatch_size", _NOT_POSITIVE_INT),
    ("ppo", "loss.clip_epsilon", st.one_of(_NEGATIVE, _NON_FINITE, st.just(0.0))),
    ("ppo", "loss.lmbda", st.one_of(st.floats(1.0001, 1e9), _NEGATIVE, _NON_FINITE)),
    ("trpo", "loss.max_kl", st.one_of(_NEGATIVE, _NON_FINITE, st.just(0))),
    ("trpo", "loss.fisher_fraction", st.one_of(st.floats(1.0001, 10), _NEGATIVE, st.just(0))),
    ("trpo", "loss.backtrack_coeff", st.one_of(st.floats(1.0, 10), _NEGATIVE, st.just(0))),
    ("value", "optim.eps_start", st.one_of(st.floats(1.0001, 1e6), _NEGATIVE, _NON_FINITE)),
    ("value", "optim.buffer_size", _NOT_POSITIVE_INT),
    ("value", "optim.optimizer", st.sampled_from(["SGD", "rmsprop", "", 1, None])),
    ("value", "loss.drop_timeouts", _NOT_BOOL),
    ("value", "loss.timeout_target", st.sampled_from(["zero", "Zero", "terminal", "", 0])),
    ("value", "loss.lookahead_terminal", st.sampled_from(["Reward", "zero", "", 0, None])),
    ("value", "loss.compile_lookahead", _NOT_BOOL),
    ("dqn", "loss.tau", st.one_of(_NEGATIVE, st.floats(1.0001, 10), _NON_FINITE)),
    ("dqn", "loss.double_dqn", _NOT_BOOL),
    ("ppo", "frames", _NOT_POSITIVE_INT),
    ("ppo", "episodes", _NOT_POSITIVE_INT),
    ("ppo", "gamma", st.one_of(st.floats(1.0001, 10), _NEGATIVE, _NON_FINITE, st.just(0))),
    ("ppo", "seed", st.one_of(st.integers(max_value=-1), st.integers(min_value=2**22))),
    ("ppo", "logger", st.sampled_from(["tb", "", "CSV", 3])),
    ("ppo", "collector.num_envs", _NOT_POSITIVE_INT),
    ("ppo", "imitation.episodes", st.one_of(st.integers(max_value=-1), _NOT_NUMBERS)),
    ("ppo", "env.action_frame", st.sampled_from(["robot", "", "Goal", 1])),
    ("ppo", "env.max_humans", _NOT_POSITIVE_INT),
]


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(case=st.sampled_from(BAD).flatmap(lambda c: st.tuples(st.just(c), c[2])))
def test_bad_fields_are_refused_on_load_naming_file_and_field(case):
    (learner, key, _), value = case
    try:
        load_config(f"trainers/{learner}.toml", {key: value})
    except ConfigError as exc:
        assert f"trainers/{learner}.toml: {key}:" in str(exc), str(exc)
        assert "\n" not in str(exc)
    else:
        raise AssertionError(f"{key}={value!r} was accepted")


def test_unknown_fields_and_tables_are_named():
    for key in ("optim.learning_rate", "loss.clip", "lr", "env.curriculum_file", "extra"):
        try:
            load_config("trainers/ppo.toml", {key: 1})
        except ConfigError as exc:
            assert key.split(".")[-1] in str(exc) and "unknown key" in str(exc)
        else:
            raise AssertionError(key)


_CLI_BAD = [
    (["train", "--set", "optim.lr=fast"], "optim.lr"),
    (["train", "--set", "optim.lr"], "--set"),
    (["train", "--algo", "casn-ppo", "--set", "optim.epochs=0"], "optim.epochs"),
    (["train", "--num-envs", "0"], "collector.num_envs"),
    (["train", "--frames", "-5"], "frames"),
    (["train", "--max-humans", "0"], "max_humans"),
    (["train", "--threads", "-2"], "--threads"),
    (["train", "--device", "cuda:3"], "--device"),
    (["train", "--config", "/nonexistent.toml"], "not a file"),
    (["train", "--algo", "casn-trpo", "--config", "trainers/ppo.toml"], "not 'trpo'"),
    (["evaluate", "--cases", "-1"], "--cases"),
    (["render", "--policy", "nope/none", "--out", "/dev/null"], "policy"),
]


def test_cli_user_errors_exit_2_in_one_line(tmp_path, capsys):
    for argv, needle in _CLI_BAD:
        out = tmp_path / "run"
        code = main([*argv, "--out", str(out)] if argv[0] == "train" else argv)
        err = capsys.readouterr().err
        assert code == 2, (argv, err)
        assert needle in err and "Traceback" not in err, (argv, err)
        assert len(err.strip().splitlines()) == 1, (argv, err)
        assert not out.exists(), argv
