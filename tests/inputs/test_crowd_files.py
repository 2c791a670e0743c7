"""Crowd files and crowd dicts that crashed or exhausted memory (issue 38, defect 2): each
is refused with one ValueError naming the file or the crowd's field and the limit, before
anything is allocated or changed."""

from __future__ import annotations

import re
import time

import pytest
import torch

from casn_marl.cli import main
from casn_marl.evaluation import MAX_CROWD_FILE_BYTES, evaluate, load_crowds
from casn_marl.scenarios import MAX_CROWDS
from casn_marl.world import CrowdWorld

ROBOT = {"position": [0.0, -4.0], "goal": [0.0, 4.0]}
WORKER = {"position": [1.0, 0.0], "goal": [-1.0, 0.0]}


def _write(tmp_path, data: bytes):
    path = tmp_path / "crowds.json"
    path.write_bytes(data)
    return path


@pytest.mark.parametrize(
    "crowds, message",
    [
        ([{"robot": ROBOT, "workers": 5}], r"crowds\[0\]\.workers: expected a list, got int"),
        ([{"robot": ROBOT, "workers": None}], r"crowds\[0\]\.workers: expected a list"),
        ([{"robot": ROBOT}], r"crowds\[0\]: missing field\(s\) \['workers'\]"),
        ([5], r"crowds\[0\]: expected a dict"),
        (
            [{"robot": ROBOT, "workers": [WORKER] * 1025}],
            r"crowds\[0\]\.workers: 1025 workers, above the limit of 1024",
        ),
        ([{"robot": ROBOT, "workers": []}] * (MAX_CROWDS + 1), r"above the limit of 10000"),
    ],
)
def test_evaluate_checks_the_crowds_before_sizing_its_world(crowds, message):
    start = time.perf_counter()
    with pytest.raises(ValueError, match=message):
        evaluate(lambda w: torch.zeros(w.batch_size, dtype=torch.int64), crowds=crowds)
    assert time.perf_counter() - start < 2.0


@pytest.mark.parametrize(
    "data, message",
    [
        (
            b'[{"robot": {"position": [1' + b"0" * 400 + b', 0], "goal": [0, 4]}, "workers": []}]',
            None,
        ),
        (b"[" * 100_000 + b"]" * 100_000, r"nested too deeply"),
        (b'[{"robot": 1, "workers": "\xff\xfe"}]', r"not UTF-8"),
        (b"[1" + b"0" * 5000 + b"]", r"not JSON"),
        (b'{"robot": {}}', r"expected a non-empty JSON list"),
        (b'[{"robot": {}, "workers": 5}]', r"crowds\[0\]\.workers: expected a list"),
    ],
)
def test_bad_crowd_files_exit_2_naming_the_file(tmp_path, capsys, data, message):
    path = _write(tmp_path, data)
    code = main(["evaluate", "--policy", "orca", "--crowds", str(path)])
    err = capsys.readouterr().err
    assert code == 2, err
    assert str(path) in err and "Traceback" not in err and len(err.strip().splitlines()) == 1
    if message is None:  # the 400-digit coordinate: refused as out of range, not overflowed
        message = r"robot\.position: expected \[x, y\]"
    assert re.search(message, err), err


def test_a_large_file_is_refused_by_its_size_before_reading(tmp_path):
    path = tmp_path / "big.json"
    with open(path, "wb") as f:
        f.truncate(MAX_CROWD_FILE_BYTES + 1)  # sparse: nothing to parse was written
    start = time.perf_counter()
    with pytest.raises(ValueError, match=rf"{path}: {MAX_CROWD_FILE_BYTES + 1} bytes, above"):
        load_crowds(path)
    assert time.perf_counter() - start < 1.0


def test_a_crowd_file_that_is_not_a_regular_file_is_refused(tmp_path):
    with pytest.raises(ValueError, match="not a regular file"):
        load_crowds(tmp_path)
    with pytest.raises(ValueError, match="cannot read"):
        load_crowds(tmp_path / "missing.json")


@pytest.mark.parametrize(
    "crowds, message",
    [
        (5, r"crowds: expected a list of crowd dicts, got int"),
        ([{"robot": ROBOT, "workers": 5}], r"crowds\[0\]\.workers: expected a list"),
        ([{"robot": {**ROBOT, "radius": 10**400}, "workers": []}], r"robot\.radius: .*<= 10"),
        ([{"robot": {**ROBOT, "v_pref": 1e39}, "workers": []}], r"robot\.v_pref: .*<= 10"),
        (
            [{"robot": ROBOT, "workers": [{**WORKER, "type": ["normal"]}]}],
            r"workers\[0\]\.type: expected one of",
        ),
    ],
)
def test_bad_crowd_dicts_are_refused_by_the_world_and_the_views(crowds, message):
    import casn_marl
    from casn_marl.torchrl import CASNEnv

    world = CrowdWorld(n_humans=2, batch_size=1)
    world.reset([0])
    before = world.state_dict()
    with pytest.raises(ValueError, match=message):
        world.reset_with_crowds(crowds, [0])
    after = world.state_dict()
    assert all(torch.equal(before[k], after[k]) for k in before if torch.is_tensor(before[k]))
    env = CASNEnv(1, n_humans=2, seed=0)
    with pytest.raises(ValueError, match=message):
        env.reset_with_crowds(crowds)
    if isinstance(crowds, list):
        pz = casn_marl.parallel_env(n_humans=2)
        with pytest.raises(ValueError, match=message.replace("crowds: ", "")):
            pz.reset(seed=0, options={"crowd": crowds[0]})


def test_many_crowds_for_few_envs_are_counted_before_they_are_read():
    from casn_marl.torchrl import CASNEnv

    env = CASNEnv(2, n_humans=1, seed=0)
    crowds = [{"robot": ROBOT, "workers": [WORKER]}] * 5000
    start = time.perf_counter()
    with pytest.raises(ValueError, match=r"crowds: expected 2 crowds \(one per env\), got 5000"):
        env.reset_with_crowds(crowds)
    assert time.perf_counter() - start < 0.5


def test_one_large_crowd_among_small_ones_plays_in_bounded_batches():
    big = {"robot": ROBOT, "workers": [
        {"position": [-20.0 + 0.8 * i, 10.0], "goal": [-20.0 + 0.8 * i, 10.0]} for i in range(50)
    ]}  # fmt: skip
    small = {"robot": ROBOT, "workers": []}
    stop = lambda w: torch.zeros(w.batch_size, dtype=torch.int64)
    res = evaluate(stop, crowds=[big] + [small] * 3, time_limit=2.0)
    alone = [evaluate(stop, crowds=[c], time_limit=2.0) for c in (big, small)]
    assert (
        res.episodes["steps"].tolist()
        == [alone[0].episodes["steps"].item()] + [alone[1].episodes["steps"].item()] * 3
    )
