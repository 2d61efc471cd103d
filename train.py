"""Train the landing policy with Brax PPO: ``python train.py --num-envs 2048``.

``--preset {default,paper,smoke,robust}`` picks the values every other flag defaults to;
``python train.py --help`` lists every field of the config.
"""

import sys

from mjx_landing import cli


if __name__ == "__main__":
    sys.exit(cli.train_main(sys.argv[1:]))
