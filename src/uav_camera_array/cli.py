"""``uav-camera-array <command>``: the offline face of the pipeline (CONTRACTS.md).

Each command is an action module in :mod:`uav_camera_array.commands` with
``register(subparsers)`` (adds its parser, sets ``func``) and ``run(args) -> int``.
Actions load inputs, call the algorithm modules and write outputs; bad input is a
:class:`~uav_camera_array.errors.UserError`, printed here as one line, exit 2.
"""

from __future__ import annotations

import os

# Before NumPy loads: on a busy ground computer, multi-threaded BLAS turns the
# stages' small (N,3)x(3,3) products into 100 ms stalls; one thread per process
# is faster here and leaves the cores to the parallel decode/detect workers.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import argparse  # noqa: E402
import importlib  # noqa: E402
import logging  # noqa: E402
import sys  # noqa: E402
from collections.abc import Sequence  # noqa: E402

from . import __version__  # noqa: E402
from .errors import UserError  # noqa: E402

# Order is the order of `--help`: the pipeline, then the tools around it.
COMMANDS = (
    "demo",
    "simulate",
    "replay",
    "detect",
    "triangulate",
    "evaluate",
    "uplink",
    "calibrate",
)


class _Parser(argparse.ArgumentParser):
    """argparse with CONTRACTS.md's one-line reason for a usage error (no usage block).

    ``uav-camera-array triangulate: error: the following arguments are required:
    DETECTIONS, --calib, -o (see uav-camera-array triangulate --help)``, exit 2 as
    argparse does. Sub-command parsers are of this class too (argparse makes them
    with the parent's class).
    """

    def error(self, message: str):  # type: ignore[override]
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="uav-camera-array",
        description="A ground array of cameras as a position sensor for UAVs.",
    )
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    parser.add_argument(
        "-v", "--verbose", action="count", default=0, help="more log output (-vv for debug)"
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMANDS:
        importlib.import_module(f"{__package__}.commands.{name}").register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(
        level=(logging.WARNING, logging.INFO, logging.DEBUG)[min(args.verbose, 2)],
        format="%(levelname)s %(name)s: %(message)s",
    )
    if not getattr(args, "func", None):
        parser.print_help(sys.stderr)
        return 2
    try:
        return int(args.func(args) or 0)
    except UserError as exc:
        print(f"uav-camera-array: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("uav-camera-array: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        # `... | head`: the reader left; not an error of ours. Point stdout at devnull
        # so the interpreter's final flush does not raise a second time.
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0


if __name__ == "__main__":
    sys.exit(main())
