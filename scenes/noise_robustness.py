"""noise_robustness: thin wrapper, so `python scenes/noise_robustness.py` runs in a source checkout.

The scene lives in emtaichi/scenes/noise_robustness.py and ships with the package (`emtaichi run noise_robustness` works from
any directory after installation).
"""
import importlib

_module = importlib.import_module("emtaichi.scenes.noise_robustness")
globals().update({k: v for k, v in vars(_module).items() if not k.startswith("__")})

if __name__ == "__main__":
    _module.scene.main()
