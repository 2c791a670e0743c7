"""Model-free CASN-DQN-Q / DQN-Q on TorchRL's ``DQNLoss`` (``python trainers/dqn_q.py ...``).

Thin entry point in the style of TorchRL's sota-implementations: the config is
``trainers/dqn_q.toml``; the learner lives in :mod:`casn_marl.training.dqn`.
"""

import sys

from casn_marl.cli import main

if __name__ == "__main__":
    args = sys.argv[1:]
    if "--algo" not in args:
        args = ["--algo", "casn-dqn-q", *args]
    sys.exit(main(["train", "--config", "trainers/dqn_q.toml", *args]))
