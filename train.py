"""Train the landing policy with PPO: ``python train.py --num-envs 2048``.

``--preset {default,paper,smoke,robust}`` picks the values every other flag defaults to;
``python train.py --help`` lists every field of the config.
"""

import time

STARTED = time.time()  # times to target count from here, imports included

import sys  # noqa: E402

from mjx_landing import cli  # noqa: E402

if __name__ == "__main__":
    sys.exit(cli.train_main(sys.argv[1:], started=STARTED))
