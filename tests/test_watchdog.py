"""The non-finite watchdog: it finds the first non-finite entry exactly, reports it in one line, runs on
its cadence, and stops a real blow-up (a step above the stability limit with the step check bypassed)
with the record kept readable and ``complete = false``."""

import json
import math
import subprocess
import sys
import textwrap

import h5py
import numpy as np
import pytest

from emtaichi.core.config import ConfigError
from emtaichi.core.watchdog import NonFiniteError, Watchdog, first_nonfinite


def test_numpy_arrays_first_entry_index_position_time_step():
    """A vector array with two bad entries: the first in C order is named with its node index, its
    component, its position origin + index * spacing, the value, the time and the step, on one line."""
    u = np.zeros((4, 5, 6, 3))
    u[3, 0, 0, 2] = np.inf          # later in C order
    u[2, 3, 1, 1] = np.nan          # first in C order
    wd = Watchdog({"u": u}, spacing=(0.5e-3, 0.25e-3, 1e-3), origin=(1e-3, 0.0, 0.0), every=10)
    with pytest.raises(NonFiniteError) as info:
        wd.check_now(0.0125, 250)
    e = info.value
    assert isinstance(e, ConfigError)
    assert e.field == "u" and e.index == (2, 3, 1) and e.component == 1 and math.isnan(e.value)
    assert e.position == pytest.approx((1e-3 + 2 * 0.5e-3, 3 * 0.25e-3, 1 * 1e-3))
    assert e.t == 0.0125 and e.step == 250
    msg = str(e)
    assert "\n" not in msg
    for part in ("u[2, 3, 1]", "component y", "x = 2 mm", "y = 0.75 mm", "z = 1 mm",
                 "t = 0.0125 s", "step 250", "2 of 360 entries"):
        assert part in msg, (part, msg)


def test_clean_fields_pass_and_cadence():
    """Finite fields pass; check() runs a reduction only ``every`` steps after the previous one, and
    force=True runs one at once."""
    a = np.ones((8, 8))
    wd = Watchdog({"a": a}, spacing=1.0, every=10)
    ran = [s for s in range(1, 41) if wd.check(0.0, s)]
    assert ran == [10, 20, 30, 40] and wd.checks == 4 and wd.last_step == 40
    # a caller on a cadence that does not divide `every` is still served at least every 10 steps
    wd2 = Watchdog({"a": a}, spacing=1.0, every=10)
    ran = [s for s in range(7, 71, 7) if wd2.check(0.0, s)]
    assert ran == [14, 28, 42, 56, 70]
    assert wd2.check(0.0, 71, force=True) and wd2.last_step == 71
    a[3, 4] = -np.inf
    assert not wd.check(0.0, 45)  # not due: no reduction
    with pytest.raises(NonFiniteError, match=r"a\[3, 4\] .*step 50.*last finite check at step 40"):
        wd.check(0.0, 50)


def test_arrays_handed_at_check_time_and_bad_arguments():
    wd = Watchdog({"U": None}, spacing=1e-3, every=1)
    wd.check_now(0.0, 1, U=np.zeros(5))
    with pytest.raises(NonFiniteError, match=r"U\[4\] \(x = 4 mm\)"):
        wd.check_now(0.1, 2, U=np.array([0, 0, 0, 0, np.nan]))
    with pytest.raises(ConfigError, match="has no value"):
        wd.check_now(0.0, 3)
    with pytest.raises(ConfigError, match="every must be an integer >= 1, got 0"):
        Watchdog({"U": np.zeros(3)}, every=0)
    with pytest.raises(ConfigError, match="spacing must be"):
        Watchdog({"U": np.zeros(3)}, spacing=-1.0)
    with pytest.raises(ConfigError, match="fields must name"):
        Watchdog({})
    # integer arrays are always finite
    Watchdog({"i": np.arange(4)}).check_now(0.0, 0)


def test_first_nonfinite_reference():
    assert first_nonfinite(np.zeros((3, 3))) is None
    a = np.zeros((3, 4, 2, 2))
    a[1, 2, 1, 0] = np.inf
    assert first_nonfinite(a, 2) == ((1, 2), 2, math.inf)


@pytest.mark.parametrize("kind", ["scalar3d", "vector3d", "scalar2d", "vector1d", "matrix2d"])
def test_taichi_reduction_counts_exactly(ti_any, kind):
    """The bit-pattern reduction finds nan, +inf and -inf (and only them: the largest finite value and
    denormals pass) in f32 and f64 fields of every layout, at random positions, and names the same
    first entry as numpy."""
    ti, prec = ti_any
    dt = ti.f32 if prec == "f32" else ti.f64
    npd = np.float32 if prec == "f32" else np.float64
    shape, ctor, trail = {
        "scalar3d": ((7, 6, 5), lambda s: ti.field(dt, shape=s), ()),
        "vector3d": ((7, 6, 5), lambda s: ti.Vector.field(3, dt, shape=s), (3,)),
        "scalar2d": ((9, 11), lambda s: ti.field(dt, shape=s), ()),
        "vector1d": ((13,), lambda s: ti.Vector.field(2, dt, shape=s), (2,)),
        "matrix2d": ((4, 5), lambda s: ti.Matrix.field(2, 3, dt, shape=s), (2, 3)),
    }[kind]
    f = ctor(shape)
    rng = np.random.default_rng(11)
    a = rng.standard_normal(shape + trail).astype(npd)
    fi = np.finfo(npd)
    a.reshape(-1)[:3] = [fi.max, -fi.max, fi.tiny / 4]  # extreme but finite
    f.from_numpy(a)
    wd = Watchdog({"f": f}, spacing=1e-3, every=1)
    wd.check_now(0.0, 0)
    flat = a.reshape(-1)
    for bad in (np.nan, np.inf, -np.inf):
        b = flat.copy()
        pos = rng.choice(b.size - 3, size=2, replace=False) + 3
        b[pos] = bad
        f.from_numpy(b.reshape(a.shape))
        with pytest.raises(NonFiniteError) as info:
            wd.check_now(1.0, 7)
        nd = len(shape)
        idx, comp, _ = first_nonfinite(b.reshape(a.shape), nd)
        assert info.value.index == idx and info.value.component == comp
        assert f"2 of {b.size} entries" in str(info.value)
        f.from_numpy(a)
        wd.check_now(2.0, 8)


def test_lattice_blow_up_is_caught(ti_f64):
    """A lattice stepped at 2x its Gershgorin bound (above its true stability limit, which is below
    1.5x the bound; the step check bypassed) grows exponentially and overflows; the watchdog on u and v stops it, naming a node of the lattice at its
    position index * a. The same lattice at 0.9x the bound runs clean through the same number of steps."""
    from emtaichi.mechanics.lattice import Lattice, LatticeParams

    P = LatticeParams.seed_slab()
    shape = (6, 5, 4)
    rng = np.random.default_rng(2)
    u0 = 1e-3 * P.a * rng.standard_normal(shape + (3,))
    lat = Lattice(P, shape, damping=False)
    bound = lat.stability()["dt_max"]
    wd = Watchdog({"u": lat.u, "v": lat.v}, spacing=P.a, every=50)
    lat.set_state(u0, None)
    for s in range(1, 5001):
        lat.step(0.9 * bound)
        wd.check(lat.t, s)
    assert wd.checks == 100
    lat.set_state(u0, None)
    lat.check_dt = lambda dt, gamma=None: None     # bypass the step check
    # the empirical limit of this lattice is below 1.5x the Gershgorin bound (docs/lattice.md): 2x is
    # above it
    wd = Watchdog({"u": lat.u, "v": lat.v}, spacing=P.a, every=50)
    with pytest.raises(NonFiniteError) as info:
        for s in range(1, 5001):
            lat.step(2.0 * bound)
            wd.check(lat.t, s)
    e = info.value
    assert e.field in ("u", "v") and e.step % 50 == 0 and e.step < 5000
    assert all(0 <= i < n for i, n in zip(e.index, shape))
    assert e.position == pytest.approx(tuple(i * P.a for i in e.index))
    assert e.t == pytest.approx(e.step * 2.0 * bound, rel=1e-9)


BLOW_UP = textwrap.dedent("""
    import sys
    import emtaichi.excitation.karma as E
    E._refuse = lambda *a, **k: None      # bypass the step check (test only)
    from emtaichi.apps.cli import main
    sys.exit(main(sys.argv[1:]))
""")


def test_scene_blow_up_one_line_and_record_kept(tmp_path):
    """pulse_1d through ``emtaichi run`` at 1.6x the step bound (the check bypassed): exit status 2,
    one line on stderr naming the field, node, position, time and step; the record keeps the frames
    written before the check with complete = false, and NAME.json says complete false with the error."""
    from emtaichi.excitation.karma import KarmaParams, check_time_step

    dx = 3e-4
    dt = 1.6 * check_time_step(0.1e-3, dx, 1, KarmaParams())["dt_max"]
    out = tmp_path / "out"
    cmd = [sys.executable, "-c", BLOW_UP, "run", "pulse_1d", "--quick", "--out", str(out),
           "--no-rerun", "--log-level", "WARNING", "--set", f"dt={dt!r}"]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert r.returncode == 2, r.stderr
    lines = [l for l in r.stderr.splitlines() if l.strip() and not l.startswith("[Taichi]")]
    assert len(lines) == 1, r.stderr
    line = lines[0]
    assert line.startswith("pulse_1d: non-finite value") and "Traceback" not in r.stderr
    for part in ("in field ", "(x = ", " mm)", "at t = ", ", step "):
        assert part in line, line
    step = int(line.split(", step ")[1].split(" ")[0])
    every_frame = round(2e-3 / dt)  # pulse_1d's record cadence (output_dt 2 ms) in steps
    assert step >= 50 and step % every_frame == 0  # the first frame 50 or more steps in
    with h5py.File(out / "pulse_1d.h5", "r") as f:
        assert bool(f.attrs["complete"]) is False
        t = f["time"][:]
        U = f["fields/U"][:]
    assert len(t) >= 1 and U.shape == (len(t), 60)
    assert t[-1] < step * dt  # the frame of the failing check was not written
    assert np.isfinite(U[0]).all()
    meta = json.loads((out / "pulse_1d.json").read_text())
    assert meta["complete"] is False and "NonFiniteError" in meta["error"]


def test_watchdog_as_a_driver_handler(ti_f64):
    """The shared time loop (emtaichi.run.driver.Driver) takes the watchdog as a handler: it checks on the
    driver's cadence, and a lattice stepped at twice its bound (the check bypassed) stops the run
    with the NonFiniteError at a step of that cadence, before the run's end."""
    from emtaichi.run.driver import Driver
    from emtaichi.mechanics.lattice import Lattice, LatticeParams

    P = LatticeParams.seed_slab()
    shape = (5, 4, 3)
    lat = Lattice(P, shape, damping=False)
    lat.set_state(1e-3 * P.a * np.random.default_rng(1).standard_normal(shape + (3,)), None)
    dt = 0.9 * lat.stability()["dt_max"]
    wd = Watchdog({"u": lat.u, "v": lat.v}, spacing=P.a, every=25)
    drv = Driver(lambda: lat.step(dt), dt=dt, t_end=1000 * dt)
    drv.every_steps(wd.every, wd, name="watchdog_s")
    timings = drv.run()
    assert wd.checks == 40 and wd.last_step == 1000 and "watchdog_s" in timings

    lat.set_state(1e-3 * P.a * np.random.default_rng(1).standard_normal(shape + (3,)), None)
    lat.check_dt = lambda dt, gamma=None: None
    dt = 2.0 * lat.stability()["dt_max"]
    wd = Watchdog({"u": lat.u, "v": lat.v}, spacing=P.a, every=25)
    drv = Driver(lambda: lat.step(dt), dt=dt, t_end=5000 * dt)
    drv.every_steps(wd.every, wd, name="watchdog_s")
    with pytest.raises(NonFiniteError) as info:
        drv.run()
    assert info.value.step % 25 == 0 and info.value.step < 5000
    assert drv.step_count == info.value.step
    assert info.value.t == pytest.approx(drv.t, rel=1e-12)


def test_half_precision_and_integer_fields(ti_f32):
    """f16 fields are checked through a numpy copy (no 16-bit integer cast in the kernel); integer
    fields are skipped (always finite)."""
    ti = ti_f32
    h = ti.field(ti.f16, shape=(4, 3))
    i = ti.field(ti.i32, shape=(4,))
    wd = Watchdog({"h": h, "i": i}, spacing=(1e-3, 2e-3))
    wd.check_now(0.0, 0)
    a = np.zeros((4, 3), np.float16)
    a[2, 1] = np.inf
    h.from_numpy(a)
    with pytest.raises(NonFiniteError, match=r"h\[2, 1\] \(x = 2 mm, y = 2 mm\)"):
        wd.check_now(0.0, 1)
