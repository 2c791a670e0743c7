"""The ppo learner (``python trainers/ppo.py [--algo ALGO] [--episodes N] ...``).

Thin entry point in the style of TorchRL's sota-implementations: the config is
``trainers/ppo.toml``; the loop is :func:`casn_marl.training.ppo.train`.
"""

import sys

from casn_marl.cli import main

if __name__ == "__main__":
    sys.exit(main(["train", "--config", "trainers/ppo.toml", *sys.argv[1:]]))
