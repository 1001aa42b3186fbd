"""The ``highwayllm`` command line.

Each part of the project contributes its sub-commands through a ``register(subparsers)``
function in one of the modules below; heavy imports happen inside the handlers so
that ``highwayllm --help`` stays fast.  A handler returns the process exit code.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import sys
from collections.abc import Sequence

#: Modules whose ``register(subparsers)`` adds sub-commands, in help order.
COMMAND_MODULES: tuple[str, ...] = (
    "sim.data.cli",  # data generate / data info
    "sim.cli",  # sim run
    "training.kb_cli",  # kb build / kb query
    "training.policy_cli",  # train dqn / train evaluate
    "training.finetune.cli",  # train llm / finetune export (after training.policy_cli: joins `train`)
    "service.llm.cli",  # llm merge
    "service.serve",  # serve
    "sim.experiment.cli",  # experiment
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="highwayllm", description="HighwayLLM: RL-informed LLM planning for highway driving.")
    parser.add_argument("-v", "--verbose", action="store_true", help="log at DEBUG level")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name in COMMAND_MODULES:
        importlib.import_module(name).register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.INFO,
                        format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    if not args.verbose:
        logging.getLogger("httpx").setLevel(logging.WARNING)  # one INFO line per request otherwise
    try:
        return int(args.handler(args) or 0)
    except (FileNotFoundError, ValueError) as exc:
        # User errors (bad paths, malformed recordings, bad values: handlers raise ValueError) get one
        # clear line.
        print(f"highwayllm {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except RuntimeError as exc:
        from sim.parallel import WorkerDied

        if not isinstance(exc, WorkerDied):
            raise
        print(f"highwayllm {args.command}: error: {exc}", file=sys.stderr)  # a worker was killed (e.g. OOM)
        return 1
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    raise SystemExit(main())
