"""The ``graphsim`` command: a thin dispatcher over library functions.

Each subcommand lives in its own module exposing ``add_arguments(parser)`` and
``run(args) -> int``; the module is imported only when its subcommand runs, so
``graphsim --help`` works on the base install without torch or SUMO.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

from graphsim.runtime import __version__
from graphsim.runtime.common.allocator import keep_heap_memory
from graphsim.runtime.common.errors import GraphsimInputError, install_hint
from graphsim.runtime.common.shutdown import EXIT_SIGINT, EXIT_SIGTERM, TerminatedError

SUBCOMMANDS: dict[str, tuple[str, str]] = {
    "sim": ("graphsim.tools.sim.cli", "simulate a labelled pedestrian-crossing benchmark with SUMO"),
    "convert": ("graphsim.tools.convert.cli", "convert nuScenes / Argoverse 2 data to graphsim logs"),
    "train": ("graphsim.train.fit.cli", "train Graph-SIM or a baseline on labelled logs"),
    "eval": ("graphsim.train.eval.cli", "evaluate a run or an ONNX model; reproduce the paper's tables"),
    "prepare": ("graphsim.train.fit.prepare_cli", "prepare the training windows cache (here or on Ray)"),
    "export": ("graphsim.export.cli", "export a training run to ONNX"),
    "annotate": ("graphsim.runtime.apps.annotate_cli", "write crossing predictions into mcap logs"),
    "replay": ("graphsim.runtime.apps.replay_cli", "publish a log's tracks over zenoh"),
    "bench": ("graphsim.tools.bench.cli", "CPU latency and throughput benchmarks"),
    "demo": ("graphsim.tools.demo.cli", "simulate, annotate and summarise a short scene"),
}


# optional dependencies and the extra that installs each, for import errors raised by a subcommand
_EXTRA_OF_MODULE = {
    "torch": "train",
    "onnx": "train",
    "onnxscript": "train",
    "sklearn": "train",
    "matplotlib": "train",
    "sumo": "sim",
    "sumolib": "sim",
    "libsumo": "sim",
    "pyarrow": "convert",
    "ray": "fleet",
    "rosbags": "ros2",
}


def _overview() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="graphsim",
        description="Graph-SIM pedestrian crossing prediction.",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog="subcommands:\n"
        + "\n".join(f"  {name:<10} {help_}" for name, (_, help_) in SUBCOMMANDS.items())
        + "\n\nRun 'graphsim <subcommand> --help' for its options. The live subscriber is 'graphsim-stream'.",
    )
    parser.add_argument("--version", action="version", version=f"graphsim {__version__}")
    parser.add_argument("subcommand", nargs="?", choices=sorted(SUBCOMMANDS), metavar="subcommand")
    return parser


def _report_import_error(prog: str, exc: ImportError) -> int:
    """Exit 3 with the error; a module of a known extra gets the install hint (a MissingExtraError,
    whose ``name`` is None, already carries it in its message)."""
    extra = _EXTRA_OF_MODULE.get((exc.name or "").split(".")[0])
    hint = f"; {install_hint(extra)}" if extra else ""
    print(f"{prog}: error: {exc}{hint}", file=sys.stderr)
    return 3


def run_module(prog: str, module_name: str, description: str, argv: Sequence[str]) -> int:
    """Parse ``argv`` with a subcommand module's arguments and run it, mapping errors to exit codes.

    Exit codes: 0 success, 1 the command itself failed, 2 bad input or usage, 3 a missing extra,
    130 interrupted (SIGINT), 143 terminated (SIGTERM, where the subcommand turns it into
    :class:`TerminatedError`).
    """
    try:
        module = importlib.import_module(module_name)
    except ImportError as exc:
        return _report_import_error(prog, exc)
    keep_heap_memory()  # every command allocates per frame or window: no page faults for freed arrays
    parser = argparse.ArgumentParser(prog=prog, description=description)
    module.add_arguments(parser)
    args = parser.parse_args(list(argv))
    try:
        return int(module.run(args))
    except GraphsimInputError as exc:
        print(f"{prog}: error: {exc}", file=sys.stderr)
        return 2
    except ImportError as exc:
        return _report_import_error(prog, exc)
    except KeyboardInterrupt:
        print(f"{prog}: interrupted", file=sys.stderr)
        return EXIT_SIGINT
    except TerminatedError:
        print(f"{prog}: terminated", file=sys.stderr)
        return EXIT_SIGTERM


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``graphsim``."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0].startswith("-"):
        parser = _overview()
        args = parser.parse_args(argv)
        if args.subcommand is None:
            parser.print_help()
        return 0
    name, rest = argv[0], argv[1:]
    if name not in SUBCOMMANDS:
        _overview().parse_args([name])  # prints the usage error and exits 2
        return 2
    module_name, help_ = SUBCOMMANDS[name]
    return run_module(f"graphsim {name}", module_name, help_, rest)


if __name__ == "__main__":
    sys.exit(main())
