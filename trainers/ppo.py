"""PPO on TorchRL (``python trainers/ppo.py [--algo casn-ppo] [--episodes N] ...``).

Thin entry point in the style of TorchRL's sota-implementations: the config is
``trainers/ppo.toml``; the learner lives in :mod:`casn_marl.training.ppo`. PPO is not in
the paper; both ``ppo`` and ``casn-ppo`` use eq. 4's per-type zones.
"""

import sys

from casn_marl.cli import main

if __name__ == "__main__":
    args = sys.argv[1:]
    if "--algo" not in args:
        args = ["--algo", "casn-ppo", *args]
    sys.exit(main(["train", "--config", "trainers/ppo.toml", *args]))
