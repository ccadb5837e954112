"""scroll_slab: thin wrapper, so `python scenes/scroll_slab.py` runs in a source checkout.

The scene lives in emtaichi/scenes/scroll_slab.py and ships with the package (`emtaichi run scroll_slab` works from
any directory after installation).
"""
import importlib

_module = importlib.import_module("emtaichi.scenes.scroll_slab")
globals().update({k: v for k, v in vars(_module).items() if not k.startswith("__")})

if __name__ == "__main__":
    _module.scene.main()
