"""Command lines of ``train.py`` and ``eval.py``, generated from the config dataclasses.

Every user error ends the same way: one line ``error: ...`` on stderr and exit status 2,
no traceback, and before anything is compiled. tyro's own multi-line error boxes are
turned into such lines (``parse``); ``--help`` prints the full help and exits 0. A run
stopped by SIGINT (Ctrl-C) or SIGTERM saves a checkpoint and its policy, then exits with
status 130 or 143, as shells report a process those signals ended.
"""

import contextlib
import io
import signal
import sys

import tyro

from mjx_landing import quiet, signals
from mjx_landing.config import PRESETS, EvalConfig, TrainConfig, train_config_from_dict
from mjx_landing.validation import ConfigError, check_ranges

TYRO_CONFIG = (tyro.conf.OmitArgPrefixes, tyro.conf.FlagConversionOff)
INTERRUPTED = signals.exit_status(signal.SIGINT)  # 130, as shells report a Ctrl-C


class UsageError(ValueError):
    """A command line that cannot be parsed; the message is one line for the user."""


def fail(message: str) -> int:
    """One line on stderr and exit status 2: how every user error ends."""
    message = " ".join(str(message).split())  # one line, whatever the source
    print(f"error: {message}", file=sys.stderr)
    return 2


class _Rejected(Exception):
    """Raised from tyro's parse-error hook to carry our one-line message out of tyro."""


def _given(args, flag: str) -> str | None:
    """The value tokens the user wrote after ``flag`` (last occurrence), or None."""
    norm = lambda tok: tok.split("=", 1)[0].replace("_", "-")
    found = None
    for i, tok in enumerate(args):
        if not tok.startswith("--") or norm(tok) != flag:
            continue
        if "=" in tok:
            found = tok.split("=", 1)[1]
            continue
        values = []
        for nxt in args[i + 1:]:
            if nxt.startswith("--"):
                break
            values.append(nxt)
        found = " ".join(values)
    return found


TYRO_EVENTS = ("UnrecognizedArgs", "InvalidChoice", "BadValue", "InstantiationFailure", "MissingArgs")
"""The parse-error events of tyro's private ``_errors`` module that ``_one_line`` words."""


def tyro_errors():
    """tyro's private ``_errors`` module if it still has the parse-error hook and events
    this module relies on, else None (then ``parse`` condenses tyro's boxed text instead;
    tests/test_errors.py fails first, so an upgrade of tyro is noticed)."""
    try:
        from tyro import _errors
    except ImportError:
        return None
    needed = ("on_parse_error", *TYRO_EVENTS)
    return _errors if all(hasattr(_errors, name) for name in needed) else None


def _one_line(event, args) -> str | None:
    """Our message for a tyro parse-error event (None: let tyro word it)."""
    E = tyro_errors()

    arg = getattr(event, "argument", None)
    name = arg.display_name() if arg is not None else None
    metavar = getattr(getattr(arg, "lowered", None), "metavar", None) if arg is not None else None
    expected = f" (expected {metavar})" if metavar else ""
    if isinstance(event, E.UnrecognizedArgs):
        tokens = " ".join(event.tokens)
        return f"unrecognized argument(s): {tokens} (see {event.prog} --help)"
    if isinstance(event, E.InvalidChoice):
        return f"{name}: invalid choice {event.value!r}; choose from {', '.join(event.choices)}"
    if isinstance(event, E.BadValue) and name:
        if event.offending_value is None:
            return f"{name} expects a value" + (f" ({metavar})" if metavar else "")
        return f"{name} takes no value, got {event.offending_value!r}"
    if isinstance(event, E.InstantiationFailure):
        if name:
            value = _given(args, name)
            if value is not None:
                return f"{name}: invalid value {value!r}{expected}"
        return event.message.strip().splitlines()[0] if event.message.strip() else None
    if isinstance(event, E.MissingArgs):
        return "missing argument(s): " + ", ".join(a.arg.display_name() for a in event.missing_arguments)
    return None


def _condense(text: str) -> str:
    """The first sentence of tyro's boxed error text, as one line."""
    lines = []
    for line in text.splitlines():
        line = line.strip(" \t│╭╮╰╯─┃━")
        if line and not set(line) <= set("─━ "):
            lines.append(line)
    # lines[0] is the box title ("Parsing error", ...); the reason follows.
    return ": ".join(lines[:2]) if lines else ""


def parse(cls, args, prog: str, **kwargs):
    """``tyro.cli(cls)`` whose errors raise UsageError (one line) instead of printing a box.

    ``--help`` still prints tyro's full help on stdout and raises SystemExit(0).
    """
    args = list(args)

    def hook(event):
        try:
            message = _one_line(event, args)
        except Exception:  # tyro's event payloads are internal: never fail on them
            message = None
        if message:
            raise _Rejected(message)

    errors = tyro_errors()
    hooked = errors.on_parse_error(hook) if errors else contextlib.nullcontext()
    captured = io.StringIO()
    try:
        with hooked, contextlib.redirect_stderr(captured):
            return tyro.cli(cls, args=args, config=TYRO_CONFIG, prog=prog, **kwargs)
    except _Rejected as e:
        raise UsageError(str(e)) from None
    except SystemExit as e:
        if e.code in (0, None):  # --help (or completion): pass through what tyro wrote
            sys.stderr.write(captured.getvalue())
            raise
        raise UsageError(_condense(captured.getvalue()) or f"invalid command line (see {prog} --help)") from None


def _split_preset(argv):
    """Takes ``--preset NAME`` / ``--preset=NAME`` out of argv: (preset, the other args)."""
    preset, rest, i = "default", [], 0
    while i < len(argv):
        tok = argv[i]
        if tok == "--preset":
            if i + 1 >= len(argv) or argv[i + 1].startswith("--"):
                raise UsageError(f"--preset expects a value: one of {', '.join(PRESETS)}")
            preset, i = argv[i + 1], i + 2
            continue
        if tok.startswith("--preset="):
            preset = tok.split("=", 1)[1]
        else:
            rest.append(tok)
        i += 1
    return preset, rest


def parse_train_args(argv) -> TrainConfig:
    """``--preset`` picks the defaults; tyro builds every other flag from TrainConfig.

    Raises UsageError (a ValueError) with a one-line message for a bad command line.
    """
    preset, rest = _split_preset(list(argv))
    if preset not in PRESETS:
        raise UsageError(f"unknown --preset {preset!r}; choose from {', '.join(PRESETS)}")
    default = PRESETS[preset]
    resume = _given(rest, "--resume")
    if resume:  # the run's own config.json gives the defaults; flags override it
        if len(rest) != len(argv):
            raise UsageError("--preset and --resume exclude each other: the resumed run's "
                             "config.json gives the defaults")
        default = _resumed_defaults(resume)
    description = (
        "Train the landing policy with PPO (Brax's networks and loss).\n\n"
        f"--preset {{{','.join(PRESETS)}}}  preset whose values the flags below default to "
        f"(now: {preset}); with --resume RUN_DIR they default to RUN_DIR/config.json"
    )
    cfg = parse(TrainConfig, rest, "train.py", default=default, description=description)
    try:
        check_ranges(cfg.env)
    except ValueError as e:
        raise UsageError(str(e)) from None
    return cfg


def _resumed_defaults(run_dir: str) -> TrainConfig:
    """The config in ``run_dir``/config.json, continuing in that folder."""
    import dataclasses
    import json
    import pathlib

    from mjx_landing import runfolder

    path = pathlib.Path(run_dir).expanduser() / runfolder.CONFIG
    try:
        saved = train_config_from_dict(json.loads(path.read_text()))
    except FileNotFoundError:
        raise UsageError(f"--resume {run_dir}: no config.json there (not a run folder)") from None
    except (OSError, ValueError, TypeError) as e:
        raise UsageError(f"--resume {run_dir}: cannot read its config.json ({e})") from None
    # How the run was launched (hosts, process ids) is not part of it: give those again.
    return dataclasses.replace(saved, out=run_dir, resume=run_dir, coordinator=None,
                               num_processes=None, process_id=None, distributed=False)


def _interrupted(what: str) -> int:
    """Ctrl-C outside the training loop: one line on stderr, exit status 130."""
    print("interrupted" + ("" if what.startswith((";", ":")) else " ") + what, file=sys.stderr, flush=True)
    return INTERRUPTED


def writable_output(path: str, is_dir: bool) -> str | None:
    """None if ``path`` (a file, or a folder with ``is_dir``) can be written, else why not."""
    import pathlib

    target = pathlib.Path(path).expanduser()
    folder = target if is_dir else target.parent
    if not is_dir and target.is_dir():
        return f"{target} is a folder"
    from mjx_landing.files import writable_folder

    problem = writable_folder(folder)
    return f"cannot write to {folder}: {problem}" if problem else None


def train_main(argv, started: float | None = None) -> int:
    """train.py: 0 when done, 2 for a bad command line, config or run folder, 130 / 143
    after SIGINT / SIGTERM (the run saved its checkpoint and policy first)."""
    try:
        cfg = parse_train_args(argv)
    except ValueError as e:
        return fail(str(e))
    try:
        quiet.import_mjx()  # after parsing: --help needs no JAX
        from mjx_landing import checkpoints, runfolder, signals, training
    except KeyboardInterrupt:
        return _interrupted("before training started; nothing saved")
    try:
        result = training.train(cfg, started=started)
    except (ConfigError, runfolder.RunFolderError, checkpoints.CheckpointError) as e:
        return fail(str(e))
    except signals.StopNow as e:
        print(str(e), file=sys.stderr, flush=True)
        return signals.exit_status(e.signum)
    except KeyboardInterrupt:  # while setting up: every file written is complete
        return _interrupted("outside the training loop; the files written so far are complete")
    return 0 if result.stopped_by is None else signals.exit_status(result.stopped_by)


def eval_main(argv) -> int:
    """eval.py: 0 when done, 2 for a bad command line or policy file, 130 after Ctrl-C."""
    try:
        if _given(list(argv), "--video"):  # MuJoCo reads MUJOCO_GL when first imported
            from mjx_landing import video

            video.choose_gl_backend()
        try:
            cfg = parse(EvalConfig, argv, "eval.py")
        except ValueError as e:
            return fail(str(e))
        quiet.import_mjx()  # after parsing: --help and a mistyped flag need no JAX
        from mjx_landing import eval_inputs, evaluation, inference

        for path, is_dir, flag in ((cfg.json, False, "--json"), (cfg.plots, True, "--plots"),
                                   (cfg.video, False, "--video"),
                                   (cfg.grid is not None and cfg.grid_out + ".json", False, "--grid-out")):
            why = writable_output(path, is_dir) if path else None
            if why:
                return fail(f"{flag}: {why}")
        try:
            evaluation.evaluate(cfg)
        except (inference.PolicyFileError, eval_inputs.EvalInputError) as e:
            return fail(str(e))
    except KeyboardInterrupt:
        return _interrupted("; nothing written")
    return 0
