"""The TorchRL view: :class:`CASNEnv`, a natively batched ``EnvBase`` over one CrowdWorld.

``CASNEnv(num_envs)`` steps ``num_envs`` environments as one
:class:`~casn_marl.world.world.CrowdWorld`; the world computes everything (motion, separations,
reward, metrics), this module only lays the tensors out as TensorDicts.

Key layout (``B = num_envs``, ``N = max_humans``, ``k`` columns per worker row). It follows
``PettingZooWrapper(casn_marl.parallel_env(...), use_mask=True)``'s groups (``"robot"``
with an agent dim of 1, ``"worker"``) with an env batch dim in front. The infos differ:
the three zones are one ``[3]`` vector (the PettingZoo infos have ``violation_small``
etc.), there are no worker infos and no ``("robot", "mask")`` (the robot is always live).

| key | shape | dtype |
|---|---|---|
| ``("robot", "observation", "robot_state")`` | ``[B, 1, 6]`` | float |
| ``("robot", "observation", "workers")`` | ``[B, 1, N, k]`` | float |
| ``("robot", "observation", "worker_mask")`` | ``[B, 1, N]`` | bool |
| ``("robot", "observation", "obstacles")``, a site only | ``[B, 1, K, k]`` | float |
| ``("robot", "observation", "obstacle_mask")``, a site only | ``[B, 1, K]`` | bool |
| ``("robot", "observation", "lidar")``, a site with a lidar | ``[B, 1, L]`` | float |
| ``("robot", "action")`` | ``[B, 1]``, one of 81 | int64 |
| ``("robot", "reward")`` | ``[B, 1, 1]`` | float |
| ``("robot", "done" / "terminated" / "truncated")`` | ``[B, 1, 1]`` | bool |
| ``"done" / "terminated" / "truncated"`` | ``[B, 1]`` | bool |
| ``("robot", "info", name)``, per step (below) | ``[B, 1, ...]`` | |
| ``("robot", "episode", name)``, on the done step | ``[B, 1, ...]`` | |
| ``("curriculum", "stage" / "n_humans")`` | ``[B]`` | int64 |
| ``("curriculum", "replay")`` | ``[B]`` | bool |

With ``robot_action="continuous"`` the robot action is a ``[B, 1, 2]`` velocity (or
speed and rotation for the unicycle). With ``workers_as_agents=True`` a ``"worker"`` group
joins: ``("worker", "observation", "own" [B, N, 12] | "others" [B, N, N + 1, 5] |
"others_mask" [B, N, N + 1])``, ``("worker", "mask") [B, N]`` (active slots),
``("worker", "action") [B, N, 2]`` velocities that replace the scripted policy,
``("worker", "reward") [B, N, 1]`` and the worker dones ``[B, N, 1]``.
:meth:`CASNEnv.human_policy_module` gives the scripted policy as a TensorDict module
that writes ``("worker", "action")``, for MARL and ablations.

Per-step info (``("robot", "info", ...)``): ``min_separation [B, 1]``,
``violation [B, 1, 3]`` bool (small, medium, large), ``violation_separation [B, 1, 3]``,
``collision | success | timeout [B, 1]`` bool, what a collision hit
``collision_worker | collision_equipment | collision_obstacle [B, 1]`` bool, ``event [B, 1]``
(:class:`~casn_marl.metrics.Event`), ``episode_seed [B, 1]``. Per episode
(``("robot", "episode", ...)``, :data:`~casn_marl.metrics.EPISODE_KEYS`, zeros except
on the step that ends the episode): ``success | collision | timeout``, ``nav_time`` (s),
``steps``, ``violation_steps [3]``, ``violation_separation_sum [3]``,
``discounted_return``, ``collision_worker | collision_equipment | collision_obstacle``.
On a layout with obstacles (the world's :attr:`~casn_marl.world.CrowdWorld.obstacles`) the
robot also observes them, as ``config.robot_obstacle_view`` says: the ``K =
obstacle_rows`` nearest segments as rows of the workers' columns, and/or a lidar of ``L =
lidar_beams`` ranges (:mod:`casn_marl.world.obstacles`); the flat observation appends them
in that order (:func:`~casn_marl.observations.robot_part_shapes`). The paper's table row of a batch of collected data is:

```python
episodes = data["next", "robot", "episode"][data["next", "done"]]
casn_marl.metrics.summarize(episodes)
```

Seeding: env ``b``'s ``k``-th automatic episode (``k = 0, 1, ...``) gets the episode seed
``seed + k * num_envs + b``, so every episode of one env object has its own seed and the
first reset of ``CASNEnv(500, seed=1000)`` plays CrowdNav's test cases 1000-1499.
``seed=None`` draws the base from torch's global RNG (reproducible under
``torch.manual_seed``). :meth:`~torchrl.envs.EnvBase.set_seed` restarts the scheme
from a new base (counters back to 0). Explicit seeds bypass the counters:
``env.reset_with_seeds(seeds)`` or a root ``"episode_seed" [B]`` entry in the reset
TensorDict (read where ``"_reset"`` is set). An env built inside worker ``w`` of a
TorchRL ``ParallelEnv`` (e.g. ``ParallelEnv(4, EnvCreator(lambda: CASNEnv(8, seed=0)))``)
starts from :func:`~casn_marl.seeds.worker_stream` ``(seed, w) = seed + w * 2**29``
instead (:attr:`parallel_worker`), so the workers never replay each other's crowds;
worker 0 plays ``seed``'s. When several collector workers build their env with the same
``seed``, give each a different one (e.g. ``create_env_kwargs``) or call
``collector.set_seed(...)``, else their episodes repeat each other.

Curriculum: pass a :class:`~casn_marl.curriculum.DensityCurriculum` (or a TOML path);
each reset draws its env's worker count from the curriculum's stage as of that reset, so a
promotion never touches a running episode. A stage may also change the scenario, the type
mix and the layout: the env's episode then starts from that stage's config (a replay from
the earlier stage's), and :attr:`CASNEnv.episode_layouts` says which layout each env
plays. See :mod:`casn_marl.curriculum` for how the trainer process decides and tells the
env (also through ``MultiSyncCollector``).
"""

from __future__ import annotations

import sys
from os import PathLike

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.envs import EnvBase

from ..curriculum import DensityCurriculum
from ..humans import make_human_policy
from ..metrics import STEP_INFO_KEYS, start_metrics
from ..observations import check_observation_mode
from ..seeds import batch_seeds, worker_stream
from . import checks
from .env_state import STATE_KEYS, carried_outcomes, carried_step, env_state, load_env_state
from .human_policy import HumanPolicyModule
from .keys import Frame, Layout, key_table
from .observation_carry import keep_observation, kept_observation, observation_after_reset
from .prefetch import Prefetcher
from .world_setup import make_world, reset_from_curriculum, world_config

__all__ = ["CASNEnv", "HumanPolicyModule"]

#: Per-step info entries under ``("robot", "info")``: the core's ``StepResult.info`` keys.
INFO_KEYS = STEP_INFO_KEYS
# The functions in which TorchRL's ParallelEnv workers build their env (worker_idx local).
_PARALLEL_WORKERS = ("_run_worker_pipe_shared_mem", "_run_worker_pipe_direct")


def parallel_worker_index(depth: int = 40) -> int | None:
    """The index of the TorchRL ``ParallelEnv`` worker whose env is being built on this
    call stack (its ``worker_idx``), or None outside one."""
    frame = sys._getframe(1)
    for _ in range(depth):
        if frame is None:
            return None
        if frame.f_code.co_name in _PARALLEL_WORKERS and "torchrl" in frame.f_code.co_filename:
            index = frame.f_locals.get("worker_idx")
            return int(index) if isinstance(index, int) else None
        frame = frame.f_back
    return None


class CASNEnv(EnvBase):
    """CrowdNav's crossing with construction workers, ``num_envs`` at once, for TorchRL.

    Args:
        num_envs: B, the env batch size.
        n_humans: workers per env: an int, or a sequence each env draws from (by its
            episode seed) at every reset. Ignored when a curriculum is given.
        max_humans: worker slots N (observations are padded to it, with a mask). None
            (default): with ``workers_as_agents``, the largest count of ``n_humans`` (or
            of the curriculum's stages), so the ``"worker"`` group holds exactly the
            agents asked for; robot-only, 10 (or that count, if larger). Padded slots
            (a larger ``max_humans``) are inactive: ``("worker", "mask")`` says which.
        device: torch device of the world and of every TensorDict.
        seed: base of the episode seeds (see the module docstring); None draws one.
        human_policy: the scripted workers (a name from
            :func:`~casn_marl.humans.available_human_policies`, a policy or a module);
            it runs inside ``_step`` unless ``workers_as_agents`` gives the actions.
        reward: ``"casn"`` (eq. 4, per-type zones) or ``"uniform"`` (CrowdNav).
        workers_as_agents: add the ``"worker"`` group; its ``("worker", "action")``
            velocities ``[B, N, 2]`` override the human policy for every worker. It also
            defaults two config fields to the multi-agent mode (pass them to override):
            ``episode_end="workers"`` (each worker is done at its goal, the episode ends
            when all are or at the timeout; the robot's success or collision no longer
            ends it) and ``worker_reward="progress"`` (a dense worker reward, see
            :func:`~casn_marl.world.rules.worker_step`).
        worker_group: the name of the workers' group (``"worker"``); ``"agents"`` gives
            the keys of VMAS scripts (TorchRL's ``mappo_ippo.py``): ``("agents",
            "observation")``, ``("agents", "action")``, ...
        curriculum: a :class:`~casn_marl.curriculum.DensityCurriculum` or the path of a
            curriculum TOML file; it then sets each env's worker count at reset.
        dtype: floating dtype of the world (``torch.float32`` or ``torch.float64``).
        validate_inputs: check, before anything changes, every step's actions (present,
            on the env's device, of a numeric dtype and the spec's shape; discrete
            indices in ``[0, 81)``; continuous and worker velocities finite) and every
            reset's ``"_reset"`` masks (bool, of the done spec's shape) and
            ``"episode_seed"`` (integers, ``[B]``); a ``ValueError`` names the key, the
            env index and the value (``casn_marl.torchrl.checks``; one reduction per
            key, its cost measured by ``benchmarks/validation.py``); set False (or the
            attribute ``validate_inputs``) in trusted loops.
        observation_mode: ``"dict"`` (the nested parts above) or ``"flat"``:
            ``("robot", "observation") [B, 1, 6 + N * (k + 1)]`` and ``("worker",
            "observation") [B, N, 12 + (N + 1) * 6]``, the parts concatenated
            (:mod:`casn_marl.observations`), for ``MultiAgentMLP`` and other MLP clients.
        robot_policy: with ``workers_as_agents``, a scripted robot for worker-only
            learning: ``"orca"`` (:class:`~casn_marl.robot_policies.ORCARobot`; the robot
            then commands continuous velocities), ``"static"`` (it stands still) or a
            callable mapping the :class:`~casn_marl.world.world.CrowdWorld` to robot actions
            (``[B]`` indices or ``[B, 2]``, as :func:`~casn_marl.evaluation.evaluate`'s
            ``act``). The robot's action and reward then leave the specs; only the
            ``"worker"`` group acts. None: the step's input holds the robot's action.
        info_dtype: None (bool flags, int64 counts and events, the world's float dtype
            for distances) or ``torch.float32`` / ``torch.float64``: every
            ``("robot", "info")`` and ``("robot", "episode")`` entry in that dtype, as
            ``PettingZooWrapper`` gives infos (loggers that average every entry, e.g.
            TorchRL's MAPPO example, need it). ``episode_seed`` then moves to
            ``("robot", "episode_seed")`` (int64: a float cannot hold every seed). With
            ``workers_as_agents``, the same info entries (a worker's own
            ``collision_worker`` in place of the robot's) also come as ``("worker",
            "info")`` ``[B, N, ...]`` (each env's values for each of its workers), where
            that example's logging reads its group's infos.
        max_steps: VMAS's horizon (``VmasEnv(max_steps=...)``): every episode times out
            (is truncated) after at most this many steps (an int >= 2), CrowdNav's
            timeout (``config.max_steps``, 97 steps) still applying; it shortens
            ``config.time_limit`` to fit, and :attr:`max_steps` gives the result.
        layout: the site (:mod:`casn_marl.layouts`): a shipped name (``"open"``, the
            default, CrowdNav's circle; ``"corridor"``, ``"room"``, ``"site"``) or a layout
            TOML file; a bad one raises ``ValueError`` naming ``layout`` and the file. A
            curriculum stage's ``layout`` replaces it for the episodes drawn from that
            stage (:attr:`episode_layouts`).
        **config: any other :class:`~casn_marl.config.CrowdConfig` field; an unknown
            name raises ``ValueError`` naming it.

    Clipping: continuous velocities and worker velocities of any finite size are capped at
    v_pref along their direction (unicycle speed and rotation component-wise); this is
    their meaning, not an error. ``seed`` is an int of ``[-2**63, 2**63)``; every seed gives
    its own crowd, and the automatic seeds ``seed + k * num_envs + b`` wrap around within
    int64.
    """

    # The world is stateful and batch-locked: one TensorDict row per env.
    batch_locked = True

    def __init__(
        self,
        num_envs: int,
        n_humans=5,
        max_humans: int | None = None,
        device="cpu",
        seed: int | None = None,
        human_policy="orca",
        reward: str = "casn",
        *,
        workers_as_agents: bool = False,
        curriculum: DensityCurriculum | str | PathLike | None = None,
        dtype: torch.dtype = torch.float32,
        validate_inputs: bool = True,
        observation_mode: str = "dict",
        robot_policy=None,
        info_dtype: torch.dtype | None = None,
        max_steps: int | None = None,
        worker_group: str = "worker",
        layout: str | PathLike = "open",
        **config,
    ):
        self.observation_mode = check_observation_mode(observation_mode)
        num_envs, device = checks.check_arguments(
            num_envs,
            device,
            seed,
            workers_as_agents,
            curriculum,
            dtype,
            validate_inputs,
            info_dtype,
        )
        #: The dtype of every info and episode entry, or None (bool flags, int64 counts).
        self.info_dtype = info_dtype
        self.worker_group = checks.group_name(worker_group)
        world = dict(config, n_humans=n_humans, max_humans=max_humans, reward=reward)
        world["layout"] = layout
        cfg, curriculum, self.robot_policy, self._stage_configs = world_config(
            num_envs, workers_as_agents, robot_policy, curriculum, max_steps, world
        )
        super().__init__(device=device, batch_size=torch.Size([num_envs]))
        self.num_envs = num_envs
        self.workers_as_agents = bool(workers_as_agents)
        #: Check each step's actions and each reset's masks and seeds before anything
        #: changes (see the class docstring); False skips the checks in trusted loops.
        self.validate_inputs = bool(validate_inputs)
        # Set by load_state_dict: the next reset continues the restored episodes.
        self._resume_pending = False
        # Set by reset_with_crowds for the reset it runs through TorchRL's reset().
        self._pending_crowds: list | None = None
        self.curriculum = curriculum
        self.world = make_world(cfg, curriculum, num_envs, self.device, dtype, human_policy)
        self.config = cfg
        # Banks the crowds of the coming automatic episodes (torchrl/prefetch.py).
        self._prefetch = Prefetcher(self.world, num_envs, self.workers_as_agents)
        self.dtype = dtype
        self._set_seed(seed)
        #: The TorchRL ``ParallelEnv`` worker this env was built in, or None; its episode
        #: seeds then follow :func:`~casn_marl.seeds.worker_stream`.
        self.parallel_worker = parallel_worker_index()
        if self.parallel_worker:
            self.seed_base = worker_stream(self.seed_base, self.parallel_worker)
        b = num_envs
        i64 = dict(dtype=torch.int64, device=self.device)
        self._terminated = torch.zeros(b, dtype=torch.bool, device=self.device)
        self._truncated = torch.zeros(b, dtype=torch.bool, device=self.device)
        self._stage = torch.zeros(b, **i64)
        self._source = torch.full((b,), -1, **i64)  # each episode's stage config (-1: none)
        self._n_humans = torch.zeros(b, **i64)
        self._replay = torch.zeros(b, dtype=torch.bool, device=self.device)
        self._last_output: TensorDictBase | None = None
        self._last_step = self._resumed_step = None  # see env_state's last_step
        self._last_worker_info: dict | None = None  # the last step's worker events
        self._carry = torch.zeros(0, dtype=torch.int64, device=self.device)  # carried_outcomes
        self._kept_obs = None  # observation_carry
        self._make_specs()

    # -- specs ------------------------------------------------------------------------------
    def _make_specs(self) -> None:
        """The specs of one env, unbatched (TorchRL expands them to ``[B]``, as its own
        VMAS and PettingZoo wrappers do), from the key table (``casn_marl.torchrl.keys``)
        that also builds every output, and the zero templates of a reset."""
        self._layout = Layout(*key_table(self), self.batch_size, self.device)
        specs = self._layout.specs()
        self.full_observation_spec_unbatched = specs["observation"]
        self.full_action_spec_unbatched = specs["action"]
        self.full_reward_spec_unbatched = specs["reward"]
        self.full_done_spec_unbatched = specs["done"]
        # Zero entries of a reset's output, from the specs ([B] leading dims, no agent dim).
        robot = self.full_observation_spec["robot"]
        self._info_zero = {k: robot["info"][k].zero().squeeze(1) for k in INFO_KEYS}
        self._episode_zero = {k: v.squeeze(1) for k, v in robot["episode"].zero().items()}

    # -- seeding ----------------------------------------------------------------------------
    def _set_seed(self, seed: int | None) -> None:
        """Restart the episode-seed scheme at ``seed`` (None: a base from torch's RNG)."""
        if seed is None:
            seed = int(torch.randint(2**31, 2**40, ()))
        self.seed_base = checks.check_int("seed", seed)
        self._episode_counter = torch.zeros(self.num_envs, dtype=torch.int64, device=self.device)

    def next_seeds(self, env_ids: torch.Tensor) -> torch.Tensor:
        """The next automatic episode seeds ``[E]`` of ``env_ids`` ``[E]`` (advances them)."""
        seeds = batch_seeds(self.seed_base, self._episode_counter[env_ids], self.num_envs, env_ids)
        self._episode_counter[env_ids] += 1
        return seeds

    # -- checkpoints ------------------------------------------------------------------------
    def state_dict(self, *args, **kwargs) -> dict:
        """The running episodes, the seed counters and the curriculum, for checkpoints
        (``casn_marl.torchrl.env_state``)."""
        return env_state(self)

    def load_state_dict(self, state: dict, strict: bool = True) -> None:
        """Restore :meth:`state_dict`. The next full ``reset()`` (a collector's first)
        continues the restored episodes instead of starting new ones, so a resumed run
        collects exactly what the interrupted one would have.

        The state is one whole: with ``strict=True`` a missing or unknown key raises a
        ``ValueError`` naming it; with ``strict=False`` an incomplete state (TorchRL's
        ``EnvCreator`` hands each ``ParallelEnv`` worker its template env's state with the
        tensors stripped) is ignored whole, so that every worker keeps its own crowds and
        seeds. Nothing changes before the checks pass.
        """
        load_env_state(self, state, strict)

    @staticmethod
    def state_dict_keys() -> tuple[str, ...]:
        """The keys of :meth:`state_dict`."""
        return STATE_KEYS

    # -- curriculum hook ----------------------------------------------------------------------
    def set_curriculum_stage(self, stage: int) -> None:
        """Switch the curriculum to ``stage``; it applies at each env's next reset.

        The trainer calls this (through :meth:`DensityCurriculum.sync
        <casn_marl.curriculum.DensityCurriculum.sync>`) when its curriculum advances.
        """
        if self.curriculum is None:
            raise RuntimeError("set_curriculum_stage: this env has no curriculum")
        self.curriculum.set_stage(stage)

    # -- reset ------------------------------------------------------------------------------
    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        if tensordict is not None and self.validate_inputs:
            checks.check_reset_input(self, tensordict)
        b = self.num_envs
        mask = None
        if tensordict is not None:
            for key in self.reset_keys:
                value = tensordict.get(key, None)
                if value is not None:
                    value = value.reshape(b, -1).any(-1)
                    mask = value if mask is None else mask | value
        if mask is None and self._resume_pending:
            self._resume_pending = False  # continue the episodes load_state_dict restored
            return self._output(None, torch.arange(0, device=self.device), self._resumed_step)
        if mask is None:
            env_ids = torch.arange(b, device=self.device)
        else:
            env_ids = mask.nonzero().squeeze(1)
        kept = kept_observation(self.world, self._kept_obs, env_ids)  # before the reset
        if env_ids.numel():
            explicit = None if tensordict is None else tensordict.get("episode_seed", None)
            if explicit is not None:
                seeds = explicit.to(self.device, torch.int64).reshape(b)[env_ids]
            else:
                seeds = self.next_seeds(env_ids)
            # Envs whose episode ended: their reset repeats that step's outcomes.
            self._carry = env_ids[(self._terminated | self._truncated)[env_ids]]
            self._start_episodes(seeds, env_ids)
        return self._output(None, env_ids, kept=kept)

    def reset_with_seeds(self, seeds, env_ids=None) -> TensorDictBase:
        """Start episodes with explicit seeds (e.g. CrowdNav's test seeds 1000-1499).

        Args:
            seeds: ``[E]`` episode seeds (``E = B`` when ``env_ids`` is None).
            env_ids: ``[E]`` envs to reset; the others keep their running episodes.

        Returns:
            The reset TensorDict ``[B]`` (every env's current observation).
        """
        b = self.num_envs
        seeds = checks.int_tensor("seeds", seeds, self.device)
        if env_ids is None:
            env_ids = torch.arange(b, device=self.device)
        env_ids = checks.int_tensor("env_ids", env_ids, self.device)
        checks.checked_env_ids(env_ids, b)
        if seeds.shape != env_ids.shape:
            raise ValueError(
                f"seeds: expected shape {list(env_ids.shape)}, got {list(seeds.shape)}"
            )
        partial = env_ids.numel() < b
        if partial and self._last_output is None:
            raise RuntimeError("reset_with_seeds: reset every env once before a partial reset")
        full = torch.zeros(b, dtype=torch.int64, device=self.device)
        full[env_ids] = seeds
        reset = torch.zeros(b, 1, dtype=torch.bool, device=self.device)
        reset[env_ids] = True
        # The running envs' last entries travel in the input so that reset keeps them.
        td = (
            self._last_output.clone(False)
            if partial
            else TensorDict(batch_size=self.batch_size, device=self.device)
        )
        td.set("episode_seed", full)
        td.set("_reset", reset)
        return self.reset(td)

    def reset_with_crowds(self, crowds, env_ids=None, seeds=None) -> TensorDictBase:
        """Start episodes from given crowds (a dataset's scenario, another simulator's
        test case, a hand-made corner case) instead of sampled ones.

        Args:
            crowds: ``E`` crowd dicts, as :func:`~casn_marl.scenarios.given_crowds` takes
                (``{"robot": {"position", "goal", "v_pref", "radius"}, "workers": [...]}``);
                an error names the crowd's index and the field, before anything changes.
            env_ids: ``[E]`` envs to reset (default: all B, ``E = B``).
            seeds: ``[E]`` episode seeds, reported and drawing the worker types a crowd
                leaves out (default: the envs' next automatic seeds).

        Returns:
            The reset TensorDict ``[B]``. The curriculum does not apply to given crowds.
        """
        ids = (
            torch.arange(self.num_envs)
            if env_ids is None
            else checks.int_tensor("env_ids", env_ids, "cpu")
        )
        checks.checked_env_ids(ids, self.num_envs)
        checks.check_crowds(self.config, crowds, ids.numel())  # before anything changes
        if seeds is None:
            seeds = self.next_seeds(ids.to(self.device))
        # The reset visits its envs in ascending order: the crowds follow them there.
        self._pending_crowds = [crowds[i] for i in ids.argsort().tolist()]
        try:
            return self.reset_with_seeds(seeds, env_ids)
        finally:
            self._pending_crowds = None

    def _start_episodes(self, seeds: torch.Tensor, env_ids: torch.Tensor) -> None:
        """Reset the world for ``env_ids`` ``[E]`` with ``seeds`` ``[E]`` (from the crowds
        of :meth:`reset_with_crowds` when it is the caller)."""
        stage, source = torch.zeros_like(env_ids), torch.full_like(env_ids, -1)
        replay = torch.zeros_like(env_ids, dtype=torch.bool)
        crowds = self._pending_crowds
        if crowds is not None:
            self.world.reset_with_crowds(crowds, seeds, env_ids)
        elif self.curriculum is None:
            self._prefetch(seeds, env_ids, self.seed_base, self._episode_counter)
            self.world.reset(seeds, env_ids)
        else:
            stage, source, replay = reset_from_curriculum(self, seeds, env_ids)
        # Out of place, so that no earlier output can see the new values.
        self._stage = self._stage.index_put((env_ids,), stage)
        self._source = self._source.index_put((env_ids,), source)
        self._replay = self._replay.index_put((env_ids,), replay)
        self._n_humans = self._n_humans.index_put((env_ids,), self.world.active[env_ids].sum(1))
        self._terminated = self._terminated.index_put((env_ids,), torch.zeros_like(replay))
        self._truncated = self._truncated.index_put((env_ids,), torch.zeros_like(replay))

    # -- step -------------------------------------------------------------------------------
    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        if self.validate_inputs:
            return self._output(self.world.step(*checks.checked_actions(self, tensordict)))
        b = self.num_envs
        if self.robot_policy is not None:
            action = checks.scripted_robot_action(self)
        else:
            action = checks.required(self, tensordict, ("robot", "action"))
            discrete = self.config.robot_action == "discrete"
            action = action.reshape(b) if discrete else action.reshape(b, 2)
        worker_velocity = (
            checks.required(self, tensordict, (self.worker_group, "action"))
            if self.workers_as_agents
            else None
        )
        return self._output(self.world.step(action, worker_velocity))

    def _output(self, result, env_ids=None, resumed=None, kept=None) -> TensorDictBase:
        """The TensorDict of the world's current state after a step's ``result``, or after
        the reset of ``env_ids`` ``[E]`` (``result`` None), laid out by the key table.
        ``resumed``: the info and episode entries to repeat (``env_state.last_step``);
        ``kept``: the observation before that reset, still valid for the other envs.

        Each output owns its tensors: none aliases the env's state (the world updates
        some of it in place at reset), so collected data never changes afterwards.
        """
        b, world, frame = self.num_envs, self.world, Frame()
        frame.env = self
        frame.obs = observation_after_reset(world, kept, env_ids)
        self._kept_obs = keep_observation(world, frame.obs) if b > 1 else None
        frame.wobs = world.worker_observation() if self.workers_as_agents else None
        if result is None:
            live = torch.zeros(b, dtype=torch.bool, device=self.device)
            terminated, truncated = self._terminated.clone(), self._truncated.clone()
            frame.reward = frame.worker_reward = None  # TorchRL wants no reward at reset
            info, frame.worker_info = carried_outcomes(self, self._reset_info(env_ids))
            episode = self._episode_template()
        else:
            live = result.live
            # Frozen (already finished) envs keep reporting their end.
            terminated = result.terminated | (~live & self._terminated)
            truncated = result.truncated | (~live & self._truncated)
            self._terminated, self._truncated = terminated.clone(), truncated.clone()
            frame.reward, frame.worker_reward, info = (
                result.reward,
                result.worker_reward,
                result.info,
            )
            frame.worker_info = self._last_worker_info = result.worker_info
            ended = (terminated | truncated) & live
            episode = {
                k: torch.where(ended.view(b, *(1,) * (v.ndim - 1)), v, torch.zeros_like(v))
                for k, v in result.episode.items()
            }
        if self.info_dtype is None:
            info = dict(info, episode_seed=world.seed.clone())
        else:
            m = self.info_dtype
            info = {k: info[k].to(m) for k in INFO_KEYS}
            episode = {k: v.to(m) for k, v in episode.items()}
        frame.done, frame.terminated, frame.truncated = (
            terminated | truncated,
            terminated,
            truncated,
        )
        if resumed is not None:
            info, episode = resumed["info"], resumed["episode"]
        frame.info, frame.episode = info, episode
        partial = None if result is not None or resumed is not None else env_ids
        self._last_step = carried_step(self._last_step, info, episode, partial)
        self._last_output = self._layout.output(frame)
        return self._last_output

    def _reset_info(self, env_ids: torch.Tensor) -> dict[str, torch.Tensor]:
        """Infos before any step of the envs ``env_ids`` ``[E]``
        (:func:`~casn_marl.metrics.start_metrics`, as the PettingZoo view).

        Rows of the other envs are zeros: a partial reset keeps their entries.
        """
        start = start_metrics(self.world.separation_now(env_ids))
        out = {k: v.clone() for k, v in self._info_zero.items()}
        for k in INFO_KEYS:
            out[k][env_ids] = start[k].to(out[k].dtype)
        return out

    def _episode_template(self) -> dict[str, torch.Tensor]:
        """Zero per-episode entries (steps that end no episode)."""
        return {k: v.clone() for k, v in self._episode_zero.items()}

    # -- scripted workers as a module -------------------------------------------------------
    def human_policy_module(self, policy=None) -> HumanPolicyModule:
        """The scripted worker policy as a TensorDict module, for ``workers_as_agents``.

        Args:
            policy: a human-policy spec (name, policy, callable); default: this env's.

        Returns:
            A :class:`HumanPolicyModule` reading the ``"worker"`` observation and writing
            ``("worker", "action")``; chained after a robot policy it reproduces the
            default env exactly.
        """
        if self.observation_mode == "flat":
            raise ValueError(
                "human_policy_module: it reads the named observation parts; build the env "
                "with observation_mode='dict'"
            )
        if policy is None:
            policy = self.world.human_policy
        else:
            policy = make_human_policy(policy, self.config)
        return HumanPolicyModule(policy, self.config, self.worker_group, self.world)

    @property
    def episode_layouts(self) -> list[str]:
        """``[B]`` the layout each env's episode started in: its curriculum stage's (the
        stage it drew from), else :attr:`config`'s."""
        stages = self.curriculum.layouts(self.config.layout) if self.curriculum else ()
        return [stages[s] if s >= 0 else self.config.layout for s in self._source.tolist()]

    @property
    def max_steps(self) -> int:
        """Steps after which every episode has ended (CrowdNav's 24 s timeout)."""
        return self.config.max_steps

    # -- multi-agent conventions ------------------------------------------------------------
    @property
    def group_map(self) -> dict[str, list[str]]:
        """The acting groups and their agents, as ``PettingZooWrapper.group_map``:
        ``{"robot": ["robot_0"]}`` and, with ``workers_as_agents``, ``"worker":
        ["worker_0", ...]`` (N names); a scripted robot (``robot_policy``) is no group."""
        groups = {} if self.robot_policy is not None else {"robot": ["robot_0"]}
        if self.workers_as_agents:
            groups[self.worker_group] = [f"worker_{i}" for i in range(self.config.max_humans)]
        return groups

    @property
    def n_agents(self) -> int:
        """The number of acting agents over :attr:`group_map` (N for worker-only
        learning, so that ``MultiAgentMLP(n_agents=env.n_agents)`` fits the group)."""
        return sum(len(names) for names in self.group_map.values())

    def render(
        self, mode: str = "rgb_array", env_index: int = 0, agent_index_focus=None
    ) -> np.ndarray:
        """``[H, W, 3]`` uint8: env ``env_index`` as it is now (the PettingZoo view's
        drawing). The keywords are ``VmasEnv.render``'s, so that VMAS scripts'
        ``env.render(mode="rgb_array", agent_index_focus=None)`` works: ``mode`` must be
        ``"rgb_array"`` and ``agent_index_focus`` None (the whole scene is drawn)."""
        from ..render import Renderer, snapshot

        env_index = checks.render_arguments(mode, env_index, agent_index_focus, self.num_envs)
        if getattr(self, "_renderer", None) is None:
            self._renderer = Renderer(self.config, "rgb_array")
        return self._renderer.draw(snapshot(self.world, env=env_index))
