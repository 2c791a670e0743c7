"""The value learner (``python trainers/value.py [--algo ALGO] [--episodes N] ...``).

Thin entry point in the style of TorchRL's sota-implementations: the config is
``trainers/value.toml``; the loop is :func:`casn_marl.training.v_learning.train`.
"""

import sys

from casn_marl.cli import main

if __name__ == "__main__":
    sys.exit(main(["train", "--config", "trainers/value.toml", *sys.argv[1:]]))
