"""``legtrack`` console script: one subcommand per module in this package.

Each command module defines ``register(subparsers)`` that adds its parser and sets
``func`` (called with the parsed ``args``; returns an exit code). Heavy imports happen
inside ``func`` so ``legtrack --help`` is fast.

User errors (:class:`~legtrack.errors.LegtrackError`) become one line on stderr and a
non-zero exit; no traceback is shown for them, ever. An unexpected exception is
reported as an internal error in one line too (set ``LEGTRACK_DEBUG=1`` for the
traceback).
"""
from __future__ import annotations

import argparse
import importlib
import os
import sys

from .. import __version__
from ..errors import LegtrackError

# Order shown in --help: the pipeline.
COMMANDS = ("simulate", "import", "validate", "calibrate", "track", "batch", "live", "orientation", "evaluate", "report",
            "overlay", "demo", "warmup")
#: Commands whose module name differs from the command (``import`` is a Python keyword).
MODULES = {"import": "importing"}


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="legtrack", description="Leg motion tracking from two IMUs and one RGB camera.")
    p.add_argument("--version", action="version", version=f"legtrack {__version__}")
    sub = p.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMANDS:
        importlib.import_module(f"legtrack.cli.{MODULES.get(name, name)}").register(sub)
    return p


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        from .warmup import ensure_warm, note_first_use
        first = ensure_warm(args.command)   # numba's first compilation is announced, not silent
        code = args.func(args)
        if first and not code:
            note_first_use(args.command)     # said once: its kernels are cached now
        return int(code or 0)
    except LegtrackError as e:
        print(f"legtrack {args.command}: error: {e}", file=sys.stderr)
        return e.exit_code
    except KeyboardInterrupt:
        print(f"legtrack {args.command}: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        return 1
    except Exception as e:  # noqa: BLE001 - the CLI edge: never a traceback for the user
        if os.environ.get("LEGTRACK_DEBUG"):
            raise
        print(f"legtrack {args.command}: internal error: {type(e).__name__}: {e} "
              f"(please report it; LEGTRACK_DEBUG=1 shows the traceback)", file=sys.stderr)
        return 3


if __name__ == "__main__":
    sys.exit(main())
