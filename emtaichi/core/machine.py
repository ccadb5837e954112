"""Facts about the machine a run needs before it starts: memory available now, the folder a path would
be created in, and bytes written for a reader."""

from pathlib import Path

__all__ = ["available_memory", "existing_ancestor", "format_bytes"]


def format_bytes(n: float) -> str:
    for unit, scale in (("TB", 1e12), ("GB", 1e9), ("MB", 1e6), ("kB", 1e3)):
        if n >= scale:
            return f"{n / scale:.3g} {unit}"
    return f"{n:.0f} B"


def available_memory() -> float:
    """Bytes of memory available to a new allocation (MemAvailable on Linux; psutil elsewhere)."""
    try:
        with open("/proc/meminfo") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    return float(line.split()[1]) * 1024.0
    except OSError:
        pass
    try:
        import psutil

        return float(psutil.virtual_memory().available)
    except Exception:  # unknown: do not refuse on a guess
        return float("inf")


def existing_ancestor(path: Path) -> Path:
    p = path.absolute()
    while not p.exists() and p != p.parent:
        p = p.parent
    return p
