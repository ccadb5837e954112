"""aniso_target_2d: thin wrapper, so `python scenes/aniso_target_2d.py` runs in a source checkout.

The scene lives in emtaichi/scenes/aniso_target_2d.py and ships with the package (`emtaichi run aniso_target_2d` works from
any directory after installation).
"""
import importlib

_module = importlib.import_module("emtaichi.scenes.aniso_target_2d")
globals().update({k: v for k, v in vars(_module).items() if not k.startswith("__")})

if __name__ == "__main__":
    _module.scene.main()
