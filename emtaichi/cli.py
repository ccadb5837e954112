"""``emtaichi run NAME | list | info FILE.h5``."""

from __future__ import annotations

import argparse
import sys
from typing import Sequence

from emtaichi import __version__
from emtaichi.config import ConfigError


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = argparse.ArgumentParser(
        prog="emtaichi", description="Taichi lattice simulator of cardiac electromechanics.")
    parser.add_argument("--version", action="version", version=f"emtaichi {__version__}")
    sub = parser.add_subparsers(dest="command")
    run = sub.add_parser("run", help="run a scene: emtaichi run NAME [--quick] [--out DIR] [--set k=v]",
                         add_help=False)
    run.add_argument("name", nargs="?")
    sub.add_parser("list", help="list the scenes")
    info = sub.add_parser("info", help="summarise a record: emtaichi info FILE.h5")
    info.add_argument("path")
    sub.add_parser("analyse", help="analyse a strain movie: emtaichi analyse FILE [options] (--help)",
                   add_help=False)
    if not argv:
        parser.print_help()
        return 2
    if argv[0] == "analyse":  # its own parser (emtaichi.analyse_cli) takes every option after it
        from emtaichi.analyse_cli import main as analyse_main

        return analyse_main(argv[1:])
    args, rest = parser.parse_known_args(argv)
    if args.command == "run":
        from emtaichi.scene import find_scene

        if not args.name or args.name.startswith("-"):
            print("usage: emtaichi run NAME [--quick] [--out DIR] [--set key=value ...] [--help]",
                  file=sys.stderr)
            return 2
        try:
            scene = find_scene(args.name)
        except ConfigError as exc:
            print(f"emtaichi: {exc}", file=sys.stderr)
            return 2
        return scene.main(rest, exit=False)
    if rest:
        parser.error(f"unrecognised arguments: {' '.join(rest)}")
    if args.command == "list":
        from emtaichi.scene import list_scenes

        scenes = list_scenes()
        width = max((len(n) for n, _ in scenes), default=4)
        for name, doc in scenes:
            print(f"{name:<{width}}  {doc}")
        return 0
    if args.command == "info":
        from pathlib import Path

        from emtaichi.record.hdf5 import summarize

        path = Path(args.path)
        if not path.is_file():
            print(f"emtaichi: FILE.h5 must be an existing record, got {args.path!r}", file=sys.stderr)
            return 2
        try:
            print(summarize(path))
        except OSError as exc:
            print(f"emtaichi: {args.path} is not a readable HDF5 record ({exc})", file=sys.stderr)
            return 2
        return 0
    parser.print_help()
    return 2


if __name__ == "__main__":
    sys.exit(main())
