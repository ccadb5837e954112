"""Compare two folders of scene outputs bit for bit: every dataset and attribute of each NAME.h5, and every
value of each NAME.json, apart from what measures the machine rather than the physics (wall times,
timings, dates, host, process ids, versions).

    python scenes/compare_records.py DIR_A DIR_B [NAME ...]

Exit status 0 when every record in both folders agrees, 1 otherwise (each difference on one line). Used to
check that a change of the code's layout leaves every result unchanged (docs/architecture.md).
"""

import argparse
import json
import re
import sys
from pathlib import Path

import h5py
import numpy as np

#: keys (JSON keys, HDF5 attribute names) whose values measure the machine, not the physics
MACHINE = re.compile(r"(wall|elapsed|timing|_time_s$|^time_s$|date|host|pid|version|cpu|machine|"
                     r"^cost$|duration|started|finished|created|_wall_|^analysis_parts_s$|^analysis_s$|"
                     r"^assembly_s$|^frame_loop_s$|^setup_s$|^solve_s_per_frame$|^equilibrium_s$|"
                     r"^mechanics_start_s$)", re.I)
#: values computed by ARPACK, whose random start vector moves the last bits from run to run: equal to
#: 1e-9 relative (the modal check's decision is taken on a ratio known to 1e-3)
NEAR = re.compile(r"modal_check")


def _same(a, b) -> bool:
    a, b = np.asarray(a), np.asarray(b)
    if a.shape != b.shape or a.dtype != b.dtype:
        return False
    if a.dtype.kind in "fc":
        return bool(np.array_equal(a, b, equal_nan=True))
    return bool(np.array_equal(a, b))


def _json_diff(a, b, path, out):
    if isinstance(a, dict) and isinstance(b, dict):
        for k in sorted(set(a) | set(b)):
            if MACHINE.search(k):
                continue
            if k not in a or k not in b:
                out.append(f"{path}.{k}: only in {'B' if k not in a else 'A'}")
            else:
                _json_diff(a[k], b[k], f"{path}.{k}", out)
    elif isinstance(a, list) and isinstance(b, list) and len(a) == len(b):
        for i, (x, y) in enumerate(zip(a, b)):
            _json_diff(x, y, f"{path}[{i}]", out)
    elif (isinstance(a, float) and isinstance(b, float) and NEAR.search(path)
          and abs(a - b) <= 1e-9 * max(abs(a), abs(b))):
        pass
    elif a != b and not (isinstance(a, float) and isinstance(b, float) and a != a and b != b):
        out.append(f"{path}: {str(a)[:60]} != {str(b)[:60]}")


def _attrs(obj) -> dict:
    out = {}
    for k, v in obj.attrs.items():
        if MACHINE.search(k):
            continue
        if isinstance(v, (bytes, str)) and str(v).lstrip().startswith("{"):
            try:
                v = json.loads(v)
            except ValueError:
                pass
        out[k] = v
    return out


def compare_h5(pa: Path, pb: Path) -> list[str]:
    out = []
    with h5py.File(pa, "r") as fa, h5py.File(pb, "r") as fb:
        items = {}

        def collect(f, tag):
            def visit(name, obj):
                items.setdefault(name, {})[tag] = obj
            f.visititems(visit)
            items.setdefault("/", {})[tag] = f

        collect(fa, "A")
        collect(fb, "B")
        for name in sorted(items):
            d = items[name]
            if MACHINE.search(name.rsplit("/", 1)[-1]):
                continue
            if len(d) != 2:
                out.append(f"{pa.name}:{name}: only in {'A' if 'A' in d else 'B'}")
                continue
            a, b = d["A"], d["B"]
            if isinstance(a, h5py.Dataset) and not _same(a[()], b[()]):
                out.append(f"{pa.name}:{name}: data differ")
            aa, ab = _attrs(a), _attrs(b)
            for k in sorted(set(aa) | set(ab)):
                if k not in aa or k not in ab:
                    out.append(f"{pa.name}:{name}@{k}: only in {'B' if k not in aa else 'A'}")
                elif isinstance(aa[k], (dict, list)) or isinstance(ab[k], (dict, list)):
                    _json_diff(aa[k], ab[k], f"{pa.name}:{name}@{k}", out)
                elif not _same(aa[k], ab[k]):
                    out.append(f"{pa.name}:{name}@{k}: {str(aa[k])[:50]} != {str(ab[k])[:50]}")
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("a", type=Path)
    ap.add_argument("b", type=Path)
    ap.add_argument("names", nargs="*", help="scene names (default: every NAME.h5 in A)")
    args = ap.parse_args(argv)
    # NAME.xdmf.h5 is a record's ParaView sidecar, derived from it: not a record of its own
    names = args.names or sorted(p.stem for p in args.a.glob("*.h5") if not p.name.endswith(".xdmf.h5"))
    diffs = []
    for name in names:
        for suffix in (".h5", ".json"):
            pa, pb = args.a / (name + suffix), args.b / (name + suffix)
            if not pa.is_file() or not pb.is_file():
                diffs.append(f"{name}{suffix}: missing in {'A' if not pa.is_file() else 'B'}")
                continue
            if suffix == ".h5":
                diffs += compare_h5(pa, pb)
            else:
                _json_diff(json.loads(pa.read_text()), json.loads(pb.read_text()), pa.name, diffs)
    for d in diffs:
        print(d)
    print(f"{len(names)} records: " + ("identical" if not diffs else f"{len(diffs)} differences"))
    return 1 if diffs else 0


if __name__ == "__main__":
    sys.exit(main())
