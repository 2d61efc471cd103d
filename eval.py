"""Evaluate an exported policy per task: ``python eval.py [--policy policies/landing.npz]``."""

import sys

from mjx_landing import cli


if __name__ == "__main__":
    sys.exit(cli.eval_main(sys.argv[1:]))
