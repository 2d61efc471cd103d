"""Command lines of ``train.py`` and ``eval.py``, generated from the config dataclasses."""

import argparse
import sys

import tyro

from mjx_landing.config import PRESETS, TrainConfig

TYRO_CONFIG = (tyro.conf.OmitArgPrefixes, tyro.conf.FlagConversionOff)


def fail(message: str) -> int:
    """One line on stderr and exit status 2: how every user error ends."""
    print(f"error: {message}", file=sys.stderr)
    return 2


def _split_preset(argv):
    pre = argparse.ArgumentParser(add_help=False)
    pre.add_argument("--preset", default="default")
    known, rest = pre.parse_known_args(argv)
    return known.preset, rest


def parse_train_args(argv) -> TrainConfig:
    """``--preset`` picks the defaults; tyro builds every other flag from TrainConfig."""
    preset, rest = _split_preset(argv)
    if preset not in PRESETS:
        raise ValueError(f"unknown --preset {preset!r}; choose from {', '.join(PRESETS)}")
    description = (
        "Train the landing policy with Brax PPO.\n\n"
        f"--preset {{{','.join(PRESETS)}}}  preset whose values the flags below default to "
        f"(now: {preset})"
    )
    return tyro.cli(
        TrainConfig, default=PRESETS[preset], args=rest, config=TYRO_CONFIG,
        description=description, prog="train.py",
    )


def train_main(argv) -> int:
    from mjx_landing import training

    try:
        cfg = parse_train_args(argv)
    except ValueError as e:
        return fail(str(e))
    try:
        training.train(cfg)
    except training.ConfigError as e:
        return fail(str(e))
    return 0


def eval_main(argv) -> int:
    from mjx_landing import evaluation, inference

    cfg = tyro.cli(evaluation.EvalConfig, args=argv, config=TYRO_CONFIG, prog="eval.py")
    try:
        evaluation.evaluate(cfg)
    except (inference.PolicyFileError, evaluation.EvalInputError) as e:
        return fail(str(e))
    return 0
