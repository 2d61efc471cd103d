"""Evaluate an exported policy per task: ``python eval.py [--policy runs/latest/policy.npz]``
(the same as ``mjx-landing-eval``; without ``--policy``, the shipped default policy)."""

import sys

from mjx_landing.cli import eval as evaluate_cli

if __name__ == "__main__":
    sys.exit(evaluate_cli.main(sys.argv[1:]))
