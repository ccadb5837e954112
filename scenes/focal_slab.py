"""focal_slab: thin wrapper, so `python scenes/focal_slab.py` runs in a source checkout.

The scene lives in emtaichi/scenes/focal_slab.py and ships with the package (`emtaichi run focal_slab` works from
any directory after installation).
"""
import importlib

_module = importlib.import_module("emtaichi.scenes.focal_slab")
globals().update({k: v for k, v in vars(_module).items() if not k.startswith("__")})

if __name__ == "__main__":
    _module.scene.main()
