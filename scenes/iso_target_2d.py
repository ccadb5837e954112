"""iso_target_2d: thin wrapper, so `python scenes/iso_target_2d.py` runs in a source checkout.

The scene lives in emtaichi/scenes/iso_target_2d.py and ships with the package (`emtaichi run iso_target_2d` works from
any directory after installation).
"""
import importlib

_module = importlib.import_module("emtaichi.scenes.iso_target_2d")
globals().update({k: v for k, v in vars(_module).items() if not k.startswith("__")})

if __name__ == "__main__":
    _module.scene.main()
