"""CrowdNav's own ``CrowdSim``, unmodified, from a checkout of vita-epfl/CrowdNav.

The benchmarks' reference is :mod:`crowdnav_reference`, a re-implementation of CrowdSim's
step pattern. This module runs the real thing instead, for a row beside it: the user
points it at a CrowdNav checkout (``git clone https://github.com/vita-epfl/CrowdNav``,
tested at 20d6780), and nothing of CrowdNav is copied here.

CrowdNav imports two packages that this project does not install:

* ``rvo2``, Python-RVO2 (sybrenstuvel/Python-RVO2), which CrowdNav's README has its users
  install and which its own ``setup.py`` builds from source. Given one
  (:func:`python_rvo2`: installed, or built in place), CrowdSim runs on it, as CrowdNav's
  users run it. That ``setup.py`` builds the RVO2 library with CMake and no build type,
  so without optimisation, and CrowdSim is slower on it than on an optimised build of the
  same C++. Without one, CrowdSim gets a stand-in (:func:`pyrvo_standin`): ``pyrvo``'s
  simulator of the same C++ library, optimised, its camelCase methods bound straight to
  pyrvo's; only ``getAgentVelocity`` passes through Python, to return a tuple as
  Python-RVO2 does (one call per human per step). The two give the same trajectories.
* ``gym``: CrowdSim subclasses ``gym.Env`` and registers itself; neither does anything
  on a step, so an empty stand-in serves.

The env is configured as ``crowd_nav/configs/env.config`` (circle crossing, radius 4 m,
time limit 25 s, humans under ORCA), with ``human_num`` set, the robot invisible and
holonomic; its policy object only carries ``time_step`` (the actions come from outside).
"""

from __future__ import annotations

import configparser
import importlib.machinery
import importlib.util
import sys
import types
from pathlib import Path


def pyrvo_standin() -> types.ModuleType:
    """A module ``rvo2`` whose ``PyRVOSimulator`` is ``pyrvo``'s, under Python-RVO2's
    method names."""
    import pyrvo

    class PyRVOSimulator(pyrvo.RVOSimulator):
        addAgent = pyrvo.RVOSimulator.add_agent
        setAgentPosition = pyrvo.RVOSimulator.set_agent_position
        setAgentVelocity = pyrvo.RVOSimulator.set_agent_velocity
        setAgentPrefVelocity = pyrvo.RVOSimulator.set_agent_pref_velocity
        getNumAgents = pyrvo.RVOSimulator.get_num_agents
        doStep = pyrvo.RVOSimulator.do_step

        def getAgentVelocity(self, agent):  # Python-RVO2 returns a tuple, pyrvo a Vector2
            return self.get_agent_velocity(agent).to_tuple()

    module = types.ModuleType("rvo2")
    module.PyRVOSimulator = PyRVOSimulator
    return module


def python_rvo2(path: str | Path | None = None) -> types.ModuleType | None:
    """Python-RVO2's module: the extension file at ``path`` (or the one a directory holds,
    as ``setup.py build_ext --inplace`` leaves it), else an installed ``rvo2``, else None.

    Raises:
        FileNotFoundError: naming ``path`` when it holds no such extension.
    """
    if path is None:
        try:
            import rvo2
        except ImportError:
            return None
        return rvo2 if getattr(rvo2, "__file__", None) else None  # not a stand-in
    path = Path(path)
    suffixes = importlib.machinery.EXTENSION_SUFFIXES
    files = [path] if path.is_file() else [path / f"rvo2{suffix}" for suffix in suffixes]
    found = [f for f in files if f.is_file()]
    if not found:
        raise FileNotFoundError(
            f"--rvo2: {path} holds no Python-RVO2 extension (rvo2{suffixes[0]}); build it "
            "with its setup.py (build_ext --inplace)"
        )
    spec = importlib.util.spec_from_file_location("rvo2", found[0])
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    if not hasattr(module, "PyRVOSimulator"):
        raise FileNotFoundError(f"--rvo2: {found[0]} is not Python-RVO2 (no PyRVOSimulator)")
    return module


def _gym_module():
    gym = types.ModuleType("gym")
    gym.Env = type("Env", (), {})
    envs = types.ModuleType("gym.envs")
    registration = types.ModuleType("gym.envs.registration")
    registration.register = lambda **kwargs: None
    gym.envs, envs.registration = envs, registration
    return {"gym": gym, "gym.envs": envs, "gym.envs.registration": registration}


def crowdsim(checkout: str | Path, human_num: int, rvo2: types.ModuleType | None = None):
    """``(env, ActionXY, use)``: CrowdNav's ``CrowdSim`` with ``human_num`` ORCA humans,
    reset to test case 0, its holonomic action type, and ``use()``, which points
    CrowdNav's modules at this env's ``rvo2`` binding (:func:`pyrvo_standin` if None).
    CrowdNav reads ``rvo2`` from its modules' globals, so envs on different bindings in
    one process call their ``use()`` before stepping.

    Raises:
        FileNotFoundError: naming ``checkout`` when it holds no ``crowd_sim`` package.
    """
    root = Path(checkout).resolve()
    if not (root / "crowd_sim" / "envs" / "crowd_sim.py").is_file():
        raise FileNotFoundError(
            f"--crowdnav: {checkout} is not a CrowdNav checkout (no crowd_sim/envs/crowd_sim.py)"
        )
    binding = rvo2 if rvo2 is not None else pyrvo_standin()
    sys.modules.setdefault("rvo2", binding)  # for CrowdNav's `import rvo2`
    for name, module in _gym_module().items():
        sys.modules.setdefault(name, module)
    if str(root) not in sys.path:  # called once per row and once for the agreement check
        sys.path.insert(0, str(root))
    from crowd_sim.envs import crowd_sim as crowd_sim_module
    from crowd_sim.envs.crowd_sim import CrowdSim
    from crowd_sim.envs.policy import orca as orca_module
    from crowd_sim.envs.policy.orca import ORCA
    from crowd_sim.envs.utils.action import ActionXY
    from crowd_sim.envs.utils.robot import Robot

    config = configparser.RawConfigParser()
    config.read(root / "crowd_nav" / "configs" / "env.config")
    config.set("sim", "human_num", str(human_num))
    env = CrowdSim()
    env.configure(config)
    robot = Robot(config, "robot")
    robot.set_policy(ORCA())  # holonomic; only its time_step is used
    env.set_robot(robot)

    def use():
        orca_module.rvo2 = crowd_sim_module.rvo2 = binding

    use()
    env.reset("test", 0)
    return env, ActionXY, use
