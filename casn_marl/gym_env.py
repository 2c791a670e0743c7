"""The Gymnasium single-agent view: only the robot acts, the workers follow the human policy.

A thin layer over :class:`~casn_marl.pettingzoo_env.CASNParallelEnv` (itself a B = 1 view
of :class:`~casn_marl.world.world.CrowdWorld`): the same spaces, rewards, infos, seeding and
rendering as the robot sees them there. Registered on ``import casn_marl``:

```python
env = gymnasium.make("casn_marl/CASN-v1", n_humans=5)
observation, info = env.reset(seed=1000)
site = gymnasium.make("casn_marl/CASN-v1", n_humans=10, layout="site")  # or a layout file
```

``casn_marl/CASN-flat-v1`` is the same env with ``observation_mode="flat"``: one float32
``Box`` vector, so that a client written for ``Box`` observations (CleanRL's ``ppo.py``)
changes only the id.
"""

from __future__ import annotations

import inspect

import gymnasium

from .pettingzoo_env import ROBOT, CASNParallelEnv

__all__ = ["CASNGymEnv", "ENV_ID", "FLAT_ENV_ID", "register_gym_env"]

#: The Gymnasium id.
ENV_ID = "casn_marl/CASN-v1"
#: The Gymnasium id of the flat view: :data:`ENV_ID` with ``observation_mode="flat"``.
FLAT_ENV_ID = "casn_marl/CASN-flat-v1"


class CASNGymEnv(gymnasium.Env):
    """The robot's side of the crowd world as a ``gymnasium.Env``.

    Takes the arguments of :class:`~casn_marl.pettingzoo_env.CASNParallelEnv`
    (``n_humans``, ``scenario``, ``human_policy``, ``reward``, ``render_mode``,
    ``layout``, ...),
    except that ``human_policy`` cannot be None here (nobody would command the workers).

    Episodes terminate on success or collision and are truncated once
    ``time >= time_limit - timeout_margin`` (CrowdNav: 24 s). ``reset(seed=S)`` makes S the
    episode seed; resets without a seed play the next seeds of S's stream (``S + k *
    2**32``, as the PettingZoo view), disjoint from every other seed's of ``[0, 2**32)``:
    ``gymnasium.make_vec`` sub-envs (seeded ``seed + i``) play distinct crowds. The first
    reset without any seed draws S from ``np_random``.
    """

    metadata = {"render_modes": ["human", "rgb_array"], "render_fps": 4}

    def __init__(self, *args, **kwargs):
        # CASNParallelEnv's arguments, bound (and refused) as that class binds them.
        bound = inspect.signature(CASNParallelEnv).bind(*args, **kwargs)
        if bound.arguments.get("human_policy", "orca") is None:
            raise ValueError(
                "human_policy: the single-agent view needs a human policy "
                "(only the robot acts); use parallel_env for explicit workers"
            )
        self.view = CASNParallelEnv(*args, **kwargs)
        self.render_mode = self.view.render_mode
        self.observation_space = self.view.observation_space(ROBOT)
        self.action_space = self.view.action_space(ROBOT)

    @property
    def config(self):
        """The world's :class:`~casn_marl.config.CrowdConfig`."""
        return self.view.config

    @property
    def world(self):
        """The underlying :class:`~casn_marl.world.world.CrowdWorld` (B = 1)."""
        return self.view.world

    @property
    def episode_seed(self) -> int | None:
        return self.view.episode_seed

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        if seed is None and self.view.episode_seed is None:
            seed = int(self.np_random.integers(2**31))
        observations, infos = self.view.reset(seed=seed, options=options)
        return observations[ROBOT], infos[ROBOT]

    def step(self, action):
        observations, rewards, terminations, truncations, infos = self.view.step({ROBOT: action})
        return (
            observations[ROBOT],
            rewards[ROBOT],
            terminations[ROBOT],
            truncations[ROBOT],
            infos[ROBOT],
        )

    def render(self):
        return self.view.render()

    def episode_frames(self):
        """Every step of the current (or last) episode as frames (for ``save_video``)."""
        return self.view.episode_frames()

    def close(self):
        self.view.close()


# It takes the view's arguments: say so to inspect.signature (help, IDEs).
CASNGymEnv.__init__.__signature__ = inspect.signature(CASNParallelEnv.__init__)


#: The earlier version's ids, kept so that its results stay reproducible: ``CASN-v0``'s
#: reward gave every worker type CrowdNav's discomfort factor 0.5.
V0_IDS = {"casn_marl/CASN-v0": {}, "casn_marl/CASN-flat-v0": {"observation_mode": "flat"}}


def register_gym_env() -> None:
    """Register :data:`ENV_ID`, :data:`FLAT_ENV_ID` and the earlier :data:`V0_IDS` with
    Gymnasium (once; later calls do nothing). Their preset keywords can still be given."""
    ids = {ENV_ID: {}, FLAT_ENV_ID: {"observation_mode": "flat"}}
    ids.update({k: {"discomfort_factor": 0.5, **v} for k, v in V0_IDS.items()})
    for env_id, kwargs in ids.items():
        if env_id not in gymnasium.registry:
            gymnasium.register(id=env_id, entry_point="casn_marl.gym_env:CASNGymEnv", kwargs=kwargs)


register_gym_env()
