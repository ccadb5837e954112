"""The scenes a user can run, by name: the modules of :mod:`emtaichi.scenes` and scene scripts found in
folders.

Search order: folders in ``$EMTAICHI_SCENES`` first (a user's own scene shadows a shipped one), then the
package (what a wheel ships), then ``./scenes`` of the working directory and the source tree's
``scenes/`` (development: a scene not yet moved into the package). A name is a name, never a path.
"""

import importlib
import importlib.util
import os
import sys
from pathlib import Path

from emtaichi.core.config import ConfigError
from emtaichi.run.scene import SCENE_NAME, Scene

__all__ = ["find_scene", "list_scenes", "scene_dirs", "load_module"]

#: the source checkout's root when the package is imported from one (an editable install)
REPO_ROOT = Path(__file__).resolve().parents[2]


def _source_tree() -> Path | None:
    """The source checkout this package is imported from (an editable install), or None."""
    pyproject = REPO_ROOT / "pyproject.toml"
    try:
        if pyproject.is_file() and 'name = "emtaichi"' in pyproject.read_text():
            return REPO_ROOT
    except OSError:
        pass
    return None


def scene_dirs() -> list[Path]:
    """Folders searched for ``NAME.py`` scene scripts besides the package: $EMTAICHI_SCENES, ./scenes
    and, in a source checkout, its scenes/."""
    dirs = []
    env = os.environ.get("EMTAICHI_SCENES")
    if env:
        dirs.extend(Path(p) for p in env.split(os.pathsep) if p)
    dirs.append(Path.cwd() / "scenes")
    tree = _source_tree()
    if tree is not None:
        dirs.append(tree / "scenes")
    seen, out = set(), []
    for d in dirs:
        r = d.resolve()
        if r not in seen and r.is_dir():
            seen.add(r)
            out.append(r)
    return out


def _package_scenes() -> list[str]:
    """Names of the scene modules shipped in :mod:`emtaichi.scenes`."""
    import emtaichi.scenes as pkg

    names = []
    for d in pkg.__path__:
        for path in sorted(Path(d).glob("*.py")):
            if not path.stem.startswith("_") and SCENE_NAME.match(path.stem):
                names.append(path.stem)
    return names


def load_module(path: Path):
    name = f"emtaichi_scene_{path.stem}"
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    # Registered before it runs: dataclasses resolve string annotations through sys.modules.
    sys.modules[name] = module
    try:
        spec.loader.exec_module(module)
    except BaseException:
        del sys.modules[name]
        raise
    return module


def _scene_of(module, where: str) -> Scene:
    scene = getattr(module, "scene", None)
    if not isinstance(scene, Scene):
        raise ConfigError(f"{where} defines no Scene named 'scene'")
    return scene


def _candidates(name: str):
    """Where scene ``name`` may be, in search order: ("dir", path) or ("package", module name)."""
    env = os.environ.get("EMTAICHI_SCENES")
    env_dirs = [Path(p).resolve() for p in env.split(os.pathsep) if p] if env else []
    for d in scene_dirs():
        if d in env_dirs:
            yield "dir", d / f"{name}.py"
    if name in _package_scenes():
        yield "package", f"emtaichi.scenes.{name}"
    for d in scene_dirs():
        if d not in env_dirs:
            yield "dir", d / f"{name}.py"


def find_scene(name: str) -> Scene:
    """The scene called ``name`` (see the search order above); ConfigError when there is none."""
    if not isinstance(name, str) or not SCENE_NAME.match(name):
        raise ConfigError(f"scene must be a scene name (letters, digits, underscores; "
                          f"`emtaichi list` shows them), got {name!r}")
    for kind, where in _candidates(name):
        if kind == "package":
            return _scene_of(importlib.import_module(where), where)
        if where.is_file():
            return _scene_of(load_module(where), str(where))
    available = ", ".join(s for s, _ in list_scenes()) or "(none found)"
    raise ConfigError(f"scene must be one of {available}, got {name!r}")


def list_scenes() -> list[tuple[str, str]]:
    """``(name, doc)`` of every scene found (benchmark scripts without a Scene are skipped)."""
    found: dict[str, str] = {}

    def add(loader, key):
        try:
            scene = loader()
        except Exception as exc:  # a broken scene must not hide the others
            found.setdefault(key, f"(fails to load: {type(exc).__name__}: {exc})")
            return
        if isinstance(scene, Scene):
            found.setdefault(scene.name, scene.doc)

    names = set(_package_scenes())
    for d in scene_dirs():
        names.update(p.stem for p in d.glob("*.py")
                     if SCENE_NAME.match(p.stem) and "Scene(" in p.read_text(errors="replace"))
    for name in sorted(names):
        add(lambda n=name: find_scene(n), name)
    return sorted(found.items())
