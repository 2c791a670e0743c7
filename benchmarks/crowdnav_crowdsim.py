"""CrowdNav's own ``CrowdSim``, unmodified, from a checkout of vita-epfl/CrowdNav.

The benchmarks' reference is :mod:`crowdnav_reference`, a re-implementation of CrowdSim's
step pattern. This module runs the real thing instead, for a row beside it: the user
points it at a CrowdNav checkout (``git clone https://github.com/vita-epfl/CrowdNav``,
tested at 20d6780), and nothing of CrowdNav is copied here.

CrowdNav imports two packages that this project does not install, and gets a stand-in
for each, put in ``sys.modules`` before the import:

* ``rvo2`` (Python-RVO2): ``PyRVOSimulator`` is ``pyrvo``'s simulator of the same C++
  library, its camelCase methods bound straight to pyrvo's, so a call costs what a call
  into a compiled binding costs; only ``getAgentVelocity`` passes through Python, to
  return a tuple as Python-RVO2 does (one call per human per step);
* ``gym``: CrowdSim subclasses ``gym.Env`` and registers itself; neither does anything
  on a step.

The env is configured as ``crowd_nav/configs/env.config`` (circle crossing, radius 4 m,
time limit 25 s, humans under ORCA), with ``human_num`` set, the robot invisible and
holonomic; its policy object only carries ``time_step`` (the actions come from outside).
"""

from __future__ import annotations

import configparser
import sys
import types
from pathlib import Path


def _rvo2_module():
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


def _gym_module():
    gym = types.ModuleType("gym")
    gym.Env = type("Env", (), {})
    envs = types.ModuleType("gym.envs")
    registration = types.ModuleType("gym.envs.registration")
    registration.register = lambda **kwargs: None
    gym.envs, envs.registration = envs, registration
    return {"gym": gym, "gym.envs": envs, "gym.envs.registration": registration}


def crowdsim(checkout: str | Path, human_num: int):
    """``(env, ActionXY)``: CrowdNav's ``CrowdSim`` with ``human_num`` ORCA humans, reset
    to test case 0, and its holonomic action type.

    Raises:
        FileNotFoundError: naming ``checkout`` when it holds no ``crowd_sim`` package.
    """
    root = Path(checkout).resolve()
    if not (root / "crowd_sim" / "envs" / "crowd_sim.py").is_file():
        raise FileNotFoundError(
            f"--crowdnav: {checkout} is not a CrowdNav checkout (no crowd_sim/envs/crowd_sim.py)"
        )
    if "rvo2" not in sys.modules:
        sys.modules["rvo2"] = _rvo2_module()
    for name, module in _gym_module().items():
        sys.modules.setdefault(name, module)
    if str(root) not in sys.path:  # called once per row and once for the agreement check
        sys.path.insert(0, str(root))
    from crowd_sim.envs.crowd_sim import CrowdSim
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
    env.reset("test", 0)
    return env, ActionXY
