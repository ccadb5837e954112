"""msm_bar: thin wrapper, so `python scenes/msm_bar.py` runs in a source checkout.

The scene lives in emtaichi/scenes/msm_bar.py and ships with the package (`emtaichi run msm_bar` works from
any directory after installation).
"""
import importlib

_module = importlib.import_module("emtaichi.scenes.msm_bar")
globals().update({k: v for k, v in vars(_module).items() if not k.startswith("__")})

if __name__ == "__main__":
    _module.scene.main()
