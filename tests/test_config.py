"""Parameter validation: every refusal names the parameter, the value and what is allowed."""

import dataclasses
import math
from dataclasses import dataclass

import pytest

from emtaichi.core.config import Config, ConfigError, param
from emtaichi.core.fibers import Fibers


@dataclass(frozen=True)
class P(Config):
    cells: int = param(320, "cells per side", ge=8)
    dx: float = param(3e-4, "spacing", unit="m", gt=0.0)
    bc: str = param("free", "boundary", choices=("free", "fixed"))
    fibers: str = param("iso", "fibers", check=Fibers.check_text, allowed="iso, x, y or an angle in degrees")
    flag: bool = param(False, "a switch")
    sizes: tuple[float, ...] = param((1.0, 2.0), "a list")

    def check(self):
        if self.cells % 2:
            raise ConfigError(f"cells must be even, got {self.cells}")


def test_defaults_validate_and_serialise():
    p = P()
    assert p.to_dict() == {"cells": 320, "dx": 3e-4, "bc": "free", "fibers": "iso", "flag": False,
                           "sizes": [1.0, 2.0]}


def test_issue_example_message():
    with pytest.raises(ConfigError) as e:
        P.from_overrides({"cells": "3"})
    assert str(e.value) == "cells must be an integer >= 8, got 3"


@pytest.mark.parametrize("key,value,fragment", [
    ("cells", "abc", "cells must be an integer"),
    ("cells", "8.5", "cells must be an integer"),
    ("dx", "nan", "dx must be a number > 0 (finite), got"),
    ("dx", "inf", "dx must be a number > 0 (finite), got"),
    ("dx", "-1", "got -1.0"),
    ("bc", "clamped", "bc must be one of free, fixed, got 'clamped'"),
    ("fibers", "diagonal", "fibers must be iso, x, y or an angle in degrees, got 'diagonal'"),
    ("flag", "maybe", "flag must be a boolean"),
    ("sizes", "1,nan", "sizes must be a comma-separated list"),
])
def test_bad_values_are_refused_with_one_line(key, value, fragment):
    with pytest.raises(ConfigError) as e:
        P.from_overrides({key: value})
    msg = str(e.value)
    assert fragment in msg and "\n" not in msg


def test_unknown_key_lists_allowed():
    with pytest.raises(ConfigError, match="unknown parameter 'cell'; allowed: bc, cells"):
        P.from_overrides({"cell": "3"})


def test_python_values_and_cross_field_check():
    with pytest.raises(ConfigError, match="cells must be even, got 9"):
        P(cells=9)
    with pytest.raises(ConfigError):
        P(dx=math.inf)
    with pytest.raises(ConfigError):
        P(cells=True)  # a bool is not an integer count
    p = P.from_overrides({"cells": "64", "flag": "yes", "sizes": "1, 2.5"})
    assert (p.cells, p.flag, p.sizes) == (64, True, (1.0, 2.5))
    assert p.replace(cells=16).cells == 16
    with pytest.raises(ConfigError, match="cells must be an integer >= 8, got 2"):
        p.replace(cells=2)


def test_frozen():
    """A validated parameter set cannot be changed behind the validation: assignment raises the
    dataclass error and leaves the value as it was; replace() is the validated way."""
    p = P()
    with pytest.raises(dataclasses.FrozenInstanceError, match="cannot assign to field 'cells'"):
        p.cells = 10
    assert p.cells == 320
    with pytest.raises(ConfigError, match="cells must be an integer >= 8, got 2"):
        p.replace(cells=2)


def test_describe_rows_have_default_unit_rule():
    rows = {r[0]: r for r in P.describe()}
    assert rows["dx"][1:4] == ("0.0003", "m", "a number > 0 (finite)")
    assert rows["cells"][3] == "an integer >= 8"


@dataclass(frozen=True)
class Presetted(Config):
    preset: str = param("balanced", "numerical preset", choices=("fast", "balanced", "seed"))
    dt: float = param(1e-4, "step", unit="s", gt=0.0)
    m: int = param(2, "coarsening", ge=1, le=4)
    cells: int = param(40, "cells", ge=8)


Presetted.PRESETS = {"fast": {"dt": 2e-4, "m": 3}, "balanced": {"dt": 1e-4, "m": 2},
                     "seed": {"dt": 2e-4, "m": 1}}


def test_preset_sits_between_defaults_and_explicit_values():
    Presetted.check_presets()
    assert Presetted.from_overrides({}) == Presetted()
    s = Presetted.from_overrides({"preset": "seed"})
    assert (s.dt, s.m, s.cells) == (2e-4, 1, 40)
    # an explicit value overrides the preset's, in either order on the command line
    s2 = Presetted.from_overrides({"m": "4", "preset": "seed"})
    assert (s2.preset, s2.dt, s2.m) == ("seed", 2e-4, 4)
    with pytest.raises(ConfigError, match="preset must be one of fast, balanced, seed, got 'best'"):
        Presetted.from_overrides({"preset": "best"})


def test_broken_presets_are_programming_errors():
    @dataclass(frozen=True)
    class Q(Presetted):
        pass

    Q.PRESETS = {"balanced": {"dt": 1e-4, "m": 2}, "seed": {"mm": 1}, "fast": {}}
    with pytest.raises(TypeError, match="preset 'seed' names unknown fields"):
        Q.check_presets()
    Q.PRESETS = {"balanced": {"m": 3}, "seed": {}, "fast": {}}
    with pytest.raises(TypeError, match="default preset 'balanced' differs from the field defaults in"):
        Q.check_presets()
    Q.PRESETS = {"balanced": {}, "seed": {"m": 9}, "fast": {}}
    with pytest.raises(TypeError, match="preset .seed. is invalid: m must be an integer >= 1 and <= 4, got 9"):
        Q.check_presets()
