"""CrowdNav's SARL action choice, batched: a one-step lookahead over the 81 robot actions.

TorchRL has value networks, replay buffers and target-network updaters (used as is by
the trainer), but no model-based action selection: SARL's policy is not an argmax over a
Q-network but over ``r(s, a) + gamma^(dt v_pref) V(s')`` for every candidate action ``a``,
with ``s'`` the state the *world* would produce. That is hand-written here, as tensors:

- the workers' next commands are computed **once** per step (they ignore the robot, so
  they do not depend on the candidate; ``CrowdWorld.worker_commands``, which the world's
  next step reuses instead of running ORCA again), and propagated as
  CrowdNav's ``get_next_observable_state`` does: position + v dt, velocity v;
- the robot is propagated under all 81 actions at once
  (``CrowdWorld.candidate_actions``) by the world's own step,
  :func:`~casn_marl.world.rules.transition`, with ``[B, 81]`` leading dims (CrowdNav's lookahead
  is its ``step`` with ``update=False``), and the 81 next observations come from
  ``robot_observation``;
- the ``B x 81`` candidates go through the value network in **one** call.

CrowdNav's ``MultiHumanRL.predict`` (with ``query_env = true``, its training setting)
scores every candidate as ``reward + gamma^(dt v_pref) V(next)``, *without* special-casing
terminal candidates (success, collision, timeout all bootstrap); this module follows it.
Its training target, by contrast, does treat the last transition as terminal
(:func:`sarl_value_target`). CrowdNav's ``reach_destination`` shortcut (stop at the goal)
is not needed: our episodes end on success.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModuleBase

from ..models import drop_empty_slots, merge_rows, network_keys, observation_keys
from ..world import CrowdWorld, transition
from ..world import observe_robot as robot_observation

__all__ = [
    "LookaheadResult",
    "TERMINAL_SCORES",
    "sarl_lookahead",
    "sarl_value_target",
    "evaluate_value",
    "CompiledValue",
]

#: How :func:`sarl_lookahead` scores a candidate that ends the episode.
TERMINAL_SCORES = ("bootstrap", "reward")


@dataclass
class LookaheadResult:
    """What :func:`sarl_lookahead` returns.

    Attributes:
        action: ``[B]`` int64, the chosen action (epsilon-greedy when asked).
        greedy_action: ``[B]`` int64, the argmax of ``scores`` (-1 for an env left
            unscored under ``score_explored=False``).
        scores: ``[B, A]`` ``reward + gamma^(dt v_pref) V(next)`` per candidate (the
            reward alone for an ending candidate under ``terminal_scores="reward"``; NaN
            in an env left unscored).
        reward: ``[B, A]`` each candidate's reward (eq. 4, with CrowdNav's precedence).
        terminal: ``[B, A]`` bool, candidates that would end the episode.
        worker_velocity: ``[B, N, 2]`` the workers' commands used; pass them to
            ``world.step(action, worker_velocity=...)`` so the step matches the lookahead
            without a second policy call.
    """

    action: torch.Tensor
    greedy_action: torch.Tensor
    scores: torch.Tensor
    reward: torch.Tensor
    terminal: torch.Tensor
    worker_velocity: torch.Tensor


#: Frames per value-network call in :func:`evaluate_value`. The lookahead scores B x 81
#: candidate states; one call over all of them streams activations of hundreds of MB
#: through memory (B = 1,024, 10 workers: 500 MB a layer), while chunks this size stay in
#: cache. The results are the same; see docs/training.md for the gain.
VALUE_CHUNK_FRAMES = 4096


def evaluate_value(
    value_net,
    observation: dict[str, torch.Tensor],
    group: str = "robot",
    chunk_frames: int = VALUE_CHUNK_FRAMES,
) -> torch.Tensor:
    """``V`` of observations with any leading dims ``[...]`` -> ``[...]``.

    Args:
        value_net: a :class:`~casn_marl.models.SARLValueNet`-like module called as
            ``net(robot_state, workers, worker_mask) -> [..., 1]``, or a TensorDict module
            reading ``(group, "observation", ...)`` (e.g. from
            :func:`~casn_marl.models.make_value_module`).
        observation: ``robot_state [..., 6]``, ``workers [..., N, k]``, ``worker_mask [..., N]``.
        group: the TensorDict group, for TensorDict modules.
        chunk_frames: at most this many observations per network call (>= 1).
    """
    if chunk_frames < 1:
        raise ValueError(f"evaluate_value: chunk_frames must be >= 1, got {chunk_frames}")
    # The three parts, then the extra row groups (obstacles) where observed.
    extra = network_keys(group)[len(observation_keys(group)) :]
    keys = [*observation_keys(group), *(k for k in extra if k[-1] in observation)]
    args = [observation[k[-1]] for k in keys]
    lead = args[0].shape[:-1]
    flat = [a.reshape(-1, *a.shape[len(lead) :]) for a in args]  # [M, ...]

    def call(*rows):  # -> [m]
        if isinstance(value_net, TensorDictModuleBase):
            td = TensorDict(dict(zip(keys, rows)), batch_size=rows[0].shape[:1])
            return value_net(td).get(value_net.out_keys[0]).squeeze(-1)
        return value_net(*rows).squeeze(-1)

    if flat[0].shape[0] <= chunk_frames:
        return call(*flat).reshape(lead)
    chunks = zip(*(a.split(chunk_frames) for a in flat))
    return torch.cat([call(*chunk) for chunk in chunks]).reshape(lead)


class CompiledValue:
    """A value network's forward under ``torch.compile``, for the lookahead's scoring.

    Called as ``net(robot_state [M, 6], workers [M, N, k], worker_mask [M, N]) -> [M, 1]``
    (what :func:`evaluate_value` calls), on the same parameters as ``value_net``, so
    updates to them are seen at once. Inductor fuses the bias, ReLU and attention
    arithmetic that eager torch runs as separate passes over ``M x N`` activations: on
    the 2-core CPU here the lookahead's chunks of 4,096 candidates scored 1.2-1.9 times
    as fast (the more so at two threads), after a compile of about 12 s. Compiled with
    dynamic shapes, so the chunk sizes and worker counts of a run share one graph. The
    values agree with eager torch to float rounding (about 1e-8), not to the bit.

    The slots past the last active worker are dropped here, before the compiled call,
    since the compiled encoder cannot slice by a data-dependent size. If compiling fails
    (no C++ compiler for inductor, say), it warns once and runs ``value_net`` eagerly.

    Args:
        value_net: a :class:`~casn_marl.models.SARLValueNet`, or a TensorDict module
            wrapping one (:func:`~casn_marl.models.make_value_module`).
    """

    def __init__(self, value_net):
        self.net = value_net.module if isinstance(value_net, TensorDictModuleBase) else value_net
        self.compiled = torch.compile(self.net, dynamic=True)
        self.failed: Exception | None = None

    # Collector workers receive the policy pickled: send the network, compile there.
    def __getstate__(self) -> dict:
        return {"net": self.net}

    def __setstate__(self, state: dict) -> None:
        self.__init__(state["net"])

    def __call__(self, robot_state, workers, worker_mask, *extra):
        workers, worker_mask = merge_rows(workers, worker_mask, *extra)  # obstacle rows
        workers, worker_mask = drop_empty_slots(workers, worker_mask)
        if self.failed is None:
            try:
                return self.compiled(robot_state, workers, worker_mask)
            except Exception as exc:  # noqa: BLE001 - eager below raises what is not compile's
                self.failed = exc
                first_line = (str(exc).splitlines() or [""])[0]
                warnings.warn(
                    f"CompiledValue: torch.compile failed ({type(exc).__name__}: "
                    f"{first_line}); scoring eagerly",
                    RuntimeWarning,
                    stacklevel=2,
                )
        return self.net(robot_state, workers, worker_mask)


def _discount(world: CrowdWorld, gamma: float | None) -> torch.Tensor:
    """``[B]`` per-step discount ``gamma^(dt v_pref)`` (CrowdNav's time-scaled gamma)."""
    gamma = world.config.gamma if gamma is None else gamma
    return torch.pow(
        torch.as_tensor(gamma, dtype=world.dtype, device=world.device),
        world.config.time_step * world.robot_v_pref,
    )


@torch.no_grad()
def sarl_lookahead(
    world: CrowdWorld,
    value_net,
    gamma: float | None = None,
    *,
    epsilon: float = 0.0,
    generator: torch.Generator | None = None,
    worker_velocity: torch.Tensor | None = None,
    group: str = "robot",
    terminal_scores: str = "bootstrap",
    score_explored: bool = True,
    candidates: torch.Tensor | None = None,
) -> LookaheadResult:
    """Choose each env's robot action by SARL's one-step lookahead, for all B envs at once.

    Args:
        world: the :class:`~casn_marl.world.world.CrowdWorld` (B envs), at the start of a step;
            it is not modified. Discrete robot actions only. Finished envs get scores too
            (the world will not step them, so they are meaningless there).
        value_net: see :func:`evaluate_value`; called once, on ``[B, 81]`` observations.
        gamma: discount (default ``world.config.gamma``), applied as ``gamma^(dt v_pref)``.
        epsilon: probability of a uniformly random action instead (CrowdNav's training
            exploration); 0 is greedy.
        generator: RNG of the exploration.
        worker_velocity: ``[B, N, 2]`` the workers' commands, if already known (default:
            ``world.worker_commands()``, the next step's).
        group: TensorDict group for TensorDict value modules.
        terminal_scores: how a candidate that ends the episode (a collision, the goal)
            scores: ``"bootstrap"``, ``reward + gamma * V`` of the state it ends in, as
            CrowdNav's lookahead and every other candidate; or ``"reward"``, its reward
            alone, the rule of the TD targets (V is never fitted on such states, so a
            collision can otherwise outscore a safe action). Timeouts always bootstrap:
            they truncate, they do not end the task.
        score_explored: also score the envs that explore. With False, those envs (whose
            action is the random one whatever the scores) skip the value network: at
            epsilon 0.1 a tenth of the lookahead's cost. The RNG draws and every action
            are those of the default; only their ``scores`` and ``greedy_action`` are
            left out (NaN, -1).
        candidates: ``[B, A]`` bool, the actions to score (default: all): the others
            score ``-inf`` and never reach the value network (an env with none scores
            all). The candidates are scored by the default's rule (the value network
            sees them in smaller batches; a test pins the scores equal on the CPU).

    Returns:
        A :class:`LookaheadResult`.
    """
    if terminal_scores not in TERMINAL_SCORES:
        raise ValueError(
            f"sarl_lookahead: terminal_scores must be one of {TERMINAL_SCORES}, "
            f"got {terminal_scores!r}"
        )
    cfg = world.config
    if cfg.robot_action != "discrete":
        raise ValueError("sarl_lookahead: needs robot_action='discrete' (the 81 actions)")
    b = world.batch_size
    a = world.actions.shape[0]

    # Workers: one policy call for all candidates (they ignore the robot), which the
    # world keeps for its next step (or the bank's commands, which it reads anyway).
    if worker_velocity is None:
        command = world.worker_commands()  # [B, N, 2]
    else:
        command = world.clip_worker_velocity(worker_velocity)

    # Drawn before the scoring, which draws nothing: the envs that explore need none.
    explore = random = None
    if epsilon > 0:
        explore = torch.rand(b, generator=generator, device=world.device) < epsilon
        random = torch.randint(a, (b,), generator=generator, device=world.device)

    # The world's own transition, the robot under all 81 actions at once: the robot's
    # fields are [B, A], the workers' [B, 1] and broadcast.
    v_robot, heading = world.candidate_actions()  # [B, A, 2], [B, A]
    step = transition(
        world.state().unsqueeze(1),
        v_robot,
        heading,
        command[:, None],
        cfg,
        world.reward_zones,
        world.discomfort_factor,
    )
    reward = step.reward  # [B, A]
    next_observation = robot_observation(step.next, world.zones, cfg)  # leading dims [B, A]
    scored = None  # [B, A] bool: the (env, action) pairs the value network sees; None: all
    if explore is not None and not score_explored:
        scored = (~explore)[:, None].expand(b, a)
    if candidates is not None:
        candidates = candidates | ~candidates.any(-1, keepdim=True)
        scored = candidates if scored is None else scored & candidates
    if scored is None:
        value = evaluate_value(value_net, next_observation, group)  # [B, A], one call
    else:  # only the scored pairs, in row-major order
        value = torch.full_like(reward, float("nan"))
        pairs = scored.nonzero(as_tuple=True)
        if len(pairs[0]):
            value[pairs] = evaluate_value(
                value_net, {k: v[pairs] for k, v in next_observation.items()}, group
            )
    scores = reward + _discount(world, gamma)[:, None] * value
    if terminal_scores == "reward":
        scores = torch.where(step.outcome.collision | step.outcome.success, reward, scores)
    if candidates is not None:
        scores = scores.masked_fill(~candidates, -torch.inf)

    greedy = scores.argmax(dim=-1)
    action = greedy
    if explore is not None:
        action = torch.where(explore, random, greedy)
        if not score_explored:
            greedy = torch.where(explore, -1, greedy)
    terminal = step.outcome.timeout | step.outcome.collision | step.outcome.success
    return LookaheadResult(action, greedy, scores, reward, terminal, command)


@torch.no_grad()
def sarl_value_target(
    reward: torch.Tensor,
    next_observation: dict[str, torch.Tensor],
    terminal: torch.Tensor,
    target_net,
    *,
    gamma: float,
    time_step: float,
    v_pref: torch.Tensor | float,
    group: str = "robot",
) -> torch.Tensor:
    """CrowdNav's TD target, fixed when the transition is stored.

    ``r + gamma^(dt v_pref) V_target(s')``, and ``r`` on the episode's last transition
    (CrowdNav's ``update_memory``; it keeps only success and collision episodes, so its
    terminal transitions are successes and collisions).

    Args:
        reward: ``[...]``.
        next_observation: the robot's observation after the step, leading dims ``[...]``.
        terminal: ``[...]`` bool, no bootstrap where True.
        target_net: the target value network (see :func:`evaluate_value`).
        gamma: discount; time_step: dt; v_pref: ``[...]`` or a number, the robot's v_pref.
        group: TensorDict group for TensorDict value modules.

    Returns:
        ``[...]`` value targets.
    """
    value = evaluate_value(target_net, next_observation, group)
    discount = torch.pow(
        torch.as_tensor(gamma, dtype=value.dtype, device=value.device),
        time_step * torch.as_tensor(v_pref, dtype=value.dtype, device=value.device),
    )
    return torch.where(terminal, reward, reward + discount * value)
