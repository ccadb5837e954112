"""The coupled electromechanics stepper: fused = separate, effect selection, the free cube under uniform
tension, coarse mechanics (conservative restriction), time interpolation of the tension."""

import math

import numpy as np
from conftest import _init_taichi  # the tests folder is on the path
import pytest

from emtaichi.core.config import ConfigError
from emtaichi.core.fibers import Fibers


def _em():
    from emtaichi.coupled import electromechanics as m

    return m


def _initial_state(shape, rng):
    """A wave front at the x- face (U above threshold), rest elsewhere, and a rough tension."""
    x = np.arange(shape[0])[:, None, None] * np.ones(shape)
    U = 3.0 * (x < 3)
    return U, np.zeros(shape), 0.05 * rng.random(shape)


def step_apart(em, ex, lat, ta, dt, steps):
    """``steps`` fused steps of ``em`` beside the reference: the standalone Excitation ``ex`` a step,
    then ``n_sub`` substeps of the standalone Lattice ``lat`` with the tension (field ``ta``)
    interpolated linearly in time over the step."""
    for _ in range(steps):
        em.step()
        told = ex.Ta.to_numpy()
        ex.step(dt)
        tnew = ex.Ta.to_numpy()
        for s in range(em.n_sub):
            ta.from_numpy(told + (s + 1) / em.n_sub * (tnew - told))
            lat.step(em.dt_mech, ta=ta)


# fibers x with -m slow: the rotating case runs the same fused kernel through every fiber angle
@pytest.mark.parametrize("fibers", [pytest.param("x", marks=pytest.mark.slow), "rotating"])
def test_fused_step_equals_excitation_then_lattice_substeps(ti_f64, fibers):
    """One fused kernel per substep gives what "excitation step, then n lattice substeps with the
    tension interpolated linearly in time" gives with the standalone Excitation and Lattice (round-off)."""
    m = _em()
    from emtaichi.excitation.karma import Excitation
    from emtaichi.mechanics.lattice import Lattice

    ti = ti_f64
    shape, dx, dt = (8, 7, 5), 3e-4, 1e-4
    fib = Fibers.parse(fibers)
    em = m.ElectroMechanics(shape, dx, dt, precision="f64", fibers=fib)
    assert em.n_sub > 1 and em.lat.shape == shape
    U0, v0, Ta0 = _initial_state(shape, np.random.default_rng(1))
    em.ex.set_state(U0, v0, Ta0)
    em.start_mechanics("rest")

    ex = Excitation(shape, dx, params=em.karma, fibers=fib, precision="f64")
    ex.set_state(U0, v0, Ta0)
    lat = Lattice(em.mech_params, shape, fib, precision="f64", active=True, drag=True, serial=True)
    ta = ti.field(ti.f64, shape=shape)
    ta.from_numpy(Ta0)
    lat.set_state(None, None, ta)
    step_apart(em, ex, lat, ta, dt, 4)
    u_ref = lat.u.to_numpy()
    assert np.abs(u_ref).max() > 1e-6            # the tension moved the lattice
    assert np.abs(em.lat.u.to_numpy() - u_ref).max() <= 1e-12 * np.abs(u_ref).max()
    assert np.abs(em.lat.v.to_numpy() - lat.v.to_numpy()).max() <= 1e-11 * np.abs(lat.v.to_numpy()).max()
    for name in ("U", "Ta"):
        a, b = getattr(em.ex, name).to_numpy(), getattr(ex, name).to_numpy()
        assert np.abs(a - b).max() <= 1e-14 * np.abs(b).max()
    assert em.t == pytest.approx(4 * dt) and em.lat.t == pytest.approx(4 * dt)


def test_excitation_only_run_is_excitation_alone_without_lattice_fields(ti_f32):
    """effects=excitation,tension: bit for bit Excitation.step, and nothing of the mechanics exists."""
    m = _em()
    from emtaichi.excitation.karma import Excitation

    shape, dx, dt = (9, 8, 4), 3e-4, 1e-4
    fib = Fibers.rotating()
    em = m.ElectroMechanics(shape, dx, dt, effects=m.Effects.parse("excitation,tension"), fibers=fib)
    assert em.lat is None and em.strain is None and not hasattr(em, "_tc")
    U0, v0, Ta0 = _initial_state(shape, np.random.default_rng(2))
    ex = Excitation(shape, dx, params=em.karma, fibers=fib, precision="f32")
    for e in (em.ex, ex):
        e.set_state(U0, v0, Ta0)
    em.step(30)
    ex.step(dt, 30)
    for name in ("U", "v", "Ta"):
        assert np.array_equal(getattr(em.ex, name).to_numpy(), getattr(ex, name).to_numpy())
    with pytest.raises(ConfigError, match="mechanics is not among the effects"):
        em.start_mechanics()


@pytest.mark.parametrize("text, message", [
    ("", "subset of excitation, tension, mechanics"),
    ("excitation,strain", "subset of excitation, tension, mechanics"),
    ("tension", "tension needs excitation"),
    ("excitation,mechanics", "mechanics needs tension"),
])
def test_effects_are_validated(text, message):
    m = _em()
    with pytest.raises(ConfigError, match=message):
        m.Effects.parse(text)
    assert m.Effects.check_text(text) is not None


def test_effects_accept_every_valid_combination():
    m = _em()
    for text in ("excitation", "excitation,tension", "excitation,tension,mechanics", "tension,mechanics,excitation"):
        assert m.Effects.check_text(text) is None, text


@pytest.mark.parametrize("angle, mode", [(0.0, "relax"), (math.pi / 2, "quasistatic")])
def test_free_cube_uniform_tension_through_the_coupled_stepper(ti_f64, angle, mode):
    """A prescribed uniform Ta, brought to equilibrium by start_mechanics (dynamic relaxation or Newton): shortening -Ta E / E_v along the fibers and
    widening nu_v Ta E / E_v across (the lattice's exact uniform-stress equilibrium; Ta = 1e-3 makes the
    geometric nonlinearity O(1e-3): tolerance 1 %)."""
    m = _em()
    shape = (7, 6, 5)
    em = m.ElectroMechanics(shape, 3e-4, 1e-4, effects=m.Effects.parse("mechanics", prescribed_tension=True),
                            fibers=Fibers.uniform(angle), precision="f64")
    assert em.ex is None
    ta = 1e-3
    em.set_tension(np.full(shape, ta))
    info = em.start_mechanics(mode, tol=1e-9)
    assert info["converged"]
    em.strain.compute()
    E = em.strain.tensor()
    P = em.mech_params
    e_f = -ta * P.E / P.E_v
    along = 0 if angle == 0.0 else 1
    assert E[..., along, along].mean() == pytest.approx(e_f, rel=0.01)
    assert E[..., 1 - along, 1 - along].mean() == pytest.approx(-P.nu_v * e_f, rel=0.01)
    assert E[..., 2, 2].mean() == pytest.approx(-P.nu_v * e_f, rel=0.01)
    assert em.fiber_strain_nodes().mean() == pytest.approx(e_f, rel=0.01)
    # and it stays there when stepped dynamically (an equilibrium under a steady tension)
    em.step(3)
    assert em.fiber_strain_cubes().mean() == pytest.approx(e_f, rel=0.01)


@pytest.mark.parametrize("mc", [3, 4])
def test_coarse_lattices_keep_the_uniform_tension_equilibrium(ti_f64, mc):
    """mech_coarsen 3 and 4: a uniform prescribed Ta restricted conservatively stays uniform on the coarse
    lattice, whose equilibrium is then the same homogeneous state as the single lattice's (it does not
    depend on the spacing): fiber strain -Ta E / E_v, transverse nu_v Ta E / E_v (1 %, as above)."""
    m = _em()
    shape = (13, 13, 13)
    em = m.ElectroMechanics(shape, 3e-4, 1e-4, effects=m.Effects.parse("mechanics", prescribed_tension=True),
                            fibers=Fibers.uniform(0.0), precision="f64", mech_coarsen=mc)
    assert em.lat.shape == tuple((n - 1) // mc + 1 for n in shape)
    ta = 1e-3
    em.set_tension(np.full(shape, ta))
    assert em.start_mechanics("quasistatic", tol=1e-9)["converged"]
    em.strain.compute()
    E = em.strain.tensor()
    P = em.mech_params
    e_f = -ta * P.E / P.E_v
    assert E[..., 0, 0].mean() == pytest.approx(e_f, rel=0.01)
    assert np.ptp(E[..., 0, 0]) <= 1e-3 * abs(e_f)          # homogeneous
    assert E[..., 1, 1].mean() == pytest.approx(-P.nu_v * e_f, rel=0.01)
    assert em.fiber_strain_nodes().mean() == pytest.approx(e_f, rel=0.01)


def test_rotating_fibers_free_cube_has_zero_net_force_and_torque(ti_f64):
    """All lattice forces are internal pairs: with rotating fibers and a real, nonuniform tension the
    total force and torque on the free cube vanish to round-off while it deforms."""
    m = _em()
    shape = (8, 8, 6)
    em = m.ElectroMechanics(shape, 3e-4, 1e-4, fibers=Fibers.rotating(), precision="f64")
    U0, v0, Ta0 = _initial_state(shape, np.random.default_rng(3))
    em.ex.set_state(U0, v0, Ta0)
    em.start_mechanics("rest")
    em.step(5)
    F, T = em.net_force_torque()
    f = em.lat.internal_force()
    scale = np.abs(f).sum()
    size = (max(shape) - 1) * em.mech_params.a
    assert scale > 0 and np.abs(em.lat.u.to_numpy()).max() > 1e-7
    assert np.abs(F).max() < 1e-12 * scale
    assert np.abs(T).max() < 1e-12 * scale * size


@pytest.mark.parametrize("n_cubes, mc", [(9, 2), (12, 3), (13, 4), (7, 1)])
def test_restriction_weights_are_conservative(n_cubes, mc):
    """Each excitation cube is shared out completely (columns sum to 1/m: sum Ta_bar (m a) = sum Ta a),
    each interior mechanics cube covers exactly m excitation cubes, and the restriction is exact for a
    linear tension: an interior mechanics cube gets the value at its own centre (the mean of a linear
    function over an interval), the placement (offset) included."""
    m = _em()
    nc, off, W = m.restriction_weights(n_cubes, mc)
    assert np.allclose(W.sum(axis=0), 1.0 / mc)
    if nc > 2:
        assert np.allclose(W[1:-1].sum(axis=1), 1.0)
        centres = np.arange(n_cubes) + 0.5              # a linear Ta: its value at each cube's centre
        coarse = W @ centres
        assert np.allclose(coarse[1:-1], off + mc * (np.arange(1, nc - 1) + 0.5), atol=1e-12)


def test_coarse_restriction_conserves_total_tension(ti_f64):
    """mech_coarsen = 2 on a lattice whose cube counts are not multiples of 2: the restricted tension
    integrates to the same total as the excitation cubes' (8-corner means) to round-off."""
    m = _em()
    shape = (10, 9, 6)
    em = m.ElectroMechanics(shape, 3e-4, 1e-4, effects=m.Effects.parse("mechanics", prescribed_tension=True),
                            mech_coarsen=2, precision="f64")
    ta = np.random.default_rng(4).random(shape)
    em.set_tension(ta)
    coarse = em.ta_cube.to_numpy()
    fine = sum(ta[sx:sx + shape[0] - 1, sy:sy + shape[1] - 1, sz:sz + shape[2] - 1]
               for sx in (0, 1) for sy in (0, 1) for sz in (0, 1)) / 8.0
    assert coarse.shape == em.mech_cubes == (4, 4, 2)
    assert coarse.sum() * 2 ** 3 == pytest.approx(fine.sum(), rel=1e-13)
    x, y, z = em.mech_coords()
    assert x[1] - x[0] == pytest.approx(2 * 3e-4)
    # the mechanics lattice is centred on the excitation lattice
    assert 0.5 * (x[0] + x[-1]) == pytest.approx(0.5 * (shape[0] - 1) * 3e-4)


def test_coarse_mechanics_smooth_tension_matches_fine(ti_f64):
    """A smooth tension Ta = T0 (1 + cos(k x)) / 2 along the fibers (x), relaxed on the seed's lattice
    (m = 1) and on the lattice of spacing h = 2a (m = 2). E_f at the coarse cube centres (which are
    fine nodes) agrees with the fine lattice within the leading second-order term of a cube average,
    (k h)^2 / 8 of the strain's amplitude, and the difference is second order: doubling k multiplies
    it by 3 to 5."""
    m = _em()
    shape, dx = (33, 9, 5), 3e-4
    L = (shape[0] - 1) * dx
    x = np.arange(shape[0]) * dx
    ems = [m.ElectroMechanics(shape, dx, 1e-4, effects=m.Effects.parse("mechanics", prescribed_tension=True),
                              mech_coarsen=mc, precision="f64") for mc in (1, 2)]
    diffs = []
    for k in (2 * np.pi / L, 4 * np.pi / L):
        ta = np.broadcast_to((1e-3 * 0.5 * (1 + np.cos(k * x)))[:, None, None], shape).copy()
        out = []
        for em in ems:
            em.set_tension(ta)
            assert em.start_mechanics(tol=1e-8)["converged"]
            out.append((em.fiber_strain_nodes(), em.fiber_strain_cubes()))
        fine_n, coarse_c = out[0][0], out[1][1]
        ref = fine_n[1::2, 1::2, 1::2]
        assert ref.shape == coarse_c.shape
        amp = 0.5 * (fine_n.max() - fine_n.min())
        assert amp > 0.3e-3                     # the tension's variation shows in the strain
        d = np.abs(coarse_c - ref).max()
        assert d < (k * 2 * dx) ** 2 / 8 * amp
        diffs.append(d)
    assert 3.0 < diffs[1] / diffs[0] < 5.0


def test_tension_interpolation_removes_the_step_kicks(ti_f64):
    """A tension that rises smoothly in time, Ta = T0 (1 - cos(pi t / tau)) / 2 (1 + x / L) / 2 with
    tau = 10 ms (a faster upstroke than the Karma tension's, time scale 1 / chi = 50 ms), given only at
    the ends of 0.2 ms tension steps. Interpolated linearly in time between them, the strain differs
    from a run with 8x finer tension steps (same mechanics substep) by the interpolation error,
    dt^2 / 8 |Ta''| ~ 3e-4 of the tension: below 1e-3 of the strain. Held over each step and then
    jumping, it lags by half a step and is kicked at every step: at least 10x worse."""
    m = _em()
    shape, dx, tau = (12, 6, 5), 3e-4, 10e-3
    x = (np.arange(shape[0]) * dx)[:, None, None] * np.ones(shape)
    L = (shape[0] - 1) * dx

    def ta_at(t):
        return 1e-3 * 0.5 * (1 - np.cos(np.pi * min(t, tau) / tau)) * 0.5 * (1 + x / L)

    em = m.ElectroMechanics(shape, dx, 0.2e-3, effects=m.Effects.parse("mechanics", prescribed_tension=True),
                            fibers=Fibers.uniform(0.0), precision="f64")

    def run(dt, interp, t_end=8e-3):
        em.reset()
        em.set_time_step(dt, dt_mech=6.25e-6)       # one compiled kernel serves every run
        assert em.dt_mech == pytest.approx(6.25e-6)
        em.interpolate_tension = interp
        em.set_tension(ta_at(0.0))
        em.start_mechanics("rest")
        out = {}
        every = int(round(0.2e-3 / dt))
        for s in range(int(round(t_end / dt))):
            em.set_tension(ta_at(s * dt), ta_at((s + 1) * dt))
            em.step()
            if (s + 1) % every == 0:
                out[s // every] = em.fiber_strain_cubes()
        return np.array([out[k] for k in sorted(out)])

    ref = run(0.2e-3 / 8, True)
    scale = np.abs(ref).max()
    assert scale > 1e-4
    err_interp = np.abs(run(0.2e-3, True) - ref).max() / scale
    err_held = np.abs(run(0.2e-3, False) - ref).max() / scale
    assert err_interp < 1e-3
    assert err_held > 10 * err_interp


def test_bad_input_is_refused(ti_f32):
    m = _em()
    with pytest.raises(ConfigError, match="mech_coarsen must be an integer in"):
        m.ElectroMechanics((8, 8, 8), 3e-4, 1e-4, mech_coarsen=0)
    with pytest.raises(ConfigError, match="fibers must be uniform or rotating"):
        m.ElectroMechanics((8, 8, 8), 3e-4, 1e-4, fibers=Fibers.iso())
    with pytest.raises(ConfigError, match="dt must be <="):
        m.ElectroMechanics((8, 8, 8), 3e-4, 1e-2)


def test_gpu_backend_matches_cpu_when_present():
    """The same source on a GPU backend (CUDA or Vulkan), when this machine has one: the fused step
    agrees with the CPU's to f32 round-off. Skipped where there is none (CI runs on the CPU)."""
    import taichi as ti

    m = _em()
    shape, dx, dt = (10, 9, 6), 3e-4, 1e-4
    # probe CUDA and Vulkan by name (ti.gpu would also probe OpenGL, which crashes on some headless
    # machines)
    gpus = [a for a in ("cuda", "vulkan") if ti.lang.misc.is_arch_supported(getattr(ti, a))]
    if not gpus:
        pytest.skip("no GPU backend (CUDA, Vulkan) on this machine")
    out = {}
    for arch in (gpus[0], "cpu"):
        _init_taichi("f32", arch=arch, log_level="error")     # the fixtures' initialisation on each arch
        em = m.ElectroMechanics(shape, dx, dt, fibers=Fibers.rotating())
        U0, v0, Ta0 = _initial_state(shape, np.random.default_rng(6))
        em.ex.set_state(U0, v0, Ta0)
        em.start_mechanics("rest")
        em.step(3)
        out[arch] = em.lat.u.to_numpy()
        ti.reset()
    assert np.abs(out[gpus[0]] - out["cpu"]).max() <= 1e-4 * np.abs(out["cpu"]).max()


def test_quasistatic_mode_follows_the_tension_without_substeps(ti_f64):
    """mechanics_mode = quasistatic: no mechanics substeps; the strain at any time is the equilibrium
    under the tension then (a prescribed uniform Ta changed between steps: -Ta E / E_v each time)."""
    m = _em()
    shape = (7, 6, 5)
    em = m.ElectroMechanics(shape, 3e-4, 1e-4, effects=m.Effects.parse("mechanics", prescribed_tension=True),
                            fibers=Fibers.uniform(0.0), precision="f64", mechanics_mode="quasistatic")
    P = em.mech_params
    em.set_tension(np.full(shape, 1e-3))
    em.start_mechanics(tol=1e-9)
    for ta in (2e-3, 0.5e-3):
        em.set_tension(np.full(shape, ta))
        em.step()
        assert em.fiber_strain_cubes().mean() == pytest.approx(-ta * P.E / P.E_v, rel=0.01)
    assert em.mech_substeps_done == 0 and em.qs_solves == 2
    with pytest.raises(ConfigError, match="mechanics_mode must be one of"):
        m.ElectroMechanics(shape, 3e-4, 1e-4, mechanics_mode="static")


@pytest.mark.parametrize("precision,mc", [("f64", 1), ("f32", 2)])
def test_fast_node_pass_equals_split(ti_f64, precision, mc):
    """node_pass "fast" (the Lattice's split pass with its interior fast path, the drift fused into
    the kick, the tension restricted from nodes) gives the "split" pass's tension,
    displacement and velocity to round-off, on the single and on a coarse mechanics lattice whose cube
    counts are not multiples of m (rotating fibers, a wave front driving the tension). Round-off: sums
    of about 26 force terms and of the restriction's weights taken in another order, a few ulp each,
    carried over 8 substeps; measured below 50 ulp of the largest value, asserted at 1000."""
    m = _em()
    shape = (10, 9, 8)
    out = {}
    for mode in ("split", "fast"):
        em = m.ElectroMechanics(shape, 3e-4, 1e-4, precision=precision, fibers=Fibers.rotating(),
                                node_pass=mode, mech_coarsen=mc)
        U0, v0, Ta0 = _initial_state(shape, np.random.default_rng(3))
        em.ex.set_state(U0, v0, Ta0)
        em.start_mechanics("rest")
        em.step(3)
        assert em.n_sub > 1
        out[mode] = [em.ta_cube.to_numpy().astype(np.float64), em.lat.u.to_numpy().astype(np.float64),
                     em.lat.v.to_numpy().astype(np.float64)]
        assert em.lat.t == em.t
    eps = float(np.finfo(np.float32 if precision == "f32" else np.float64).eps)
    assert np.abs(out["split"][1]).max() > 1e-9
    for name, a, b in zip(("Ta_bar", "u", "v"), out["fast"], out["split"]):
        err = np.abs(a - b).max() / np.abs(b).max()
        assert err <= 1000 * eps, (name, err)


def test_fast_restriction_equals_cube_restriction(ti_f64):
    """The fast pass's restriction over excitation nodes equals the overlap-weighted mean of the
    excitation cubes (the reference) to round-off, at m = 1, 2 and 3 with cube counts that are not
    multiples of m."""
    m = _em()
    import taichi as ti

    shape = (12, 10, 9)
    rng = np.random.default_rng(4)
    for mc in (1, 2, 3):
        em = m.ElectroMechanics(shape, 3e-4, 1e-4, precision="f64", mech_coarsen=mc,
                                effects=m.Effects.parse("mechanics", prescribed_tension=True))
        ta = ti.field(ti.f64, shape=shape)
        ta.from_numpy(rng.uniform(0, 0.2, shape))
        outs = []
        for func in (em._restrict_cube, em._restrict_nodes):
            dst = ti.field(ti.f64, shape=em.mech_cubes)

            @ti.kernel
            def run(ta: ti.template(), dst: ti.template()):
                for Q in ti.grouped(dst):
                    dst[Q] = func(ta, Q)

            run(ta, dst)
            outs.append(dst.to_numpy())
        assert np.abs(outs[1] - outs[0]).max() <= 1e-14 * np.abs(outs[0]).max()
