"""pulse_1d: thin wrapper, so `python scenes/pulse_1d.py` runs in a source checkout.

The scene lives in emtaichi/scenes/pulse_1d.py and ships with the package (`emtaichi run pulse_1d` works from
any directory after installation).
"""
import importlib

_module = importlib.import_module("emtaichi.scenes.pulse_1d")
globals().update({k: v for k, v in vars(_module).items() if not k.startswith("__")})

if __name__ == "__main__":
    _module.scene.main()
