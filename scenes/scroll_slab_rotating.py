"""scroll_slab_rotating: thin wrapper, so `python scenes/scroll_slab_rotating.py` runs in a source checkout.

The scene lives in emtaichi/scenes/scroll_slab_rotating.py and ships with the package (`emtaichi run scroll_slab_rotating` works from
any directory after installation).
"""
import importlib

_module = importlib.import_module("emtaichi.scenes.scroll_slab_rotating")
globals().update({k: v for k, v in vars(_module).items() if not k.startswith("__")})

if __name__ == "__main__":
    _module.scene.main()
