"""Fork-based vectorisers start and step after the parent used the env (casn_marl.forking).

Each case runs in a fresh interpreter under a hard timeout, so a deadlock fails the test
instead of hanging the suite.
"""

import importlib.util
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
# The parent steps an env and runs a parallel kernel: torch's pool is then started.
PARENT_USED_THE_ENV = """
import numpy as np, torch, gymnasium, casn_marl
env = gymnasium.make("casn_marl/CASN-v0")
env.reset(seed=0)
for _ in range(5):
    env.step(env.action_space.sample())
x = torch.randn(1000, 1000)
(x @ x).sum()
"""


def _run(body: str, timeout: float = 90.0) -> str:
    code = textwrap.dedent(PARENT_USED_THE_ENV) + textwrap.dedent(body)
    env = dict(os.environ, PYTHONPATH=str(ROOT), OMP_NUM_THREADS="2")
    try:
        out = subprocess.run(
            [sys.executable, "-c", code], capture_output=True, text=True, timeout=timeout, env=env
        )
    except subprocess.TimeoutExpired:
        pytest.fail(f"the vectoriser hung after fork (no result in {timeout:.0f} s)")
    assert out.returncode == 0, out.stderr[-2000:]
    return out.stdout


@pytest.mark.skipif(sys.platform == "win32", reason="no fork on Windows")
def test_async_vector_env_with_fork_steps_after_the_parent_used_the_env():
    out = _run(
        """
        import time
        t = time.perf_counter()
        venv = gymnasium.vector.AsyncVectorEnv(
            [lambda: gymnasium.make("casn_marl/CASN-v0")] * 2, context="fork"
        )
        venv.reset(seed=0)
        for _ in range(10):
            venv.step(venv.action_space.sample())
        venv.close()
        print("seconds", time.perf_counter() - t)
        """
    )
    assert float(out.split()[-1]) < 30


@pytest.mark.slow
@pytest.mark.skipif(importlib.util.find_spec("supersuit") is None, reason="no supersuit")
def test_supersuit_concat_vec_envs_with_worker_processes():
    out = _run(
        """
        import supersuit as ss
        pz = casn_marl.parallel_env(n_humans=5, observation_mode="flat", robot_action="continuous")
        vec = ss.pettingzoo_env_to_vec_env_v1(ss.pad_observations_v0(pz))
        vec = ss.concat_vec_envs_v1(vec, 2, num_cpus=2, base_class="gymnasium")
        obs, infos = vec.reset(seed=0)
        for _ in range(5):
            actions = np.stack([vec.action_space.sample() for _ in range(vec.num_envs)])
            vec.step(actions)
        vec.close()
        print("agents", obs.shape[0])
        """
    )
    assert out.split()[-1] == "12"


def test_a_forked_child_computes_on_one_thread():
    out = _run(
        """
        import os
        r, w = os.pipe()
        pid = os.fork()
        if pid == 0:
            os.write(w, str(torch.get_num_threads()).encode())
            os._exit(0)
        os.waitpid(pid, 0)
        print("parent", torch.get_num_threads(), "child", os.read(r, 16).decode())
        """
    )
    words = out.split()
    assert words[-1] == "1" and int(words[1]) >= 1
