"""CASN-DQN / DQN, the paper's value-based DQN (``python trainers/dqn.py [--algo dqn] ...``).

Thin entry point in the style of TorchRL's sota-implementations: the config is
``trainers/dqn.toml``; the learner (CrowdNav's deep V-learning with a one-step lookahead)
lives in :mod:`casn_marl.training.sarl`.
"""

import sys

from casn_marl.cli import main

if __name__ == "__main__":
    args = sys.argv[1:]
    if "--algo" not in args:
        args = ["--algo", "casn-dqn", *args]
    sys.exit(main(["train", "--config", "trainers/dqn.toml", *args]))
