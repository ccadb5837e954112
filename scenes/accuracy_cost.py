"""accuracy_cost: thin wrapper, so `python scenes/accuracy_cost.py` runs in a source checkout.

The scene lives in emtaichi/scenes/accuracy_cost.py and ships with the package (`emtaichi run accuracy_cost` works from
any directory after installation).
"""
import importlib

_module = importlib.import_module("emtaichi.scenes.accuracy_cost")
globals().update({k: v for k, v in vars(_module).items() if not k.startswith("__")})

if __name__ == "__main__":
    _module.scene.main()
