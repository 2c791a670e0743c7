"""CrowdNav's ``CrowdSim`` step pattern on RVO2 (``pyrvo``), the reference of the benchmarks.

A re-implementation (not a copy) of what vita-epfl/CrowdNav's ``crowd_sim`` does per step
at commit 20d6780 (``crowd_sim/envs/crowd_sim.py``, ``utils/agent.py``, ``utils/state.py``,
``policy/orca.py``), with its data structures and its order of work, for circle crossing
with an invisible robot:

* every human is a Python agent object with its own ORCA policy, and that policy its own
  RVO2 simulator (created on the episode's first step, re-fed with every agent's position
  and velocity on the later ones, the others' preferred velocities 0);
* at every step each human gets the observable states of all the others (fresh state
  objects) in a joint state, and its policy steps its simulator once;
* the robot's closest approach to every human along the step (point to segment), the
  human-human overlap check (only logged by CrowdNav), success, CrowdNav's reward and
  outcome order, the full states recorded for rendering, then everyone moves and the
  humans' arrival times are noted;
* ``reset`` seeds numpy's global RNG with the case number and places the humans by
  CrowdNav's rejection loop.

CrowdNav itself runs on Python-RVO2 (``import rvo2``); this runs on the ``pyrvo`` binding
of the same C++ library (``rvo2`` is not installed here). Measured on one machine, the real
CrowdSim was about 450 env-steps/s at 10 humans; see docs/performance.md for the figures
of this re-implementation beside it.
"""

from __future__ import annotations

import math

import numpy as np
import pyrvo

TIME_STEP = 0.25
TIME_LIMIT = 25.0
CIRCLE_RADIUS = 4.0
DISCOMFORT_DIST = 0.2
DISCOMFORT_FACTOR = 0.5
SUCCESS_REWARD = 1.0
COLLISION_PENALTY = -0.25
NEIGHBOR_DIST, MAX_NEIGHBORS, TIME_HORIZON, TIME_HORIZON_OBST = 10.0, 10, 5.0, 5.0


class ObservableState:
    def __init__(self, px, py, vx, vy, radius):
        self.px, self.py, self.vx, self.vy, self.radius = px, py, vx, vy, radius
        self.position = (px, py)
        self.velocity = (vx, vy)


class FullState:
    def __init__(self, px, py, vx, vy, radius, gx, gy, v_pref, theta):
        self.px, self.py, self.vx, self.vy, self.radius = px, py, vx, vy, radius
        self.gx, self.gy, self.v_pref, self.theta = gx, gy, v_pref, theta
        self.position = (px, py)
        self.goal_position = (gx, gy)
        self.velocity = (vx, vy)


class JointState:
    def __init__(self, self_state, human_states):
        assert isinstance(self_state, FullState)
        for h in human_states:
            assert isinstance(h, ObservableState)
        self.self_state, self.human_states = self_state, human_states


class OrcaPolicy:
    """CrowdNav's ORCA policy: one RVO2 simulator per agent, kept while its size holds."""

    radius, max_speed, safety_space = 0.3, 1.0, 0.0

    def __init__(self):
        self.sim = None

    def predict(self, state: JointState):
        me = state.self_state
        params = NEIGHBOR_DIST, MAX_NEIGHBORS, TIME_HORIZON, TIME_HORIZON_OBST
        if self.sim is not None and self.sim.get_num_agents() != len(state.human_states) + 1:
            self.sim = None
        if self.sim is None:
            self.sim = pyrvo.RVOSimulator(TIME_STEP, *params, self.radius, self.max_speed)
            self.sim.add_agent(
                me.position, *params, me.radius + 0.01 + self.safety_space, me.v_pref, me.velocity
            )
            for h in state.human_states:
                self.sim.add_agent(
                    h.position,
                    *params,
                    h.radius + 0.01 + self.safety_space,
                    self.max_speed,
                    h.velocity,
                )
        else:
            self.sim.set_agent_position(0, me.position)
            self.sim.set_agent_velocity(0, me.velocity)
            for i, h in enumerate(state.human_states):
                self.sim.set_agent_position(i + 1, h.position)
                self.sim.set_agent_velocity(i + 1, h.velocity)
        velocity = np.array((me.gx - me.px, me.gy - me.py))
        speed = np.linalg.norm(velocity)
        pref = velocity / speed if speed > 1 else velocity
        self.sim.set_agent_pref_velocity(0, tuple(pref))
        for i in range(len(state.human_states)):
            self.sim.set_agent_pref_velocity(i + 1, (0.0, 0.0))
        self.sim.do_step()
        v = self.sim.get_agent_velocity(0)
        return (v.x, v.y)


class Agent:
    def __init__(self, policy=None):
        self.radius, self.v_pref, self.policy = 0.3, 1.0, policy
        self.px = self.py = self.gx = self.gy = self.vx = self.vy = self.theta = None

    def set(self, px, py, gx, gy, vx, vy, theta):
        self.px, self.py, self.gx, self.gy = px, py, gx, gy
        self.vx, self.vy, self.theta = vx, vy, theta

    def get_observable_state(self):
        return ObservableState(self.px, self.py, self.vx, self.vy, self.radius)

    def get_full_state(self):
        return FullState(
            self.px, self.py, self.vx, self.vy, self.radius, self.gx, self.gy, self.v_pref,
            self.theta,
        )  # fmt: skip

    def act(self, ob):
        return self.policy.predict(JointState(self.get_full_state(), ob))

    def compute_position(self, action, dt):
        return self.px + action[0] * dt, self.py + action[1] * dt

    def step(self, action):
        self.px, self.py = self.compute_position(action, TIME_STEP)
        self.vx, self.vy = action

    def reached_destination(self):
        return np.linalg.norm(np.array((self.px, self.py)) - np.array((self.gx, self.gy))) < (
            self.radius
        )


def point_to_segment_dist(x1, y1, x2, y2, x3, y3):
    px, py = x2 - x1, y2 - y1
    if px == 0 and py == 0:
        return np.linalg.norm((x3 - x1, y3 - y1))
    u = ((x3 - x1) * px + (y3 - y1) * py) / (px * px + py * py)
    u = min(max(u, 0.0), 1.0)
    return np.linalg.norm((x1 + u * px - x3, y1 + u * py - y3))


class CrowdSimPattern:
    """CrowdNav's ``CrowdSim`` (test phase, circle crossing, invisible holonomic robot)."""

    def __init__(self, human_num: int = 10):
        self.human_num = human_num
        self.robot = Agent()
        self.humans: list[Agent] = []

    def reset(self, case: int):
        self.global_time = 0.0
        self.human_times = [0] * self.human_num
        self.robot.set(0.0, -CIRCLE_RADIUS, 0.0, CIRCLE_RADIUS, 0.0, 0.0, math.pi / 2)
        np.random.seed(1000 + case)
        self.humans = []
        for _ in range(self.human_num):
            human = Agent(OrcaPolicy())
            while True:
                angle = np.random.random() * np.pi * 2
                px = CIRCLE_RADIUS * np.cos(angle) + (np.random.random() - 0.5) * human.v_pref
                py = CIRCLE_RADIUS * np.sin(angle) + (np.random.random() - 0.5) * human.v_pref
                clash = False
                for other in [self.robot, *self.humans]:
                    gap = human.radius + other.radius + DISCOMFORT_DIST
                    if (
                        np.linalg.norm((px - other.px, py - other.py)) < gap
                        or np.linalg.norm((px - other.gx, py - other.gy)) < gap
                    ):
                        clash = True
                        break
                if not clash:
                    break
            human.set(px, py, -px, -py, 0.0, 0.0, 0.0)
            self.humans.append(human)
        self.states = []
        return [h.get_observable_state() for h in self.humans]

    def step(self, action):
        human_actions = []
        for human in self.humans:
            ob = [other.get_observable_state() for other in self.humans if other != human]
            human_actions.append(human.act(ob))

        dmin, collision = float("inf"), False
        for human in self.humans:
            px, py = human.px - self.robot.px, human.py - self.robot.py
            vx, vy = human.vx - action[0], human.vy - action[1]
            ex, ey = px + vx * TIME_STEP, py + vy * TIME_STEP
            closest = point_to_segment_dist(px, py, ex, ey, 0, 0) - human.radius - self.robot.radius
            if closest < 0:
                collision = True
                break
            if closest < dmin:
                dmin = closest
        for i in range(self.human_num):  # human-human overlaps: only logged by CrowdNav
            for j in range(i + 1, self.human_num):
                a, b = self.humans[i], self.humans[j]
                _ = ((a.px - b.px) ** 2 + (a.py - b.py) ** 2) ** 0.5 - a.radius - b.radius < 0

        end = np.array(self.robot.compute_position(action, TIME_STEP))
        reaching_goal = np.linalg.norm(end - np.array((self.robot.gx, self.robot.gy))) < (
            self.robot.radius
        )
        if self.global_time >= TIME_LIMIT - 1:
            reward, done, info = 0.0, True, "timeout"
        elif collision:
            reward, done, info = COLLISION_PENALTY, True, "collision"
        elif reaching_goal:
            reward, done, info = SUCCESS_REWARD, True, "success"
        elif dmin < DISCOMFORT_DIST:
            reward = (dmin - DISCOMFORT_DIST) * DISCOMFORT_FACTOR * TIME_STEP
            done, info = False, "danger"
        else:
            reward, done, info = 0.0, False, "nothing"

        self.states.append([self.robot.get_full_state(), [h.get_full_state() for h in self.humans]])
        self.robot.step(action)
        for human, human_action in zip(self.humans, human_actions, strict=True):
            human.step(human_action)
        self.global_time += TIME_STEP
        for i, human in enumerate(self.humans):
            if self.human_times[i] == 0 and human.reached_destination():
                self.human_times[i] = self.global_time
        ob = [h.get_observable_state() for h in self.humans]
        return ob, reward, done, info


def holonomic_actions() -> list[tuple[float, float]]:
    """CrowdNav's 81 holonomic actions (stop, then 16 rotations x 5 speeds)."""
    speeds = [(math.exp((i + 1) / 5) - 1) / (math.e - 1) for i in range(5)]
    rotations = np.linspace(0, 2 * np.pi, 16, endpoint=False)
    return [(0.0, 0.0)] + [(s * np.cos(r), s * np.sin(r)) for r in rotations for s in speeds]
