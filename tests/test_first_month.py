"""What a user met in the first month (issue 31), each finding tested the way it was found: the command
as the user typed it, and a refusal or the correct output."""

import json
import math

import numpy as np
import pytest

from emtaichi.core.config import ConfigError


# -- item 2: one angle unit for fibers (radians), and a refusal of values that cannot be radians ------------

def test_check_fiber_angles_takes_radians_and_refuses_degrees():
    """The one check of a fiber field (Python API and command line) takes radians: a fiber rotating from
    -pi/3 to pi/3 passes unchanged; the same field in degrees (-60 to 60) cannot be radians (beyond 2 pi)
    and is refused in one line that says so and gives the conversion."""
    from emtaichi.core.tissue import check_fiber_angles

    shape = (4, 3, 5)
    rad = np.broadcast_to(np.linspace(-math.pi / 3, math.pi / 3, 5), shape).copy()
    np.testing.assert_array_equal(check_fiber_angles(rad, shape), rad)
    with pytest.raises(ConfigError) as e:
        check_fiber_angles(np.degrees(rad), shape)
    msg = str(e.value)
    assert "\n" not in msg and "radians" in msg and "degrees" in msg and "-1.047 rad" in msg
    # off the tissue any value is allowed (it is not used)
    mask = np.ones(shape, bool)
    mask[0] = False
    far = rad.copy()
    far[0] = 1e3
    np.testing.assert_array_equal(check_fiber_angles(far, shape, mask)[1:], rad[1:])


def test_a_fiber_field_in_degrees_on_the_command_line_is_refused(tmp_path, capsys, wedge_tool):
    """The finding: the README's wedge with a fiber field written in the other unit ran with fibers along
    x. ``emtaichi run scroll_cube --quick --set mask=wedge.npy --set fiber_field=fibers.npy`` with the
    example's fibers in degrees: exit 2, one line naming fiber_field, before anything is written. The
    example tool writes radians, which the same check takes."""
    from emtaichi.apps.cli import main
    from emtaichi.record.movie_files import load_fiber_field

    mask = wedge_tool.wedge(24, 24, 6)
    fib = wedge_tool.rotating_fibers(mask)
    assert math.isclose(fib[mask].min(), -math.pi / 3) and math.isclose(fib[mask].max(), math.pi / 3)
    np.save(tmp_path / "wedge.npy", mask)
    np.save(tmp_path / "fibers.npy", fib)
    np.testing.assert_allclose(load_fiber_field(str(tmp_path / "fibers.npy"), mask.shape, mask), fib)
    np.save(tmp_path / "fibers.npy", np.degrees(fib))
    capsys.readouterr()
    out = tmp_path / "o"
    assert main(["run", "scroll_cube", "--quick", "--out", str(out), "--set", f"mask={tmp_path / 'wedge.npy'}",
                 "--set", f"fiber_field={tmp_path / 'fibers.npy'}"]) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and "fiber_field" in lines[0] and "radians" in lines[0], lines
    assert not out.exists()


def test_make_wedge_tissue_help_shows_its_defaults(wedge_tool, capsys):
    """``python scenes/make_wedge_tissue.py --help`` shows each option's default (it showed none)."""
    with pytest.raises(SystemExit):
        wedge_tool.main(["--help"])
    import re

    out = capsys.readouterr().out
    options = " ".join(out.split("options:", 1)[1].split())   # argparse wraps the help lines
    for opt, default in (("--nx", "50"), ("--ny", "50"), ("--nz", "6"), ("--fibers", "none")):
        assert re.search(rf"{opt} \S+ ((?! --[a-z]).)*\(default: {default}\)", options), (opt, options)
    assert "radians" in options
