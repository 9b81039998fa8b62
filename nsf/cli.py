"""The `nsf` command line: one verb per module in `nsf/commands/`.

Every command module defines ``HELP`` (one line), ``add_arguments(parser)`` and
``run(args) -> int``; ``args._started`` is time.monotonic() when `main` began (budgets that
bound a whole command count from it). Errors reach the user as one line and a non-zero exit;
``--debug`` shows the traceback.
"""
from __future__ import annotations

import argparse
import importlib
import os
import sys
import time
from importlib import metadata
from pathlib import Path

from common.errors import UserError
from nsf.outputs import check_output
from nsf.threads import add_threads_argument, apply_threads

# (verb path, module): nested verbs such as "scene add" become sub-sub-commands.
COMMANDS: list[tuple[str, str]] = [
    ("scene add", "nsf.commands.scene_add"),
    ("scene fit", "nsf.commands.scene_fit"),
    ("scene render", "nsf.commands.scene_render"),
    ("scene list", "nsf.commands.scene_list"),
    ("synth", "nsf.commands.synth"),
    ("run", "nsf.commands.run"),
    ("attach", "nsf.commands.attach"),
    ("detach", "nsf.commands.detach"),
    ("stats", "nsf.commands.stats"),
    ("buffer check", "nsf.commands.buffer_check"),
    ("buffer verify", "nsf.commands.buffer_verify"),
    ("train", "nsf.commands.train"),
    ("eval", "nsf.commands.eval"),
    ("predict", "nsf.commands.predict"),
    ("export", "nsf.commands.export"),
    ("demo", "nsf.commands.demo"),
]

# Verbs that compute with torch/OpenCV in this process: they take --threads N (nsf/threads.py).
THREADED = {"scene fit", "scene render", "run", "attach", "train", "eval", "predict", "export", "demo"}

GROUP_HELP = {
    "scene": "posed scenes: add captures, fit their NeRFs, render fixed triplet datasets",
    "buffer": "replay-buffer tools",
}


class Parser(argparse.ArgumentParser):
    """argparse with one-line usage errors that point at --help, and a verb's own arguments added
    only when that verb is parsed (`defer`): a verb's add_arguments may import what its options
    need (torch for export's formats), and `nsf --help` or another verb must not pay for it."""

    _deferred = None

    def defer(self, add_arguments) -> None:
        """Call `add_arguments(self)` just before this parser first parses."""
        self._deferred = add_arguments

    def parse_known_args(self, args=None, namespace=None):
        if self._deferred is not None:
            add_arguments, self._deferred = self._deferred, None
            add_arguments(self)
        return super().parse_known_args(args, namespace)

    def error(self, message: str):  # noqa: D401 - argparse hook
        self.exit(2, f"{self.prog}: error: {message} (see `{self.prog} --help`)\n")


def build_parser() -> argparse.ArgumentParser:
    parser = Parser(
        prog="nsf",
        description="NS-Factory: train deep stereo networks from handheld captures with the "
                    "NeRF-Supervised loss (captures -> posed scenes -> NeRFs -> triplets -> "
                    "replay buffer -> stereo network).",
    )
    parser.add_argument("--workspace", type=Path, default=Path(os.environ.get("NSF_WORKSPACE", "nsf-workspace")),
                        help="folder holding scenes/, buffers/ and runs/ (default: ./nsf-workspace or $NSF_WORKSPACE)")
    parser.add_argument("--debug", action="store_true", help="show full tracebacks on errors")
    parser.add_argument("--version", action="version", version=f"nsf {metadata.version('ns-factory')}",
                        help="print the installed NS-Factory version and exit")
    # The same two flags are accepted after any verb too (`nsf run CFG --workspace WS`).
    common = Parser(add_help=False)
    common.add_argument("--workspace", type=Path, default=argparse.SUPPRESS, help=argparse.SUPPRESS)
    common.add_argument("--debug", action="store_true", default=argparse.SUPPRESS, help=argparse.SUPPRESS)
    top = parser.add_subparsers(dest="verb", metavar="VERB", required=True)
    groups: dict[str, argparse._SubParsersAction] = {}
    for verb, module_name in COMMANDS:
        module = importlib.import_module(module_name)
        words = verb.split()
        if len(words) == 1:
            sub = top.add_parser(words[0], help=module.HELP, description=module.HELP, parents=[common])
        else:
            group, leaf = words
            if group not in groups:
                gp = top.add_parser(group, help=GROUP_HELP.get(group, group), description=GROUP_HELP.get(group))
                groups[group] = gp.add_subparsers(dest=f"{group}_verb", metavar="VERB", required=True)
            sub = groups[group].add_parser(leaf, help=module.HELP, description=module.HELP, parents=[common])
        sub.defer(_adder(module, verb in THREADED))
        sub.set_defaults(_run=module.run)
    return parser


def _adder(module, threaded: bool):
    """The deferred argument setup of one verb: its module's options, and --threads for THREADED ones."""
    def add(parser: argparse.ArgumentParser) -> None:
        module.add_arguments(parser)
        if threaded:
            add_threads_argument(parser)
    return add


def main(argv: list[str] | None = None) -> int:
    started = time.monotonic()
    parser = build_parser()
    args = parser.parse_args(argv)
    args._started = started
    try:
        check_output(args.workspace, "--workspace", folder=True)
        if hasattr(args, "threads"):
            apply_threads(args.threads)
        code = args._run(args)
    except KeyboardInterrupt as e:                     # its message, when given, says what was kept
        print(f"nsf: {e.args[0] if e.args else 'interrupted'}", file=sys.stderr)
        return 130
    except SystemExit:
        raise
    except Exception as e:  # noqa: BLE001 - the one place errors become messages
        if args.debug:
            raise
        # A message meant for the user, printed without a type name: every package's errors
        # derive from UserError; these OS errors name a path the user gave.
        if isinstance(e, (UserError, FileNotFoundError, FileExistsError, NotADirectoryError, PermissionError)):
            msg = str(e) or type(e).__name__
            if isinstance(e, OSError) and e.filename and str(e.filename) not in msg:
                msg = f"{e.filename}: {e.strerror or msg}"
        else:
            msg = f"{type(e).__name__}: {e} (unexpected; rerun with --debug for the traceback)"
        print(f"nsf: error: {msg.splitlines()[0] if msg else type(e).__name__}", file=sys.stderr)
        return 2
    return int(code or 0)


if __name__ == "__main__":
    sys.exit(main())
