"""CASN-TRPO / TRPO on TorchRL (``python trainers/trpo.py [--algo trpo] [--episodes N] ...``).

Thin entry point in the style of TorchRL's sota-implementations: the config is
``trainers/trpo.toml``; the learner lives in :mod:`casn_marl.training.trpo`.
"""

import sys

from casn_marl.cli import main

if __name__ == "__main__":
    args = sys.argv[1:]
    if "--algo" not in args:
        args = ["--algo", "casn-trpo", *args]
    sys.exit(main(["train", "--config", "trainers/trpo.toml", *args]))
