"""Playing an actor-critic policy (TRPO, PPO) by one step of lookahead on its critic.

The crowd ignores the robot, so the world's next state under each of the 81 robot
actions is exact, and the critic ``V`` that the run fitted to its actor's returns scores
every one of them: ``r(s, a) + gamma^(dt v_pref) V(s'_a)``. Taking the best is one step
of policy improvement over the actor (the policy improvement theorem: no worse where
``V`` is right). The actor's log-probabilities are kept as a prior, weighted by
``prior``, since ``V`` is fitted only along the actor's own paths: with the prior at 0
the robot goes where the critic is least fitted and, in the room layout, waits more.

This is SARL's action choice (:func:`~casn_marl.algorithms.sarl.sarl_lookahead`, whose
transition, observation and scoring it reuses) over the actor's allowed actions (its
``action_mask``), with an ending candidate scored by its reward alone: the critic is
never fitted on what follows a collision or the goal. A candidate left out by the mask
never reaches the value network.
"""

from __future__ import annotations

import torch
from tensordict import TensorDict
from torchrl.envs.utils import ExplorationType, set_exploration_type

from .sarl import LookaheadResult, sarl_lookahead

__all__ = ["PLAYS", "DEFAULT_LOOKAHEAD_PRIOR", "critic_lookahead"]

#: How a trained actor-critic policy acts (``[eval] play``): its actor's mode, or
#: :func:`critic_lookahead`.
PLAYS = ("actor", "lookahead")
#: The default weight of the actor's log-probabilities in :func:`critic_lookahead`,
#: chosen for the shipped site model on validation seeds 0-299 (the best worst layout of
#: 0.002 and 0.005: the site 0.953 against 0.940, the room 0.957). On its first 200 test
#: cases a prior of 0.02 gave the site back to the actor and 0 lost the room.
DEFAULT_LOOKAHEAD_PRIOR = 0.002


@torch.no_grad()
def critic_lookahead(
    world, actor, critic, gamma: float, prior: float = DEFAULT_LOOKAHEAD_PRIOR
) -> LookaheadResult:
    """Each env's robot action: the argmax over the actor's allowed actions of
    ``r(s, a) + gamma^(dt v_pref) V(s'_a) + prior * log pi(a | s)``.

    Args:
        world: the :class:`~casn_marl.world.world.CrowdWorld` (B envs, discrete robot
            actions), at the start of a step; not modified.
        actor: a categorical actor (:func:`~casn_marl.models.make_categorical_actor`)
            writing ``("robot", "logits")`` ``[B, 1, 81]``.
        critic: its value module (:func:`~casn_marl.models.make_value_module`).
        gamma: the run's discount per second.
        prior: the weight of ``log pi`` (>= 0).

    Returns:
        A :class:`~casn_marl.algorithms.sarl.LookaheadResult`; ``scores`` ``[B, 81]``
        include the prior, ``-inf`` for an action the mask leaves out.
    """
    if not prior >= 0:
        raise ValueError(f"critic_lookahead: prior must be >= 0, got {prior!r}")
    observation = world.robot_observation()
    td = TensorDict(
        {"robot": {"observation": {k: v[:, None] for k, v in observation.items()}}},
        batch_size=[world.batch_size],
        device=world.device,
    )
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        logits = actor(td).get(("robot", "logits"))[:, 0]  # [B, 81]
    allowed = observation.get("action_mask")
    if allowed is None:
        allowed = torch.ones_like(logits, dtype=torch.bool)
    log_pi = torch.where(allowed, logits, -torch.inf).log_softmax(-1)

    look = sarl_lookahead(world, critic, gamma, terminal_scores="reward", candidates=allowed)
    scores = look.scores + prior * torch.where(allowed, log_pi, 0.0)
    scores = scores.masked_fill(~allowed, -torch.inf)
    action = scores.argmax(-1)
    return LookaheadResult(action, action, scores, look.reward, look.terminal, look.worker_velocity)
