"""The shared fiber description."""

import math

import numpy as np
import pytest

from emtaichi.core.config import ConfigError
from emtaichi.core.fibers import Fibers


def test_parse_forms():
    assert Fibers.parse("iso").kind == "iso"
    assert Fibers.parse("x") == Fibers.uniform(0.0)
    assert Fibers.parse("y").angle == pytest.approx(math.pi / 2)
    assert Fibers.parse("30").angle == pytest.approx(math.radians(30))
    r = Fibers.parse("rotating:10:100")
    assert (r.kind, r.bottom, r.top) == ("rotating", pytest.approx(math.radians(10)),
                                         pytest.approx(math.radians(100)))
    for bad in ("", "rotating:1", "nan", "z"):
        with pytest.raises(ConfigError):
            Fibers.parse(bad)


def test_rotating_is_linear_x_at_bottom_y_at_top():
    f = Fibers.rotating()
    nz = 5
    a = f.layer_angles(nz)
    np.testing.assert_allclose(a, np.linspace(0, math.pi / 2, nz), atol=1e-15)
    d = f.direction_at([0.0, 1.0])
    np.testing.assert_allclose(d, [[1, 0, 0], [0, 1, 0]], atol=1e-15)
    # cube layers sit halfway between node layers
    np.testing.assert_allclose(f.layer_angles(nz, cubes=True), 0.5 * (a[1:] + a[:-1]), atol=1e-15)
    np.testing.assert_allclose(np.linalg.norm(f.direction_at(np.linspace(0, 1, 7)), axis=-1), 1.0)
