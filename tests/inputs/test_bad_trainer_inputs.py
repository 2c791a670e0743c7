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
    # sizes past their upper bounds, refused before anything runs
    (["train", "--set", "eval.n_humans=[100000]"], "eval.n_humans"),
    (["train", "--imitation-episodes", str(10**12)], "imitation.episodes"),
    (["train", "--eval-episodes", "-1"], "--eval-episodes"),
    (["train", "--eval-episodes", str(10**9)], "--eval-episodes"),
    (["train", "--num-envs", str(10**9)], "collector.num_envs"),
    (["train", "--set", "algo=5"], "algo"),
    (["train", "--set", "learner=[1]"], "learner"),
    (["evaluate", "--first-seed", str(2**63), "--cases", "1"], "--first-seed"),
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


# -- issue 38, defect 4: trainer configs that crashed (exit 1) or failed only later ----------
_TOML_BAD = [
    ("learner = [1]", "learner: unknown [1]"),
    ('algo = ["x"]', "algo: unknown ['x']"),
    ("[env]\ncurriculum = 5", "env.curriculum: expected a string"),
    ("[env]\nhuman_policy = 3", "env.human_policy: unknown 3"),
    ("[env]\nhuman_policy = 'crowd'", "env.human_policy: unknown 'crowd'; registered"),
    ("[env.world]\nn_humans = 7", "env.world.n_humans: set by env.n_humans"),
    ("[env.world]\nreward = 'casn'", "env.world.reward: set by reward"),
    ("[env.world]\ntime_step = 1e-300", "env.world.time_step: "),
    ("[env.world]\ncircle_radius = 1e30", "env.world.circle_radius: "),
    ("[env.world]\nwalls = 1", "unknown config field(s): ['walls']"),
    ("[env]\nmax_humans = 100000", "env.max_humans: expected a positive integer <= 1024"),
    ("[collector]\nnum_envs = 1000000\n[env]\nmax_humans = 20", "collector.num_envs: 1000000 envs"),
    ("[eval]\nn_humans = [100000]", "eval.n_humans: expected a list of counts in [0, 1024]"),
    ("[eval]\nepisodes = 10000000", "eval.episodes: "),
    ("[imitation]\nepisodes = 1000000000000", "imitation.episodes: "),
    ("episodes = 1000000000000", "episodes: expected a positive integer <= 536870912"),
    ("[optim]\nminibatch_size = 1000000000000", "optim.minibatch_size: "),
]


def test_bad_trainer_files_exit_2_in_one_line_before_the_run_directory(tmp_path, capsys):
    for text, needle in _TOML_BAD:
        path = tmp_path / "bad.toml"
        path.write_text(text + "\n")
        out = tmp_path / "run"
        code = main(["train", "--config", str(path), "--out", str(out)])
        err = capsys.readouterr().err
        assert code == 2, (text, err)
        assert f"{path}: " in err and needle in err and "Traceback" not in err, (text, err)
        assert len(err.strip().splitlines()) == 1, (text, err)
        assert not out.exists(), text


def test_the_last_int64_seed_evaluates(capsys):
    code = main(["evaluate", "--policy", "orca", "--first-seed", str(2**63 - 1), "--episodes", "1"])
    assert code == 0, capsys.readouterr().err
    from casn_marl.seeds import case_seeds

    assert case_seeds(2**63 - 3, 1, 2).tolist() == [2**63 - 2, 2**63 - 1]
