"""The package's layers (docs/architecture.md): each folder of emtaichi/ may import only the folders its
``__init__.py`` names in ``MAY_IMPORT``; no module imports a private name of another; the module import
graph has no cycle. Read from the source (ast), so a new import that runs back up fails here."""

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1] / "emtaichi"


def _module_name(path: Path, root: Path) -> str:
    parts = list(path.relative_to(root.parent).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _imports(path: Path, root: Path):
    """``(line, imported module, names)`` of every import of the package in ``path`` (module level and
    inside functions alike: a lazy import is a dependency too)."""
    mod = _module_name(path, root)
    pkg = mod if path.name == "__init__.py" else mod.rpartition(".")[0]
    top = root.name
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom):
            if node.level:
                base = pkg.split(".")[: len(pkg.split(".")) - node.level + 1]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            if target == top or target.startswith(top + "."):
                names = [a.name for a in node.names]
                # `from pkg import module` imports the module
                subs = [n for n in names if (root.parent / (target + "." + n).replace(".", "/")).with_suffix(".py").exists()
                        or (root.parent / (target + "." + n).replace(".", "/")).is_dir()]
                for n in subs:
                    yield node.lineno, target + "." + n, []
                rest = [n for n in names if n not in subs]
                if rest:
                    yield node.lineno, target, rest
        elif isinstance(node, ast.Import):
            for a in node.names:
                if a.name == top or a.name.startswith(top + "."):
                    yield node.lineno, a.name, []


def _rules(root: Path) -> dict:
    rules = {}
    for init in root.glob("*/__init__.py"):
        tree = ast.parse(init.read_text())
        for node in tree.body:
            if isinstance(node, ast.Assign) and any(getattr(t, "id", "") == "MAY_IMPORT" for t in node.targets):
                rules[init.parent.name] = set(ast.literal_eval(node.value))
    return rules


def violations(root: Path = ROOT) -> list[str]:
    """Every import that breaks a folder's rule, imports a private name, or closes a cycle."""
    top = root.name
    rules = _rules(root)
    out = []
    graph: dict[str, set] = {}
    for path in sorted(root.rglob("*.py")):
        mod = _module_name(path, root)
        parts = mod.split(".")
        folder = parts[1] if len(parts) > 1 and (root / parts[1]).is_dir() else None
        if folder is not None and folder not in rules:
            out.append(f"{path.relative_to(root.parent)}: folder {folder} states no MAY_IMPORT rule")
            continue
        for line, target, names in _imports(path, root):
            tparts = target.split(".")
            tfolder = tparts[1] if len(tparts) > 1 and (root / tparts[1]).is_dir() else None
            where = f"{path.relative_to(root.parent)}:{line}"
            if target == top:
                bad = [n for n in names if n != "__version__"]
                if bad:
                    out.append(f"{where}: imports {', '.join(bad)} from the package root")
            elif folder is None:
                pass                                   # the root's own modules (__main__) sit on top
            elif tfolder is not None and tfolder != folder and tfolder not in rules[folder]:
                out.append(f"{where}: {folder}/ may not import {target} ({tfolder}/ is not in its MAY_IMPORT)")
            elif tfolder is None and tparts[1:] and tparts[1] != "__main__" and folder is not None:
                out.append(f"{where}: {folder}/ imports the top-level module {target}")
            private = [n for n in names if n.startswith("_") and n != "__version__"]
            if private and target != mod:
                out.append(f"{where}: imports private {', '.join(private)} from {target}")
            if target != mod:
                graph.setdefault(mod, set()).add(target)
    # cycles: a depth-first search over the module graph
    state: dict[str, int] = {}

    def visit(m, stack):
        state[m] = 1
        for n in sorted(graph.get(m, ())):
            if n not in graph and n.rpartition(".")[0] in graph and n not in state:
                pass
            if state.get(n) == 1:
                out.append("cycle: " + " -> ".join(stack[stack.index(n):] + [n]))
            elif n not in state:
                visit(n, stack + [n])
        state[m] = 2

    for m in sorted(graph):
        if m not in state:
            visit(m, [m])
    return out


def test_the_package_keeps_its_layers():
    assert violations() == []


def test_every_folder_states_its_rule():
    rules = _rules(ROOT)
    folders = {p.name for p in ROOT.iterdir() if (p / "__init__.py").is_file()}
    assert folders == set(rules)
    assert rules["core"] == set()


def _tree(tmp_path, files: dict) -> Path:
    root = tmp_path / "emtaichi"
    for rel, text in files.items():
        p = root / rel
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(text)
    return root


BASE = {
    "__init__.py": '__version__ = "0"\n',
    "core/__init__.py": "MAY_IMPORT = ()\n",
    "core/config.py": "import math\n",
    "mechanics/__init__.py": "MAY_IMPORT = ('core',)\n",
    "mechanics/lattice.py": "from emtaichi.core.config import math\n",
    "run/__init__.py": "MAY_IMPORT = ('core', 'mechanics')\n",
    "run/scene.py": "from emtaichi import __version__\nfrom emtaichi.mechanics import lattice\n",
}


@pytest.mark.parametrize("rel, text, message", [
    ("core/units.py", "from emtaichi.run.scene import x\n", "core/ may not import emtaichi.run.scene"),
    ("mechanics/strain.py", "def f():\n    from emtaichi.run import scene\n", "mechanics/ may not import emtaichi.run.scene"),
    ("mechanics/strain.py", "from emtaichi.core.config import _hidden\n", "imports private _hidden"),
    ("core/units.py", "import emtaichi.core.config\nfrom emtaichi import core\n", None),
    ("core/config.py", "from emtaichi.core.units import u\n", "cycle"),
    ("plane/__init__.py", "", "states no MAY_IMPORT rule"),
])
def test_the_check_catches_a_new_violation(tmp_path, rel, text, message):
    """The checker on a small tree: clean as built; each added line that breaks a rule is reported."""
    files = dict(BASE)
    assert violations(_tree(tmp_path / "clean", files)) == []
    if message == "cycle":
        files["core/units.py"] = "from emtaichi.core.config import c\n"
    files[rel] = files.get(rel, "") + text if rel != "core/config.py" else text
    found = violations(_tree(tmp_path / "bad", files))
    if message is None:
        assert found == []
    else:
        assert any(message in v for v in found), found
