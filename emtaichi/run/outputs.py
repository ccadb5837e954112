"""A run's outputs in its folder, before and while it runs: the checks that refuse an unusable ``--out``
(:func:`check_out_dir`) or a run too large for the memory and disk available (:class:`Needs`,
:func:`check_needs`), the output set a run replaces as a whole (:data:`OUTPUT_SUFFIXES`) and the OS-level
lock a run holds on its scene's outputs (:class:`OutputLock`).

A run holds the lock on ``DIR/.NAME.lock`` for its whole length, so a second run of the same scene into
the same folder is refused in one line naming the first's process id; the kernel releases it when the
process ends, however it ends (docs/model.md, section 8).
"""

from __future__ import annotations

import os
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path

from emtaichi.core.config import ConfigError
from emtaichi.core.machine import available_memory, existing_ancestor, format_bytes
from emtaichi.run.checkpoint import CHECKPOINT_SUFFIX

__all__ = ["Needs", "check_out_name", "check_out_dir", "check_needs", "OutputLock", "OUTPUT_SUFFIXES"]

#: The output set of a run, replaced as a whole (a stopped run's set holds its checkpoint).
OUTPUT_SUFFIXES = (".h5", ".rrd", ".json", ".png", CHECKPOINT_SUFFIX)


@dataclass(frozen=True)
class Needs:
    """What a run will take, estimated from its parameters before it starts.

    Attributes
    ----------
    memory : float
        Peak resident memory in bytes (arrays, solver, Taichi fields; a rough upper estimate).
    disk : float
        Bytes of the output set (uncompressed record plus recording and figure).
    what : str
        The parameters that set the size, for the refusal line (e.g. ``"cells=20000, frames=64"``).
    """

    memory: float = 0.0
    disk: float = 0.0
    what: str = ""


def check_out_name(out) -> None:
    """Refuse an empty ``--out`` (ConfigError): ``Path("")`` is the current folder, where the user did not
    ask to write."""
    if isinstance(out, str) and not out.strip():
        raise ConfigError(f"--out must name a folder, got {out!r} (use --out . for the current folder)")


def check_out_dir(out: Path) -> None:
    """Refuse (ConfigError) an ``--out`` that is a file or a folder that cannot be created or written.

    Nothing is left behind: a probe folder is created in the nearest existing ancestor and removed. An
    empty name is refused (it would mean the current folder, where the user did not ask to write).
    """
    check_out_name(out)
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise ConfigError(f"--out must be a folder, got {str(out)!r} (an existing file)")
    anc = existing_ancestor(out)
    if not anc.is_dir():
        raise ConfigError(f"--out must be a folder that can be created, got {str(out)!r} "
                          f"({str(anc)!r} is a file)")
    try:
        probe = tempfile.mkdtemp(prefix=".emtaichi-probe-", dir=anc)
        os.rmdir(probe)
    except OSError as exc:
        raise ConfigError(f"--out must be a folder that can be created and written, got {str(out)!r} "
                          f"({exc.strerror or exc} in {str(anc)!r})") from None


class OutputLock:
    """An OS-level lock on one scene's outputs in one folder, held for a whole run.

    ``DIR/.NAME.lock`` is locked with ``flock``: the kernel releases it when the process ends, however it
    ends, so a killed run never blocks the next. The holder writes its process id into the file, so a
    second run is refused with the first's id. The holder removes the file before it lets go, so a
    finished run leaves nothing behind; a run that finds, once it holds the lock, that the file it
    locked is no longer the one at the path (removed meanwhile) tries again.
    """

    def __init__(self, out_dir: Path, name: str) -> None:
        self.out_dir = Path(out_dir)
        self.name = name
        self.path = self.out_dir / f".{name}.lock"
        self._fd: int | None = None
        self._made = False

    def acquire(self) -> "OutputLock":
        """Take the lock, or raise :class:`ConfigError` naming the process that holds it."""
        try:
            import fcntl
        except ImportError:            # not a POSIX system: runs are not protected from each other
            return self
        self._made = not self.out_dir.exists()      # removed again on release if the run wrote nothing
        self.out_dir.mkdir(parents=True, exist_ok=True)
        while True:
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError:
                holder = os.read(fd, 32).decode(errors="replace").strip() or "unknown"
                os.close(fd)
                raise ConfigError(f"--out {self.out_dir} is in use: another run of {self.name} (process "
                                  f"{holder}) is writing its outputs there; wait for it to end, stop it, "
                                  "or choose another --out") from None
            try:
                same = os.stat(self.path).st_ino == os.fstat(fd).st_ino
            except FileNotFoundError:
                same = False
            if same:
                break
            os.close(fd)         # locked a file its holder removed on release: lock the path's new one
        os.ftruncate(fd, 0)
        os.write(fd, str(os.getpid()).encode())
        self._fd = fd
        return self

    def release(self) -> None:
        if self._fd is not None:
            import fcntl

            try:
                os.unlink(self.path)
            except FileNotFoundError:
                pass
            fcntl.flock(self._fd, fcntl.LOCK_UN)
            os.close(self._fd)
            self._fd = None
            if self._made:
                try:
                    self.out_dir.rmdir()
                except OSError:       # the run wrote into it
                    pass


def check_needs(needs: "Needs | None", out: Path, scene: str = "") -> None:
    """Refuse (ConfigError) a run whose estimated memory or disk exceeds what is available."""
    if needs is None:
        return
    what = f" ({needs.what})" if needs.what else ""
    avail = available_memory()
    if needs.memory > 0.9 * avail:
        raise ConfigError(f"the run{what} needs about {format_bytes(needs.memory)} of memory, "
                          f"{format_bytes(avail)} available; choose smaller sizes")
    free = shutil.disk_usage(existing_ancestor(Path(out))).free
    if needs.disk > free:
        raise ConfigError(f"the run{what} writes about {format_bytes(needs.disk)} to {str(out)!r}, "
                          f"{format_bytes(free)} free there; choose smaller sizes or another --out")
