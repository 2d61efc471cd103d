"""How every command line ends a user's mistake: one line ``error: ...`` on stderr and exit
status 2, no traceback, before anything is compiled. tyro builds the command lines of
``mjx-landing-train`` and ``mjx-landing-eval`` from the config dataclasses; its own
multi-line error boxes are turned into such lines (``parse``), and ``--help`` prints the
full help and exits 0. Ctrl-C outside a training loop exits 130 with one line, as a shell
reports a process SIGINT ended.
"""

import contextlib
import io
import pathlib
import signal
import sys

import tyro
from tyro.constructors import ConstructorRegistry, PrimitiveConstructorSpec, PrimitiveTypeInfo

from mjx_landing.task.config import TaskList, tasks_from_text
from mjx_landing.training import stop_request

TYRO_CONFIG = (tyro.conf.OmitArgPrefixes,)
"""Flags named by their field alone; a bool is an on/off pair (--tensorboard / --no-tensorboard)."""
INTERRUPTED = stop_request.exit_status(signal.SIGINT)  # 130, as shells report a Ctrl-C

REGISTRY = ConstructorRegistry()
"""How tyro reads the types whose command-line form is ours."""


@REGISTRY.primitive_rule
def _task_list(info: PrimitiveTypeInfo) -> PrimitiveConstructorSpec | None:
    """train.py's --tasks written as eval.py's: "0.1,0;0.2,0.5" (or "0.1 0 0.2 0.5")."""
    if info.type != TaskList:
        return None
    return PrimitiveConstructorSpec(
        nargs="*", metavar="V,W;V,W...",
        instance_from_str=lambda tokens: tasks_from_text(" ".join(tokens)),
        is_instance=lambda x: isinstance(x, tuple) and all(isinstance(t, tuple) and len(t) == 2 for t in x),
        str_from_instance=lambda tasks: [";".join(f"{v:.4g},{w:.4g}" for v, w in tasks)])


def prog(script: str) -> str:
    """The name a command's usage line shows: ``script`` (the console script), or the
    repository's ``train.py`` / ``eval.py`` when that is what was run."""
    ran = pathlib.Path(sys.argv[0]).name if sys.argv else ""
    return ran if ran in ("train.py", "eval.py") else script


class UsageError(ValueError):
    """A command line that cannot be parsed; the message is one line for the user."""


def fail(message: str) -> int:
    """One line on stderr and exit status 2: how every user error ends."""
    message = " ".join(str(message).split())  # one line, whatever the source
    print(f"error: {message}", file=sys.stderr)
    return 2


class _Rejected(Exception):
    """Raised from tyro's parse-error hook to carry our one-line message out of tyro."""


def given(args, flag: str) -> str | None:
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
        own = (event.message or "").strip()
        if name and name in own and "\n" not in own:  # a constructor of ours (REGISTRY) worded it
            return own
        if name:
            value = given(args, name)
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
            return tyro.cli(cls, args=args, config=TYRO_CONFIG, prog=prog, registry=REGISTRY, **kwargs)
    except _Rejected as e:
        raise UsageError(str(e)) from None
    except SystemExit as e:
        if e.code in (0, None):  # --help (or completion): pass through what tyro wrote
            sys.stderr.write(captured.getvalue())
            raise
        raise UsageError(_condense(captured.getvalue()) or f"invalid command line (see {prog} --help)") from None


def interrupted(what: str) -> int:
    """Ctrl-C outside the training loop: one line on stderr, exit status 130."""
    print("interrupted" + ("" if what.startswith((";", ":")) else " ") + what, file=sys.stderr, flush=True)
    return INTERRUPTED
