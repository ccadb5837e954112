"""msm_viscoelastic: thin wrapper, so `python scenes/msm_viscoelastic.py` runs in a source checkout.

The scene lives in emtaichi/scenes/msm_viscoelastic.py and ships with the package (`emtaichi run msm_viscoelastic` works from
any directory after installation).
"""
import importlib

_module = importlib.import_module("emtaichi.scenes.msm_viscoelastic")
globals().update({k: v for k, v in vars(_module).items() if not k.startswith("__")})

if __name__ == "__main__":
    _module.scene.main()
