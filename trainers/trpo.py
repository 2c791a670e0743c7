"""The trpo learner (``python trainers/trpo.py [--algo ALGO] [--episodes N] ...``).

Thin entry point in the style of TorchRL's sota-implementations: the config is
``trainers/trpo.toml``; the loop is :func:`casn_marl.training.trpo.train`.
"""

import sys

from casn_marl.cli import main

if __name__ == "__main__":
    sys.exit(main(["train", "--config", "trainers/trpo.toml", *sys.argv[1:]]))
