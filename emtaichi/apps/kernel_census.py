"""Where a run's kernel compile time goes: a census of the Taichi kernel variants a process builds.

Taichi builds one *variant* of a kernel per distinct set of template arguments (a field passed as
``ti.template()`` is one: ``field.to_numpy()`` is a variant per field). Each variant costs, once per
process,

* its **front end**: Python's AST transform of the kernel into Taichi's IR (``Kernel.materialize``),
  which runs again in every process, the offline cache notwithstanding;
* its **first launch**: the offline cache's key (a hash of the IR), then the cache's load of the
  compiled module (a warm cache) or a fresh compile (a cold one, cached for the next process), then the
  launch itself.

:class:`KernelCensus` records both per variant by wrapping those two methods of Taichi 1.7's
``taichi.lang.kernel_impl.Kernel`` (private API: the census is a measuring device for the tests and for
``python -m emtaichi.apps.kernel_census``, never installed in a run). The command runs an ``emtaichi``
command line under the census and prints the variants by kernel, with Taichi's own count of cache hits
(``Create kernel ... from cache``) and fresh compiles (``Cache kernel ...``), read from its debug log::

    python -m emtaichi.apps.kernel_census run scroll_cube --quick --out fields/census --no-rerun
"""

from __future__ import annotations

import collections
import contextlib
import os
import re
import sys
import tempfile
import time
import traceback
from dataclasses import dataclass
from typing import Optional, Sequence

__all__ = ["KernelCensus", "Variant", "TAICHI_COPIES", "main"]

#: Taichi's own copy and fill kernels (``taichi/_kernels.py``), one variant per field copied
TAICHI_COPIES = frozenset({"tensor_to_ext_arr", "ext_arr_to_tensor", "matrix_to_ext_arr",
                           "ext_arr_to_matrix", "fill_field", "field_fill_python_scope",
                           "tensor_to_tensor"})


@dataclass
class Variant:
    """One compiled kernel variant: its kernel's name, where emtaichi asked for it, its front-end time
    (s) and its first launch's (s; None: built but never launched)."""

    name: str
    module: str
    site: str
    front_end_s: float
    first_launch_s: Optional[float] = None

    @property
    def is_taichi_copy(self) -> bool:
        return self.module == "taichi._kernels" and self.name in TAICHI_COPIES


def _site() -> str:
    """The innermost emtaichi frame of the call that builds a variant (``file:line function``)."""
    for fr in reversed(traceback.extract_stack()[:-2]):
        path = fr.filename.replace(os.sep, "/")
        if "/emtaichi/" in path and not path.endswith("/apps/kernel_census.py"):
            return f"{path.rsplit('/emtaichi/', 1)[-1]}:{fr.lineno} {fr.name}"
    return ""


class KernelCensus(contextlib.AbstractContextManager):
    """Records every kernel variant built while it is active (:attr:`variants`, in build order).

    Examples
    --------
    >>> with KernelCensus() as census:            # doctest: +SKIP
    ...     lattice.state_dict()
    >>> census.count(copies=True)                 # doctest: +SKIP
    """

    def __init__(self) -> None:
        self.variants: list[Variant] = []
        self._by_kernel: dict[int, Variant] = {}
        self._saved = None

    def __enter__(self) -> "KernelCensus":
        import taichi.lang.kernel_impl as ki

        census = self
        materialize, launch = ki.Kernel.materialize, ki.Kernel.launch_kernel

        def counted_materialize(kernel, key=None, args=None, arg_features=None):
            k = (kernel.func, 0, kernel.autodiff_mode) if key is None else key
            if k in kernel.compiled_kernels:
                return materialize(kernel, key, args, arg_features)
            t0 = time.perf_counter()
            out = materialize(kernel, key, args, arg_features)
            v = Variant(kernel.func.__qualname__, kernel.func.__module__, _site(),
                        time.perf_counter() - t0)
            census.variants.append(v)
            census._by_kernel[id(kernel.compiled_kernels[k])] = v
            return out

        def timed_launch(kernel, t_kernel, *args):
            v = census._by_kernel.get(id(t_kernel))
            if v is None or v.first_launch_s is not None:
                return launch(kernel, t_kernel, *args)
            t0 = time.perf_counter()
            try:
                return launch(kernel, t_kernel, *args)
            finally:
                v.first_launch_s = time.perf_counter() - t0

        self._saved = (ki, materialize, launch)
        ki.Kernel.materialize, ki.Kernel.launch_kernel = counted_materialize, timed_launch
        return self

    def __exit__(self, *exc) -> None:
        ki, materialize, launch = self._saved
        ki.Kernel.materialize, ki.Kernel.launch_kernel = materialize, launch

    def count(self, copies: Optional[bool] = None, name: Optional[str] = None) -> int:
        """Variants built: all, Taichi's copies only (``copies=True``) or the others (``False``), or
        those of one kernel ``name``."""
        return sum(1 for v in self.variants
                   if (copies is None or v.is_taichi_copy == copies) and (name is None or v.name == name))

    def table(self, wall_s: Optional[float] = None) -> str:
        """The variants grouped by kernel: count, front-end and first-launch seconds (and their share
        of ``wall_s``), heaviest first."""
        rows = collections.defaultdict(lambda: [0, 0.0, 0.0])
        for v in self.variants:
            r = rows["Taichi's copies (taichi._kernels)" if v.is_taichi_copy else v.name]
            r[0] += 1
            r[1] += v.front_end_s
            r[2] += v.first_launch_s or 0.0
        fe = sum(r[1] for r in rows.values())
        fl = sum(r[2] for r in rows.values())

        def share(x):
            return f" ({100 * x / wall_s:.0f} %)" if wall_s else ""

        lines = [f"{len(self.variants)} kernel variants ({self.count(copies=True)} of them Taichi's "
                 f"copies): front end {fe:.2f} s{share(fe)}, first launches {fl:.2f} s{share(fl)}"
                 + (f", of a {wall_s:.1f} s process" if wall_s else ""),
                 f"{'variants':>8} {'front end s':>11} {'1st launch s':>12}  kernel"]
        for name, (n, a, b) in sorted(rows.items(), key=lambda kv: -(kv[1][1] + kv[1][2])):
            lines.append(f"{n:8d} {a:11.2f} {b:12.2f}  {name}")
        return "\n".join(lines)

    def sites(self) -> str:
        """Taichi's copies by the emtaichi line that asked for them (count, site)."""
        c = collections.Counter(v.site for v in self.variants if v.is_taichi_copy)
        return "\n".join(f"{n:8d}  {site}" for site, n in c.most_common())


# Taichi's debug log names a variant's cache key when it compiles and caches it, and at every launch
# served by a cache (the disk's the first time, its memory's after): the keys never compiled were loaded
_HIT = re.compile(r"Create kernel '[^']*' from cache \(key='(\w+)'\)")
_MISS = re.compile(r"Cache kernel '[^']*' \(key='(\w+)'\)")


def main(argv: Sequence[str] | None = None) -> int:
    """Run ``emtaichi ARGS`` under a :class:`KernelCensus` and print its table, Taichi's cache hits and
    fresh compiles, and where Taichi's copies were asked for."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help"):
        print("usage: python -m emtaichi.apps.kernel_census EMTAICHI_ARGS...  (e.g. run scroll_cube "
              "--quick --out fields/census --no-rerun)")
        return 0 if argv else 2
    import taichi as ti

    from emtaichi.apps.cli import main as cli_main

    init = ti.init

    def init_with_debug_log(*args, **kwargs):   # Taichi logs its cache hits and compiles at debug
        kwargs["log_level"] = "debug"
        return init(*args, **kwargs)

    log = tempfile.TemporaryFile(mode="w+")
    saved = os.dup(2)
    ti.init = init_with_debug_log
    t0 = time.perf_counter()
    try:
        sys.stderr.flush()
        os.dup2(log.fileno(), 2)
        with KernelCensus() as census:
            rc = cli_main(argv)
    finally:
        sys.stderr.flush()
        ti.set_logging_level(ti.WARN)   # Taichi's exit (its cache cleaning) logs at debug too
        os.dup2(saved, 2)
        ti.init = init
    wall = time.perf_counter() - t0
    log.seek(0)
    served, compiled = set(), set()
    for line in log:
        if line.startswith(("[D ", "[T ", "[I ")):
            for keys, pattern in ((served, _HIT), (compiled, _MISS)):
                m = pattern.search(line)
                if m:
                    keys.add(m.group(1))
        else:
            sys.stderr.write(line)
    hits, misses = len(served - compiled), len(compiled)
    print(census.table(wall))
    print(f"offline cache: {hits} variants loaded, {misses} compiled afresh")
    print("Taichi's copies by the line that asked for them:")
    print(census.sites())
    return rc


if __name__ == "__main__":
    sys.exit(main())
