"""SARL / CASN-SARL as CrowdNav trains it (``python trainers/sarl.py [--algo casn-sarl] ...``).

Thin entry point in the style of TorchRL's sota-implementations: the config is
``trainers/sarl.toml``; the learner lives in :mod:`casn_marl.training.sarl`.
"""

import sys

from casn_marl.cli import main

if __name__ == "__main__":
    args = sys.argv[1:]
    if "--algo" not in args:
        args = ["--algo", "sarl", *args]
    sys.exit(main(["train", "--config", "trainers/sarl.toml", *args]))
