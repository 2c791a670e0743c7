"""The PettingZoo view: one environment (B = 1) of :class:`~casn_marl.world.world.CrowdWorld`.

There is no second simulator here. Each :meth:`CASNParallelEnv.step` validates the whole
action dict, turns it into the world's batched tensors once, calls
:meth:`CrowdWorld.step <casn_marl.world.world.CrowdWorld.step>`, and turns the result back into
per-agent dicts.

Agents are ``robot_0`` and ``worker_0 ... worker_{N-1}`` (``N = max_humans``). A worker
without an action in the step's dict moves by the human policy (ORCA by default); an
explicit action overrides the policy for that worker only.

Episodes follow CrowdNav: they terminate on success or collision and are truncated once
``time >= time_limit - timeout_margin`` (CrowdNav's code times out at 25 - 1 = 24 s, i.e.
``config.max_steps`` = 97 steps of 0.25 s); every agent leaves ``agents`` together on that
step. With ``workers_as_agents=True`` (``episode_end="workers"``) a worker at its goal is
terminated and leaves ``agents`` alone, and the episode ends when every worker is done or
at the timeout.

Using it from TorchRL (groups ``"robot"`` and ``"worker"`` follow from the agent names; the
per-step metrics appear under ``("robot", "info", key)`` and ``("worker", "info", key)``):

```python
from torchrl.envs import PettingZooWrapper
env = PettingZooWrapper(casn_marl.parallel_env(n_humans=5), use_mask=True,
                        done_on_any=False)
# varying crowd sizes: every possible agent must appear at reset and act at each step
env = PettingZooWrapper(casn_marl.parallel_env(n_humans=(5, 10), pad_agents=True),
                        use_mask=True, done_on_any=False)
```

``done_on_any=False`` keeps TorchRL from ending the episode before every agent is done
(they all finish together here anyway); ``use_mask=True`` masks the worker slots that are
absent from an episode.
"""

from __future__ import annotations

import inspect
import math
import secrets
import warnings
from collections.abc import Mapping

import gymnasium
import numpy as np
import torch
from gymnasium import spaces
from pettingzoo import ParallelEnv
from pettingzoo.utils.conversions import parallel_to_aec

from .actions import N_ACTIONS
from .arrays import NUMPY, TORCH
from .config import RANDOM_V_PREF, CrowdConfig
from .episode_record import EpisodeRecord
from .metrics import COLLISION_KEYS, STEP_INFO_KEYS, ZONE_KEYS, Event, start_metrics
from .observations import (
    WORKER_PARTS,
    check_observation_mode,
    flatten,
    global_state,
    robot_flat_dim,
    robot_part_shapes,
    robot_parts,
    state_dim,
    worker_flat_dim,
)
from .pettingzoo_actions import ROBOT, parse_actions
from .render import Renderer, render_frames
from .seeds import SEED_STREAM_STRIDE
from .seeds import stream_seed as stream_seed_of
from .worker_types import ZONE_NAMES
from .world import WORKER_OTHER_DIM, WORKER_OWN_DIM, HostCrowdWorld

__all__ = ["CASNParallelEnv", "parallel_env", "env", "ROBOT", "INFO_KEYS", "SEED_STREAM_STRIDE"]

#: The info keys every agent has, at reset and at every step (workers also get
#: ``separation``, their own separation from the robot along the step).
INFO_KEYS = tuple(
    flat
    for key in STEP_INFO_KEYS
    for flat in ((f"{key}_{z}" for z in ZONE_NAMES) if key in ZONE_KEYS else (key,))
)
# The robot's masks, int8 in dict observations.
_ROBOT_MASKS = frozenset({"worker_mask", "obstacle_mask", "equipment_mask", "action_mask"})
# Consecutive seeds banked at once (casn_marl.world.bank): the first run, and the most.
_FIRST_PREFETCH = 32
_MAX_PREFETCH = 512
# The world's float dtypes (``dtype=``, ``info_dtype=``) and their numpy types.
_NUMPY_FLOAT = {torch.float32: np.float32, torch.float64: np.float64}


def _box(*shape: int, dtype=np.float32) -> spaces.Box:
    return spaces.Box(-np.inf, np.inf, shape=shape, dtype=dtype)


def _mask(n: int) -> spaces.Box:
    # A 0/1 int8 Box rather than MultiBinary, which rejects n = 0 (a robot alone).
    return spaces.Box(0, 1, shape=(n,), dtype=np.int8)


def _host(array) -> np.ndarray:
    """A numpy array of a tensor (or the array itself)."""
    return array if isinstance(array, np.ndarray) else array.cpu().numpy()


class CASNParallelEnv(ParallelEnv):
    """A robot crossing a crowd of construction workers, as a PettingZoo ``ParallelEnv``.

    Args:
        n_humans: workers per episode: an int, or a sequence of ints from which each reset
            draws a count (a pure function of the episode seed).
        scenario: ``"circle_crossing"``, ``"square_crossing"`` or ``"mixed"`` (CrowdNav's
            three; :mod:`casn_marl.scenarios`).
        human_policy: how workers without an explicit action move: a registered name
            (``orca``, ``rvo2``, ``social_force``, ``constant_velocity``, ``linear``,
            ``static``), a :class:`~casn_marl.humans.HumanPolicy`, a callable or a
            TensorDict module; None requires an action for every live worker.
        reward: ``"casn"`` (eq. 4, per-type work zones) or ``"uniform"`` (CrowdNav).
        render_mode: None, ``"rgb_array"`` or ``"human"``.
        pad_agents: return observations and infos for every possible agent at reset, and
            ignore actions for worker slots absent from the episode. TorchRL's
            ``PettingZooWrapper`` needs this when ``n_humans`` varies; leave it off for
            PettingZoo's own API (and the AEC conversion).
        observation_mode: ``"dict"`` (named parts, below) or ``"flat"``: one float32
            ``Box`` vector per agent, the parts concatenated
            (:mod:`casn_marl.observations`), for MLP-only clients (CleanRL, SuperSuit).
        max_cycles: PettingZoo's episode length in steps: every agent is truncated after
            ``max_cycles`` steps (if nothing ended the episode before); None keeps
            CrowdNav's timeout (``config.max_steps``, 97 steps), which still applies.
        info_dtype: None (bool flags, an int64 ``event``, distances in the world's float
            dtype) or ``torch.float32`` / ``torch.float64``: every info entry a numpy
            scalar of that dtype, as TorchRL's ``PettingZooWrapper`` gives them (as
            :class:`~casn_marl.torchrl.CASNEnv`'s ``info_dtype``). Observation masks stay
            0/1 int8.
        dtype: the world's floating dtype, ``torch.float32`` or ``torch.float64`` (exact
            replay of float64 simulators); observation and state spaces follow it.
        workers_as_agents: the multi-agent mode: defaults ``episode_end="workers"`` (a
            worker at its goal is terminated and leaves ``agents``; the robot's success or
            collision no longer ends the episode, which ends when every worker is done or
            at the timeout) and ``worker_reward="progress"`` (a dense worker reward); pass
            either field to override it. The robot still acts on every step.
        layout: the site (:mod:`casn_marl.layouts`): a shipped name (``"open"``, the
            default, CrowdNav's circle; ``"corridor"``, ``"room"``, ``"site"``) or a layout
            TOML file; it places the robot and the workers, and the ORCA workers avoid its
            obstacles. A bad one raises ``ValueError`` naming ``layout`` and the file.
        **config: any other :class:`~casn_marl.config.CrowdConfig` field (an unknown one
            raises ``ValueError`` naming it).

    Spaces (the same objects on every call):
        * robot action: ``Discrete(81)``, CrowdNav's holonomic set (its unicycle set with
          ``kinematics="unicycle"``); with ``robot_action="continuous"`` a ``Box`` velocity
          ``(vx, vy)`` in ``[-v_pref, v_pref]`` (holonomic, the speed capped at v_pref) or
          ``(speed, rotation)`` in ``[0, v_pref] x [-pi/4, pi/4]`` (unicycle).
        * worker action: a ``Box(-v, v, (2,))`` velocity command, capped at the worker's
          v_pref by the world.
        * robot observation: ``Dict(robot_state [6], workers [N, k], worker_mask [N])``,
          from :meth:`~casn_marl.world.world.CrowdWorld.robot_observation` (float32, or the
          world's ``dtype``; the masks
          are 0/1 int8 ``Box`` es, as ``MultiBinary`` cannot hold N = 0).
        * worker observation: ``Dict(own [12], others [N + 1, 5], others_mask [N + 1])``,
          from :meth:`~casn_marl.world.world.CrowdWorld.worker_observation`.
        * flat observations: ``Box((6 + N * (k + 1),))`` for the robot,
          ``Box((12 + (N + 1) * 6,))`` for a worker, float32 (or the world's ``dtype``).

    Rewards: the robot gets the world's reward, each worker its ``worker_reward``. Infos
    are flat and numeric (:data:`INFO_KEYS`); at reset they hold the current separation and
    no event.

    Global state: :meth:`state` and :attr:`state_space`, PettingZoo's optional API (for
    centralised critics): ``Box(((N + 1) * 14,))`` in the world's dtype, every agent's
    position, velocity, goal, radius, v_pref, heading, type one-hot, zone radius and active
    flag in the world frame (:func:`~casn_marl.observations.global_state`).

    Seeding: ``reset(seed=S)`` makes ``S`` the episode seed (the crowd is a pure function
    of it) and starts S's stream: the ``k``-th reset without a seed after it plays
    ``S + k * 2**32`` (:data:`SEED_STREAM_STRIDE`). The streams of two seeds of
    ``[0, 2**32)`` never share a seed, so envs seeded ``seed + i`` (``gymnasium.make_vec``,
    SuperSuit) never replay each other's crowds. A first reset without any seed starts
    the stream of a random seed of ``[0, 2**31)``. :attr:`episode_seed` is the current one;
    play CrowdNav's test cases with explicit seeds (1000, 1001, ...).

    Bad input (unknown agent, an agent that is done or not in ``agents``, step before
    reset, NaN/inf, an out-of-range discrete action, a continuous action of the wrong
    shape) raises ``ValueError`` or ``RuntimeError`` naming it, before anything changes.
    Continuous actions outside their ``Box`` are not errors: the world caps them (a
    velocity at v_pref along its direction, however large and finite it is; unicycle
    speed and rotation component-wise).
    """

    metadata = {
        "name": "casn_v1",
        "render_modes": ["human", "rgb_array"],
        "render_fps": 4,
        "is_parallelizable": True,
    }

    def __init__(
        self,
        n_humans=5,
        scenario="circle_crossing",
        human_policy="orca",
        reward="casn",
        render_mode=None,
        *,
        pad_agents: bool = False,
        observation_mode: str = "dict",
        max_cycles: int | None = None,
        info_dtype: torch.dtype | None = None,
        dtype: torch.dtype = torch.float32,
        workers_as_agents: bool = False,
        layout="open",
        **config,
    ):
        if not isinstance(workers_as_agents, bool | np.bool_):
            raise ValueError(
                f"workers_as_agents: expected True or False, got {workers_as_agents!r}"
            )
        if workers_as_agents:
            config = {"episode_end": "workers", "worker_reward": "progress", **config}
        self.observation_mode = check_observation_mode(observation_mode)
        if info_dtype is not None and info_dtype not in _NUMPY_FLOAT:
            raise ValueError(
                f"info_dtype: expected None, torch.float32 or torch.float64, got {info_dtype!r}"
            )
        if dtype not in _NUMPY_FLOAT:
            raise ValueError(f"dtype: expected torch.float32 or torch.float64, got {dtype!r}")
        #: The dtype of every info entry, or None (bool flags, int64 event).
        self.info_dtype = info_dtype
        self._float = _NUMPY_FLOAT[dtype]  # the world's numpy float type
        if max_cycles is not None and (
            isinstance(max_cycles, bool) or not isinstance(max_cycles, int | np.integer)
            or max_cycles < 1
        ):  # fmt: skip
            raise ValueError(f"max_cycles: expected an int >= 1 or None, got {max_cycles!r}")
        self.max_cycles = None if max_cycles is None else int(max_cycles)
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(
                f"render_mode: unknown {render_mode!r}; choose one of "
                f"{self.metadata['render_modes']} or None"
            )
        self.config = CrowdConfig.from_kwargs(
            n_humans=n_humans, scenario=scenario, reward=reward, layout=layout, **config
        )
        # One env on the CPU: the host stepper (casn_marl.world.host), the same bits.
        self.world = HostCrowdWorld(
            self.config, batch_size=1, dtype=dtype, human_policy=human_policy
        )
        self.render_mode = render_mode
        if not isinstance(pad_agents, bool | np.bool_):
            raise ValueError(f"pad_agents: expected True or False, got {pad_agents!r}")
        self.pad_agents = bool(pad_agents)
        n = self.config.max_humans
        self.worker_agents = [f"worker_{i}" for i in range(n)]
        self.possible_agents = [ROBOT, *self.worker_agents]
        self.agents: list[str] = []
        self._slot = {name: i for i, name in enumerate(self.worker_agents)}
        self._live: set[str] = set()
        self._absent: set[str] = set()
        self.observation_spaces = {ROBOT: self._robot_observation_space()}
        self.action_spaces = {ROBOT: self._robot_action_space()}
        for name in self.worker_agents:
            self.observation_spaces[name] = self._worker_observation_space()
            self.action_spaces[name] = self._worker_action_space()
        #: The global state's space (see :meth:`state`).
        self.state_space = _box(state_dim(self.config), dtype=self._float)
        self.episode_seed: int | None = None
        # The explicit seed that started the current stream, and the episodes played in it.
        self._stream_seed: int | None = None
        self._stream_index = 0
        self._bank_next: int | None = None  # the stream index after the last prefetched run
        self._bank_run = _FIRST_PREFETCH
        # The current episode's steps, for render() and episode_frames().
        self._record = EpisodeRecord()
        self._renderer: Renderer | None = None

    # -- spaces -----------------------------------------------------------------------------
    def _robot_action_space(self) -> spaces.Space:
        cfg = self.config
        if cfg.robot_action == "discrete":
            return spaces.Discrete(N_ACTIONS)
        v = cfg.robot_v_pref
        if cfg.kinematics == "holonomic":
            return spaces.Box(-v, v, shape=(2,), dtype=np.float32)
        return spaces.Box(
            np.array([0.0, -math.pi / 4], dtype=np.float32),
            np.array([v, math.pi / 4], dtype=np.float32),
            dtype=np.float32,
        )

    def _worker_action_space(self) -> spaces.Box:
        cfg = self.config
        v = RANDOM_V_PREF[1] if cfg.randomize_attributes else cfg.human_v_pref
        return spaces.Box(-v, v, shape=(2,), dtype=np.float32)

    def _robot_observation_space(self) -> spaces.Space:
        # Masks are given by their length (int): an int8 MultiBinary-like Box.
        obstacles = self.world.obstacles is not None
        q = self.world.equipment_radius.shape[1]  # equipment slots: their rows too
        parts = {
            name: shape[0] if name.endswith("_mask") else shape
            for name, shape in robot_part_shapes(self.config, obstacles, q).items()
        }
        return self._observation_space(robot_flat_dim(self.config, obstacles, q), parts)

    def _worker_observation_space(self) -> spaces.Space:
        n = self.config.max_humans
        parts = {
            "own": (WORKER_OWN_DIM,),
            "others": (n + 1, WORKER_OTHER_DIM),
            "others_mask": n + 1,
        }
        return self._observation_space(worker_flat_dim(self.config), parts)

    def _observation_space(self, flat_dim: int, parts: dict) -> spaces.Space:
        """A flat ``Box`` of ``flat_dim`` or a ``Dict`` of ``parts`` (name -> a shape, or
        an int: a mask of that length), in the world's float dtype."""
        if self.observation_mode == "flat":
            return _box(flat_dim, dtype=self._float)
        return spaces.Dict(
            {
                name: _mask(shape) if isinstance(shape, int) else _box(*shape, dtype=self._float)
                for name, shape in parts.items()
            }
        )

    def observation_space(self, agent: str) -> spaces.Space:
        """The observation space of ``agent`` (the same object on every call)."""
        return self._space(self.observation_spaces, agent)

    def action_space(self, agent: str) -> spaces.Space:
        """The action space of ``agent`` (the same object on every call)."""
        return self._space(self.action_spaces, agent)

    def _space(self, table: dict, agent: str) -> spaces.Space:
        try:
            return table[agent]
        except KeyError:
            raise ValueError(
                f"unknown agent {agent!r}; possible agents: {self._possible_str()}"
            ) from None

    def state(self) -> np.ndarray:
        """The global state ``[(N + 1) * 14]`` (:attr:`state_space`): the robot's row, then
        every worker slot's, absent slots zeros (:func:`~casn_marl.observations.global_state`)."""
        if bool(self.world.needs_reset[0]):
            raise RuntimeError("state() before reset(): call reset() first")
        return global_state(self.world).cpu().numpy()[0]

    def _possible_str(self) -> str:
        n = len(self.worker_agents)
        return ROBOT + (f", worker_0 ... worker_{n - 1}" if n else "")

    # -- reset ------------------------------------------------------------------------------
    def reset(self, seed: int | None = None, options: dict | None = None):
        """Start an episode.

        Args:
            seed: the episode seed (it starts a new stream); None plays the next seed of
                the current stream.
            options: None, or ``{"crowd": crowd}`` to play a given crowd (a dict as
                :func:`~casn_marl.scenarios.given_crowds` takes: ``{"robot": {...},
                "workers": [...]}``; an error names the field). The seed (or the stream's
                next) then only draws the worker types a crowd leaves out. Other keys
                are ignored, with a warning naming them.

        Returns:
            ``(observations, infos)`` for ``agents`` (every possible agent with
            ``pad_agents``).
        """
        crowd = self._crowd_option(options)
        stream_seed, index, seed = self._next_seed(seed)
        if crowd is None:
            self._prefetch(stream_seed, index)
            self.world.reset(seed)
        else:
            self.world.reset_with_crowds([crowd], [seed])
        # Only once the world took it.
        self.episode_seed, self._stream_seed, self._stream_index = seed, stream_seed, index
        self._cycles = 0  # steps of this episode (max_cycles)
        active = self.world.active[0].tolist()
        self.agents = [ROBOT, *(name for name, a in zip(self.worker_agents, active) if a)]
        self._live = set(self.agents)
        self._absent = set(self.possible_agents) - self._live
        listed = self.possible_agents if self.pad_agents else self.agents

        # No step yet: the separation is the current surface-to-surface distance.
        w = self.world
        separation = w.separation_now()
        info = start_metrics(separation)
        self._record.start(w, separation, int(Event.NONE))
        observations = self._observe(listed)
        infos = self._infos(listed, info, separation)
        if self.render_mode == "human":
            self.render()
        return observations, infos

    def _prefetch(self, stream_seed: int, index: int) -> None:
        """Bank the crowds of episode ``index`` of ``stream_seed``'s stream and of the next
        ones (unseeded resets play them in order): one large batch instead of a tiny ORCA
        call per step. The run grows while the episodes stay consecutive (32, 128, then
        512 episodes), so scattered seeds cost little."""
        w = self.world
        seed = stream_seed_of(stream_seed, index)
        if w.bank is not None and bool(w.prefetched(seed)):
            return
        if (stream_seed, index) == self._bank_next:
            self._bank_run = min(4 * self._bank_run, _MAX_PREFETCH)
        else:
            self._bank_run = _FIRST_PREFETCH
        # No seed past 2**63 - 1: the run stops at the end of int64.
        k = min(self._bank_run, (2**63 - 1 - seed) // SEED_STREAM_STRIDE + 1)
        w.prefetch(stream_seed_of(seed, torch.arange(k, dtype=torch.int64)))
        self._bank_next = (stream_seed, index + k)

    @staticmethod
    def _crowd_option(options):
        """The ``"crowd"`` of ``reset``'s options, or None. Other keys are ignored with a
        warning naming them, as Gymnasium envs ignore options they do not read (PettingZoo's
        ``parallel_api_test`` resets with ``options={"options": 1}``)."""
        if options is None:
            return None
        if not isinstance(options, Mapping):
            raise ValueError(f"options: expected a dict or None, got {type(options).__name__}")
        unknown = sorted(map(str, set(options) - {"crowd"}))
        if unknown:
            warnings.warn(
                f"options: ignored key(s) {unknown}; the only option read is 'crowd'",
                stacklevel=3,
            )
        return options.get("crowd")

    def _next_seed(self, seed) -> tuple[int, int, int]:
        """``(stream seed, index in its stream, episode seed)`` of the next reset."""
        if seed is None:
            if self._stream_seed is None:
                return self._next_seed(secrets.randbits(31))
            stream_seed, index = self._stream_seed, self._stream_index + 1
            seed = stream_seed_of(stream_seed, index)
            if seed >= 2**63:
                raise ValueError(
                    f"seed: {stream_seed} + {index} * 2**32 (the next seed of the stream of "
                    f"seed {stream_seed}) does not fit in int64; reset with a seed"
                )
            return stream_seed, index, seed
        if isinstance(seed, bool) or not isinstance(seed, int | np.integer):
            raise ValueError(f"seed: expected an int or None, got {seed!r}")
        seed = int(seed)
        if not -(2**63) <= seed < 2**63:
            raise ValueError(f"seed: {seed} does not fit in int64")
        return seed, 0, seed

    # -- step -------------------------------------------------------------------------------
    def step(self, actions: Mapping):
        """Advance the episode by one ``time_step``.

        Args:
            actions: agent name -> action; the robot must act, workers may (those that do
                not follow the human policy).

        Returns:
            ``(observations, rewards, terminations, truncations, infos)`` for the agents
            that were live at the start of the step.
        """
        robot_action, worker_velocity, override = parse_actions(self, actions)
        result = self.world.step(robot_action, worker_velocity, override)
        stepped = self.agents
        terminated = bool(result.terminated.item())  # one env: .item() is the cheapest read
        self._cycles += 1
        cut = self.max_cycles is not None and self._cycles >= self.max_cycles
        truncated = bool(result.truncated.item()) or (cut and not terminated)
        event = int(result.info["event"].item())
        self._record.append(self.world, result.separation, event)

        observations = self._observe(stepped)
        infos = self._infos(stepped, result.info, result.separation)
        worker_reward = result.worker_reward[0].cpu().numpy()
        rewards = {name: float(worker_reward[self._slot[name]]) for name in stepped[1:]}
        rewards = {ROBOT: float(result.reward.item()), **rewards}
        terminations = dict.fromkeys(stepped, terminated)
        truncations = dict.fromkeys(stepped, truncated)
        arrived = []
        if self.config.episode_end == "workers":  # a worker at its goal is done alone
            at_goal = result.worker_terminated[0].numpy()
            arrived = [name for name in stepped[1:] if at_goal[self._slot[name]]]
            for name in arrived:
                terminations[name], truncations[name] = True, False
        if terminated or truncated:
            self.agents = []
            self._live = set()
        elif arrived:
            self.agents = [name for name in stepped if name not in arrived]
            self._live = set(self.agents)
        if self.render_mode == "human":
            self.render()
        return observations, rewards, terminations, truncations, infos

    # -- dicts out --------------------------------------------------------------------------
    def _observe(self, names: list[str]) -> dict:
        """Per-agent observations for ``names`` from the world's batched observations."""
        if self.observation_mode == "flat":
            return self._observe_flat(names)
        xp = self._xp()
        # Row 0 taken in numpy: cheaper than a torch index per tensor.
        robot = {k: _host(v)[0] for k, v in self.world.robot_observation(xp).items()}
        for name in _ROBOT_MASKS.intersection(robot):
            robot[name] = robot[name].astype(np.int8)
        observations = {ROBOT: robot} if ROBOT in names else {}
        workers = [name for name in names if name != ROBOT]
        if workers:
            seen = self.world.worker_observation(xp)
            own = _host(seen["own"])[0]
            others = _host(seen["others"])[0]
            mask = _host(seen["others_mask"])[0].astype(np.int8)
            for name in workers:
                i = self._slot[name]
                observations[name] = {"own": own[i], "others": others[i], "others_mask": mask[i]}
        return observations

    def _xp(self):
        """The world's host arrays for observations when it steps on the host."""
        return NUMPY if self.world.host_step else TORCH

    def _observe_flat(self, names: list[str]) -> dict:
        """Flat observations (the world's dtype) for ``names`` (:mod:`casn_marl.observations`)."""
        q = self.world.equipment_radius.shape[1]
        parts = robot_parts(self.config, self.world.obstacles is not None, q)
        robot = flatten(self.world.robot_observation(), parts, lead=1)
        observations = {ROBOT: robot.cpu().numpy()[0]} if ROBOT in names else {}
        workers = [name for name in names if name != ROBOT]
        if workers:
            rows = flatten(self.world.worker_observation(), WORKER_PARTS, lead=2)
            rows = rows.cpu().numpy()[0]  # [N, D]
            for name in workers:
                observations[name] = rows[self._slot[name]]
        return observations

    def _infos(self, names: list[str], info: dict, separation: torch.Tensor) -> dict:
        """Flat numeric infos (:data:`INFO_KEYS`, plus ``separation`` for workers): flags
        bool, ``event`` int64 and distances in the world's dtype, or all in ``info_dtype``."""
        host = lambda t: t.cpu().numpy()[0]  # env 0, indexed in numpy (cheaper than torch)
        m = self.info_dtype
        real = self._float if m is None else _NUMPY_FLOAT[m]
        flag, count = (np.bool_, np.int64) if m is None else (real, real)
        violation = host(info["violation"])
        violation_separation = host(info["violation_separation"]).astype(real)
        common = {"min_separation": real(host(info["min_separation"]))}
        for z, zone in enumerate(ZONE_NAMES):
            common[f"violation_{zone}"] = flag(violation[z])
        for z, zone in enumerate(ZONE_NAMES):
            common[f"violation_separation_{zone}"] = violation_separation[z]
        common["event"] = count(host(info["event"]))
        common["violation_equipment"] = flag(host(info["violation_equipment"]))
        common["violation_separation_equipment"] = real(
            host(info["violation_separation_equipment"])
        )
        for key in ("collision", "success", "timeout", *COLLISION_KEYS):
            common[key] = flag(host(info[key]))
        per_worker = host(separation).astype(real)
        infos = {ROBOT: common} if ROBOT in names else {}
        for name in names:
            if name != ROBOT:
                infos[name] = {**common, "separation": per_worker[self._slot[name]]}
        return infos

    # -- rendering --------------------------------------------------------------------------
    def render(self):
        """Draw the current state: ``[H, W, 3]`` uint8 in ``rgb_array`` mode, None (a
        window) in ``human`` mode, None with a warning without a render mode."""
        if self.render_mode is None:
            gymnasium.logger.warn(
                "render() called without a render_mode; pass "
                "render_mode='rgb_array' or 'human' to the constructor"
            )
            return None
        if not len(self._record):
            raise RuntimeError("render() before reset(): call reset() first")
        if self._renderer is None:
            self._renderer = Renderer(self.config, self.render_mode)
        return self._renderer.draw(self._record.snapshots(-1)[0], self.robot_path())

    def robot_path(self) -> np.ndarray:
        """``[T, 2]`` the robot's positions since the reset (T = steps + 1)."""
        return self._record.robot_path()

    def episode_frames(self) -> list[np.ndarray]:
        """Every step of the current (or just finished) episode as ``[H, W, 3]`` uint8
        frames, for :func:`~casn_marl.render.save_video`."""
        return render_frames(self._record.snapshots(), self.config)

    @property
    def _history(self) -> list:
        """Every recorded step of the episode as a render.Snapshot."""
        return self._record.snapshots()

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None


def parallel_env(*args, **kwargs) -> CASNParallelEnv:
    """The CASN crowd as a PettingZoo ``ParallelEnv``: ``CASNParallelEnv(*args,
    **kwargs)`` (its arguments: :class:`CASNParallelEnv`)."""
    return CASNParallelEnv(*args, **kwargs)


def env(*args, **kwargs):
    """The AEC version of :func:`parallel_env` (``parallel_to_aec``), with its
    arguments."""
    return parallel_to_aec(CASNParallelEnv(*args, **kwargs))


# The factories take the class's arguments: say so to inspect.signature (help, IDEs).
parallel_env.__signature__ = env.__signature__ = inspect.signature(CASNParallelEnv)
