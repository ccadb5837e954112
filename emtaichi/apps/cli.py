"""``emtaichi run NAME | list | info FILE.h5 | plot FILE.h5 | analyse FILE``."""

from __future__ import annotations

import argparse
import os
import sys
from typing import Sequence

from emtaichi import __version__
from emtaichi.core.config import ConfigError


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = argparse.ArgumentParser(
        prog="emtaichi", description="Taichi lattice simulator of cardiac electromechanics.")
    parser.add_argument("--version", action="version", version=f"emtaichi {__version__}")
    sub = parser.add_subparsers(dest="command")
    run = sub.add_parser("run", help="run a scene: emtaichi run NAME [--quick] [--out DIR] [--set k=v] "
                                     "[--resume]",
                         add_help=False)
    run.add_argument("name", nargs="?")
    sub.add_parser("list", help="list the scenes")
    info = sub.add_parser("info", help="summarise a record and its run: emtaichi info FILE.h5")
    info.add_argument("path", help="a record (NAME.h5 of a scene, NAME_analysis.h5 of emtaichi analyse, "
                                   "sweep.h5 of a sweep)")
    plot = sub.add_parser("plot", help="redraw a scene's figure from its record: emtaichi plot FILE.h5 "
                                       "[--out PNG]")
    plot.add_argument("path", help="a scene's record NAME.h5 (the figure is drawn from it alone)")
    plot.add_argument("--out", default=None, help="figure file (default: FILE.png beside the record)")
    xdmf = sub.add_parser("xdmf", help="write the ParaView sidecars of a 3D record: emtaichi xdmf FILE.h5")
    xdmf.add_argument("path", help="a 3D record (NAME.h5 of a scene, NAME_analysis.h5 of a 3D movie): "
                                   "writes NAME.xdmf and NAME.xdmf.h5 beside it (docs/paraview.md)")
    sub.add_parser("analyse", help="analyse a strain movie: emtaichi analyse FILE [options] (--help)",
                   add_help=False)
    sub.add_parser("sweep", help="a parameter sweep of a scene on Dask: emtaichi sweep NAME --set k=v1,v2 "
                                 "(--help)", add_help=False)
    if not argv:
        parser.print_help()
        return 2
    if argv[0] == "sweep":  # its own parser (emtaichi.apps.sweep) takes every option after it
        from emtaichi.apps.sweep import main as sweep_main

        return sweep_main(argv[1:])
    if argv[0] == "analyse":  # its own parser (emtaichi.apps.analyse) takes every option after it
        from emtaichi.apps.analyse import main as analyse_main

        return analyse_main(argv[1:])
    args, rest = parser.parse_known_args(argv)
    # a scene module may import Taichi, whose version banner would land in the middle of a listing or
    # before a one-line refusal; a run logs the version once it initialises Taichi
    os.environ.setdefault("ENABLE_TAICHI_HEADER_PRINT", "False")
    if args.command == "run":
        from emtaichi.apps.registry import find_scene

        usage = ("usage: emtaichi run NAME [--quick] [--out DIR] [--set key=value ...] [--no-rerun]\n"
                 "                         [--log-level LEVEL] [--resume | --restart] [--checkpoint-every SECONDS] [--help]")
        if not args.name and ("-h" in rest or "--help" in rest):
            print(f"""{usage}

Run the scene NAME (emtaichi list names them) and write NAME.h5, NAME.json, NAME.png and NAME.rrd.

options:
  --quick            the scene's small preset (the one the tests run)
  --out DIR          output folder (default fields/); a complete earlier set there is replaced only
                     when this run completes, and a full run's set never by a --quick run
  --set key=value    set one of the scene's parameters (repeatable)
  --no-rerun         do not write the rerun recording
  --log-level LEVEL  DEBUG, INFO, WARNING or ERROR (default INFO)
  --resume           continue a stopped run in --out from its checkpoint (resumable scenes)
  --restart          start over where a stopped run left its checkpoint, discarding it (without
                     --resume or --restart such a run is refused, so no checkpoint is lost unasked)
  --checkpoint-every SECONDS
                     wall-clock seconds between checkpoints (resumable scenes)

emtaichi run NAME --help lists NAME's parameters, their units, allowed values and presets.""")
            return 0
        if not args.name or args.name.startswith("-"):
            print(usage, file=sys.stderr)
            return 2
        try:
            scene = find_scene(args.name)
        except ConfigError as exc:
            print(f"emtaichi: {exc}", file=sys.stderr)
            return 2
        except Exception as exc:  # a scene module that does not import: one line, not a traceback
            print(f"emtaichi: scene {args.name} fails to load: {type(exc).__name__}: {exc}",
                  file=sys.stderr)
            return 1
        return scene.main(rest, exit=False)
    if rest:
        parser.error(f"unrecognised arguments: {' '.join(rest)}")
    if args.command == "list":
        from emtaichi.apps.registry import list_scenes

        scenes = list_scenes()
        width = max((len(n) for n, _ in scenes), default=4)
        try:
            for name, doc in scenes:
                print(f"{name:<{width}}  {doc}")
            sys.stdout.flush()
        except BrokenPipeError:   # `emtaichi list | head`: the reader left; not an error
            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0
    if args.command == "info":
        from pathlib import Path

        from emtaichi.record.hdf5 import summarize

        path = Path(args.path)
        if not path.is_file():
            print(f"emtaichi: FILE.h5 must be an existing record, got {args.path!r}", file=sys.stderr)
            return 2
        from emtaichi.record.hdf5 import NotARecordError

        try:
            print(summarize(path))
        except NotARecordError:
            print(f"emtaichi: {args.path} is not an emtaichi record (an HDF5 file without the 'scene' "
                  "and 'emtaichi_version' attributes emtaichi writes)", file=sys.stderr)
            return 2
        except OSError as exc:
            print(f"emtaichi: {args.path} is not a readable HDF5 record ({exc})", file=sys.stderr)
            return 2
        return 0
    if args.command == "plot":
        return _plot(args.path, args.out)
    if args.command == "xdmf":
        return _xdmf(args.path)
    parser.print_help()
    return 2


def _open_or_refuse(path_text: str):
    """The record at ``path_text`` opened for reading, or None after one line saying why not."""
    from pathlib import Path

    from emtaichi.record.hdf5 import NotARecordError, open_record

    path = Path(path_text)
    if not path.is_file():
        print(f"emtaichi: FILE.h5 must be an existing record, got {path_text!r}", file=sys.stderr)
        return None
    try:
        return open_record(path)
    except NotARecordError:
        print(f"emtaichi: {path_text} is not an emtaichi record", file=sys.stderr)
    except OSError as exc:
        print(f"emtaichi: {path_text} is not a readable HDF5 record ({exc})", file=sys.stderr)
    return None


def _xdmf(path_text: str) -> int:
    """``emtaichi xdmf FILE.h5``: the ParaView sidecars of a 3D record written before they existed."""
    from pathlib import Path

    from emtaichi.record.xdmf import write_xdmf

    path = Path(path_text)
    rec = _open_or_refuse(path_text)
    if rec is None:
        return 2
    with rec:
        complete = rec.complete
    if not complete:
        print(f"emtaichi: {path_text} is incomplete (complete=false): its sidecars would describe a record "
              "that may still change; finish or --resume the run first", file=sys.stderr)
        return 2
    try:
        out = write_xdmf(path)
    except OSError as exc:
        print(f"emtaichi: cannot write the sidecars beside {path_text} ({exc})", file=sys.stderr)
        return 2
    if out is None:
        print(f"emtaichi: {path_text} has no 3D grid; a 2D record needs no sidecar (ParaView and any HDF5 "
              "viewer open its datasets)", file=sys.stderr)
        return 2
    print(f"wrote {out[0]} and {out[1]} (ParaView: open {out[0].name})")
    return 0


def _plot(path_text: str, out_text: str | None) -> int:
    """``emtaichi plot FILE.h5``: the scene's figure from its record and the summary it carries, without
    rerunning."""
    import logging
    from pathlib import Path

    from emtaichi.apps.registry import find_scene

    logging.basicConfig(level=logging.WARNING)
    path = Path(path_text)
    rec = _open_or_refuse(path_text)
    if rec is None:
        return 2
    with rec:
        if rec.scene == "analyse":   # emtaichi analyse's record: its figure, from the record alone
            from emtaichi.record.movie_files import analysis_figure as draw
        else:
            try:
                draw = find_scene(rec.scene).plot
            except ConfigError as exc:
                print(f"emtaichi: the record's scene {rec.scene!r} is not available here ({exc})",
                      file=sys.stderr)
                return 2
            if draw is None:
                print(f"emtaichi: scene {rec.scene} cannot redraw its figure from a record; its figure is "
                      f"{path.with_suffix('.png')} (written by the run)", file=sys.stderr)
                return 2
        if not rec.complete:
            print(f"emtaichi: {path_text} is incomplete (complete=false): the figure needs a finished run",
                  file=sys.stderr)
            return 2
        try:   # the record's own summary; a NAME.json beside it only when it names this record
            summary, _ = rec.summary_or_file()
        except ValueError as exc:
            print(f"emtaichi: {exc}; the figure needs the run's own summary: restore it or run the scene "
                  "again", file=sys.stderr)
            return 2
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        try:
            fig = draw(rec, summary)
        except (KeyError, ValueError) as exc:   # a record without what the figure needs
            why = exc.args[0] if isinstance(exc, KeyError) and exc.args else exc   # str(KeyError) quotes it
            print(f"emtaichi: cannot redraw the figure of {path_text}: {why}", file=sys.stderr)
            return 2
        except (OSError, RuntimeError) as exc:  # h5py: a damaged dataset
            print(f"emtaichi: {path_text} is damaged: {type(exc).__name__}: {exc}", file=sys.stderr)
            return 2
        except Exception as exc:   # any other: one line, not a traceback
            print(f"emtaichi: cannot redraw the figure of {path_text}: {type(exc).__name__}: {exc} (a record "
                  "and a summary that do not fit this version's figure?)", file=sys.stderr)
            return 1
        out = Path(out_text) if out_text else path.with_suffix(".png")
        try:
            fig.savefig(out, dpi=110, bbox_inches="tight")
        except OSError as exc:
            print(f"emtaichi: cannot write {out} ({exc.strerror or exc})", file=sys.stderr)
            return 1
        finally:
            plt.close(fig)
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
