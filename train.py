"""Train the landing policy with PPO: ``python train.py --num-envs 2048`` (the same as
``mjx-landing-train``; ``--help`` lists every field of the config)."""

import time

STARTED = time.time()  # times to target count from here, imports included

import sys  # noqa: E402

from mjx_landing.cli import train  # noqa: E402

if __name__ == "__main__":
    sys.exit(train.main(sys.argv[1:], started=STARTED))
