"""Physics tests of the Karma excitation subsystem (emtaichi.excitation.karma, emtaichi.excitation.stimulus).

Tolerances are justified next to each assertion. Grids are small; the long checks are marked slow.
"""

import math

import numpy as np
from emtaichi.run.context import OFFLINE_CACHE_BYTES  # past Taichi's default 100 MB, its LRU evicts the suite's kernels
import pytest

from emtaichi.core import units
from emtaichi.core.config import ConfigError
from emtaichi.excitation.karma import (Excitation, KarmaParams, NumpyKarma, diffusion_coefficients,
                                 diffusion_numpy, gershgorin_bound, point_model_rhs)
from emtaichi.core.fibers import Fibers
from emtaichi.excitation.stimulus import Stimulus, StimulusSchedule, focal_pacing, s1s2, top_centre

DX = 0.3 * units.MM
P = KarmaParams()


# ------------------------------------------------------------------------------------------------
# diffusion operator
# ------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("shape,fibers", [((40,), Fibers.uniform(0.0)),
                                          ((24, 20), Fibers.uniform(math.radians(30))),
                                          ((12, 10, 8), Fibers.rotating())])
def test_pure_diffusion_conserves_integral(ti_f64, shape, fibers):
    """No-flux boundaries: sum(U) dx^d is invariant. Each face flux enters one cell and leaves the other,
    so only round-off changes it: 300 steps of ~1e-16 relative error each stay below 1e-12."""
    ex = Excitation(shape, DX, fibers=fibers, precision="f64", kinetics=False, tension=False)
    rng = np.random.default_rng(0)
    U0 = rng.random(shape)
    ex.set_state(U=U0)
    m0 = ex.total()
    ex.step(0.95 * ex.dt_max, 300)
    U = ex.U.to_numpy()
    assert abs(ex.total() - m0) <= 1e-12 * abs(m0)
    # and it did diffuse (the check is not vacuous): the spread about the conserved mean fell by
    # more than 5x from the initial one, and the mean itself is the initial mean
    assert U.std() < 0.2 * U0.std()
    assert U.mean() == pytest.approx(U0.mean(), rel=1e-12)


def test_pure_diffusion_conserves_integral_f32(ti_f32):
    """Same in f32: the relative drift after 300 steps is a random walk of ~6e-8 per step, so < 2e-5."""
    shape = (24, 20, 6)
    ex = Excitation(shape, DX, fibers=Fibers.rotating(), precision="f32", kinetics=False,
                    tension=False)
    ex.set_state(U=np.random.default_rng(1).random(shape))
    m0 = ex.total()
    ex.step(0.95 * ex.dt_max, 300)
    assert abs(ex.total() - m0) <= 2e-5 * abs(m0)


@pytest.mark.parametrize("shape,fibers", [((13, 11), Fibers.uniform(math.radians(30))),
                                          ((9, 8, 7), Fibers.rotating()),
                                          ((9, 8, 7), Fibers.iso())])
def test_kernel_stencil_matches_numpy_flux_form(ti_f64, shape, fibers):
    """The kernels' split stencil (collapsed interior + face-flux boundary ring) equals the numpy
    face-flux reference to round-off, and so does one full step of the reaction-diffusion system."""
    ex = Excitation(shape, DX, fibers=fibers, precision="f64")
    rng = np.random.default_rng(2)
    U0, v0, T0 = rng.random(shape) * 4, rng.random(shape), rng.random(shape) * 0.1
    ex.set_state(U0, v0, T0)
    coef = diffusion_coefficients(P, fibers, shape[2] if len(shape) == 3 else 1)
    ref = diffusion_numpy(U0, coef, DX, P.D_perp)
    assert np.allclose(ex.diffusion(), ref, rtol=0, atol=1e-12 * np.abs(ref).max())
    ex.set_state(U0, v0, T0)
    nk = NumpyKarma(shape, DX, fibers=fibers, dtype=np.float64)
    nk.U, nk.v, nk.Ta = U0.copy(), v0.copy(), T0.copy()
    ex.step(1e-4)
    nk.step(1e-4)
    st = ex.state()
    # the kernel's h(U) comes from its table (error < 2e-6 of max h, times dt/tau_U = 0.04)
    assert np.abs(st["U"] - nk.U).max() < 1e-6
    assert np.abs(st["v"] - nk.v).max() < 1e-14
    assert np.abs(st["Ta"] - nk.Ta).max() < 1e-14


def _matrix(coef, shape):
    N = int(np.prod(shape))
    A = np.empty((N, N))
    for col in range(N):
        e = np.zeros(N)
        e[col] = 1.0
        A[:, col] = diffusion_numpy(e.reshape(shape), coef, DX, P.D_perp).ravel()
    return A


@pytest.mark.parametrize("angle_deg", [0.0, 30.0, 45.0, 100.0])
def test_operator_symmetric_negative_semidefinite(angle_deg):
    """The mirror-ghost face averaging makes the discrete operator symmetric with a non-positive
    spectrum (so forward Euler's bound is 2/rho), and Gershgorin bounds its spectral radius."""
    coef = diffusion_coefficients(P, Fibers.uniform(math.radians(angle_deg)), 1)
    A = _matrix(coef, (9, 8))
    scale = np.abs(A).max()
    assert np.abs(A - A.T).max() <= 1e-14 * scale
    w = np.linalg.eigvalsh(A)
    assert w.max() <= 1e-12 * scale            # zero mode (constants) up to round-off
    assert -w.min() <= gershgorin_bound(coef, DX, 2) * (1 + 1e-12)
    # constants are in the null space: no-flux
    assert np.abs(A.sum(axis=1)).max() <= 1e-12 * scale


def _cos_mode(shape, m):
    """Product of cos(pi m_d (i + 1/2) / n_d): an exact eigenvector of the no-flux 3-point operator
    on each axis (cell-centred control volumes, boundary faces at -a/2 and (n - 1/2) a)."""
    grids = np.meshgrid(*[np.cos(np.pi * md * (np.arange(n) + 0.5) / n) for n, md in zip(shape, m)],
                        indexing="ij")
    out = np.ones(shape)
    for g in grids:
        out = out * g
    return out


@pytest.mark.parametrize("shape,m", [((48,), (1,)), ((32, 24), (1, 2)), ((16, 12, 10), (1, 1, 1))])
def test_fourier_mode_decay_anisotropic(ti_f64, shape, m):
    """Fibers along x (D = diag(D_par, D_perp, D_perp)): a product of cos modes is an exact discrete
    eigenvector under no-flux. Its amplitude decays as (1 + dt lambda_h)^n exactly (round-off), with
    lambda_h = -sum_d 4 D_dd sin^2(k_d a / 2) / a^2, and the measured rate matches the analytic rate
    sum_d D_dd k_d^2 to O((k a)^2 / 12 + dt |lambda| / 2) (< 1 % here)."""
    ex = Excitation(shape, DX, fibers=Fibers.uniform(0.0), precision="f64", kinetics=False,
                    tension=False)
    U0 = _cos_mode(shape, m)
    ex.set_state(U=U0)
    Dd = [P.D_par, P.D_perp, P.D_perp][: len(shape)]
    k = [math.pi * md / (n * DX) for n, md in zip(shape, m)]
    lam_h = -sum(4 * D * math.sin(kk * DX / 2) ** 2 / DX ** 2 for D, kk in zip(Dd, k))
    lam = -sum(D * kk ** 2 for D, kk in zip(Dd, k))
    dt = min(0.01 / abs(lam), 0.9 * ex.dt_max)      # dt |lambda| <= 0.01: time error <= 0.5 %
    n = 200
    ex.step(dt, n)
    U = ex.U.to_numpy()
    amp = float((U * U0).sum() / (U0 * U0).sum())
    assert np.abs(U - amp * U0).max() < 1e-12                 # still the same mode
    assert abs(amp / (1 + dt * lam_h) ** n - 1) < 1e-11
    rate = -math.log(amp) / (n * dt)
    assert abs(rate / -lam - 1) < 0.01


@pytest.mark.parametrize("shape,fibers", [((40, 40), Fibers.uniform(math.radians(30))),
                                          ((36, 36, 6), Fibers.rotating())])
def test_fourier_mode_decay_rotated_tensor(ti_f64, shape, fibers):
    """Rotated tensor (off-diagonal D12): no cos mode is an eigenfunction under no-flux, but the
    explicit stencil reaches one node per step, so after n steps every node at least n + 1 nodes away
    from the x and y boundaries has evolved exactly as on the infinite lattice. A plane wave
    cos(k . x) with k = |k| (1, 1)/sqrt 2 then decays there by (1 + dt lambda_h)^n per layer,
    lambda_h = -[4 D11 s_x^2 + 4 D22 s_y^2 + 2 D12 sin(k_x a) sin(k_y a)] / a^2 (s = sin(k a / 2)), to
    round-off; the rate matches the analytic k . D k to O((k a)^2) (< 1.5 %), and differs from the
    diagonal-only rate by far more (k a = 0.31: (k a)^2 / 12 = 0.8 %), so the off-diagonal terms are what is being tested."""
    nz = shape[2] if len(shape) == 3 else 1
    ex = Excitation(shape, DX, fibers=fibers, precision="f64", kinetics=False, tension=False)
    kk = 2 * math.pi / (20 * DX)                         # wavelength 20 cells, k a = 0.31
    kx = ky = kk / math.sqrt(2)
    x = np.arange(shape[0]) * DX
    y = np.arange(shape[1]) * DX
    X, Y = np.meshgrid(x, y, indexing="ij")
    plane = np.cos(kx * X + ky * Y + 0.3)
    U0 = plane if nz == 1 else np.repeat(plane[:, :, None], nz, axis=2)
    ex.set_state(U=U0)
    coef = diffusion_coefficients(P, fibers, nz)
    lam_h = -(4 * coef[:, 0] * math.sin(kx * DX / 2) ** 2 + 4 * coef[:, 1] * math.sin(ky * DX / 2) ** 2
              + 2 * coef[:, 2] * math.sin(kx * DX) * math.sin(ky * DX)) / DX ** 2
    lam = -(coef[:, 0] * kx ** 2 + coef[:, 1] * ky ** 2 + 2 * coef[:, 2] * kx * ky)
    lam_diag = -(coef[:, 0] * kx ** 2 + coef[:, 1] * ky ** 2)
    # 2D: n steps. 3D rotating: the layers decay at different rates, so after the first step the z
    # fluxes couple them; one step (z differences of a z-independent field are exactly zero) is exact.
    n = 12 if nz == 1 else 1
    dt = 0.5 * ex.dt_max
    ex.step(dt, n)
    U = ex.U.to_numpy()
    if nz == 1:
        U = U[:, :, None]
        U0 = U0[:, :, None]
    core = (slice(n + 1, shape[0] - n - 1), slice(n + 1, shape[1] - n - 1))
    for kz in range(nz):
        expected = (1 + dt * lam_h[kz]) ** n * U0[core + (kz,)]
        assert np.abs(U[core + (kz,)] - expected).max() < 1e-12
        assert abs(lam_h[kz] / lam[kz] - 1) < 0.015
        if abs(coef[kz, 2]) > 0.1 * P.D_par:
            assert abs(lam[kz] / lam_diag[kz] - 1) > 0.2


# ------------------------------------------------------------------------------------------------
# stability bound
# ------------------------------------------------------------------------------------------------
def test_dt_above_bound_refused_with_bound_in_message(ti_f32):
    ex = Excitation((20, 20), DX, fibers=Fibers.uniform(0.0))
    with pytest.raises(ConfigError, match=r"dt must be <= .* s .*stability"):
        ex.step(1.01 * ex.dt_max)
    with pytest.raises(ConfigError, match="dt must be a number > 0"):
        ex.check_dt(float("nan"))
    # the seed's settings pass: 1D at 0.3 mm with dt = 0.2 ms
    Excitation((30,), DX).check_dt(0.2 * units.MS)


def test_bound_is_meaningful_for_pure_diffusion(ti_f64):
    """Just below the bound, pure diffusion stays bounded (max principle of a stable scheme). The bound
    is safe and the true limit is 2/rho(A) (rho from the numpy reference operator): at 0.995 of it
    2000 steps stay bounded, at 1.005 of it the fastest mode grows from 1e-6 past 1e-2."""
    shape = (16, 16)
    fib = Fibers.uniform(math.radians(30))
    ex = Excitation(shape, DX, fibers=fib, precision="f64", kinetics=False, tension=False)
    U0 = np.random.default_rng(3).random(shape)
    ex.set_state(U=U0)
    ex.step(0.999 * ex.dt_max, 2000)
    assert np.all(np.isfinite(ex.U.to_numpy()))
    assert np.abs(ex.U.to_numpy()).max() <= np.abs(U0).max() * (1 + 1e-9)
    rho = -np.linalg.eigvalsh(_matrix(diffusion_coefficients(P, fib, 1), shape)).min()
    assert 2 / rho >= ex.dt_max
    ex.check_dt = lambda dt: None  # step past the bound on purpose
    rng = np.random.default_rng(4)
    for factor, grows in ((0.995, False), (1.005, True)):
        ex.set_state(U=1e-6 * rng.standard_normal(shape))
        ex.step(factor * 2 / rho, 2000)   # |1 - dt rho|^2000 = 1.01^2000 = 4e8 past the limit
        assert (np.abs(ex.U.to_numpy()).max() > 1e-2) == grows, factor


def test_dt_just_below_bound_runs_spiral_finite(ti_f32):
    """The full model at 0.99 of the bound through an S1-S2 spiral for ~3 rotations: all fields finite
    and in the physical ranges."""
    n = 60
    dx = 0.3 * units.MM
    ex = Excitation((n, n), dx, fibers=Fibers.uniform(0.0))
    dt = 0.99 * ex.dt_max
    sched = s1s2((n, n), dx, t_s2=0.2)
    while ex.t < 0.5:
        sched.apply(ex, ex.t, dt)
        ex.step(dt)
    st = ex.state()
    for k in ("U", "v", "Ta"):
        assert np.all(np.isfinite(st[k]))
    assert st["U"].min() > -0.05 and st["U"].max() < 4.5
    assert st["v"].min() >= 0 and st["v"].max() < P.v_max


# ------------------------------------------------------------------------------------------------
# point model
# ------------------------------------------------------------------------------------------------
def _point(ti_, U0, t_end, dt=0.1 * units.MS, precision="f64"):
    ex = Excitation((3,), DX, precision=precision)
    ex.set_state(U=np.full(3, U0))
    n = int(round(t_end / dt))
    out = np.zeros((n + 1, 3))
    out[0] = (U0, 0.0, 0.0)
    for s in range(n):
        ex.step(dt)
        out[s + 1] = (ex.U[1], ex.v[1], ex.Ta[1])
    return np.arange(n + 1) * dt, out


def test_rest_state_is_stable(ti_f64):
    """A subthreshold kick (U = 0.4; the threshold of f(U, 0) = 0 is near 0.65) decays back to rest."""
    t, s = _point(ti_f64, 0.4, 0.2)
    assert s[:, 0].max() <= 0.4 + 1e-12
    assert abs(s[-1, 0]) < 1e-6 and abs(s[-1, 1]) < 1e-12 and abs(s[-1, 2]) < 1e-3


def test_suprathreshold_fires_one_action_potential(ti_f64):
    """U = 1.5 fires exactly one AP (one upward crossing of U_v in 1.5 s), U and v stay in range, and
    the APD agrees with an accurate ODE solution (scipy, rtol 1e-9) to within the forward-Euler
    error O(dt) (a few dt) and the Ta peak follows the voltage peak by about the AP length."""
    from scipy.integrate import solve_ivp

    dt = 0.1 * units.MS
    t, s = _point(ti_f64, 1.5, 1.5, dt)
    U, v, Ta = s[:, 0], s[:, 1], s[:, 2]
    ups = np.sum((U[:-1] < P.U_v) & (U[1:] >= P.U_v))
    downs = np.sum((U[:-1] >= P.U_v) & (U[1:] < P.U_v))
    assert downs == 1 and ups == 0           # started above U_v: one AP, no re-excitation
    assert U.min() > -1e-6 and U.max() < 4.0 and 3.5 < U.max()
    assert v.min() >= 0 and v.max() < P.v_max and v.max() > 0.9
    assert 0 <= Ta.min() and Ta.max() < 0.15

    def rhs(_, y):
        du, dv, dT = point_model_rhs(np.array(y[0]), np.array(y[1]), np.array(y[2]), P)
        return [float(du), float(dv), float(dT)]

    def crossing(_, y):
        return y[0] - P.U_v
    crossing.direction = -1
    sol = solve_ivp(rhs, (0, 1.5), [1.5, 0.0, 0.0], method="LSODA", rtol=1e-9, atol=1e-12,
                    events=crossing, dense_output=True)
    apd_ref = sol.t_events[0][0]
    apd = np.argmax(U < P.U_v) * dt
    assert abs(apd - apd_ref) < 10 * dt
    assert t[np.argmax(Ta)] > 0.5 * apd_ref


# ------------------------------------------------------------------------------------------------
# conduction velocity
# ------------------------------------------------------------------------------------------------
def _cv(dx, dt, fibers, L, precision="f64", h_table=True):
    from emtaichi.experiments.cable import run_cable

    cells = int(round(L / dx))
    speed = 0.3 if fibers.angle == 0 else 0.13
    t_end = 0.8 * L / speed + 0.01
    return run_cable(cells, dx, dt, t_end, fibers=fibers, precision=precision, h_table=h_table)


def test_cv_converges_second_order_in_dx_with_dt_proportional_dx2(ti_f64):
    """With dt = c dx^2 (fixed diffusion number) the error of forward Euler and of the 3-point stencil
    are both O(dx^2): successive differences of the CV at dx = 0.4, 0.2, 0.1 mm shrink by ~4
    (observed order between 1.6 and 2.6)."""
    cvs = []
    for dx in (0.4e-3, 0.2e-3, 0.1e-3):
        dt = 0.1e-3 * (dx / 0.3e-3) ** 2
        cvs.append(_cv(dx, dt, Fibers.uniform(0.0), 0.012).cv)
    order = math.log2((cvs[1] - cvs[0]) / (cvs[2] - cvs[1]))
    assert 1.6 < order < 2.6, (cvs, order)
    assert 0.28 < cvs[-1] < 0.32


def test_cv_first_order_in_dt(ti_f64):
    """At fixed dx, halving dt halves the CV error (forward Euler): observed order 0.8 - 1.2."""
    cvs = [_cv(0.3e-3, dt, Fibers.uniform(0.0), 0.012).cv for dt in (2e-4, 1e-4, 5e-5)]
    order = math.log2((cvs[1] - cvs[0]) / (cvs[2] - cvs[1]))
    assert 0.8 < order < 1.2, (cvs, order)


def test_speed_ratio_along_across(ti_f64):
    """Planar speed along / across fibers -> sqrt(D_par / D_perp) = sqrt 5 once converged in dx
    (within 3 % at 0.1 mm with dt ~ dx^2; measured 1.4 %). At the seed's 0.3 mm the transverse front
    spans about one cell and the ratio is 15 - 16 % too high (reported in docs/excitation.md)."""
    dx, dt = 0.1e-3, 0.1e-3 / 9
    along = _cv(dx, dt, Fibers.uniform(0.0), 0.008).cv
    across = _cv(dx, dt, Fibers.uniform(math.pi / 2), 0.004).cv
    assert abs(along / across / math.sqrt(5) - 1) < 0.03
    # at coarser dx the ratio error is the discretisation's, O(dx^2) with dt ~ dx^2: from 0.2 to
    # 0.1 mm it falls by ~4 (observed order 1.5 - 2.5; a band around one measured value would not
    # say whether the 0.3 mm figure of the docs is a discretisation error)
    ratios = {}
    for h in (0.2e-3, 0.1e-3):
        if h == dx:
            ratios[h] = along / across
            continue
        k = 0.1e-3 / 9 * (h / dx) ** 2
        ratios[h] = (_cv(h, k, Fibers.uniform(0.0), 0.008).cv
                     / _cv(h, k, Fibers.uniform(math.pi / 2), 0.004).cv)
    e2, e1 = (ratios[h] / math.sqrt(5) - 1 for h in (0.2e-3, 0.1e-3))
    order = math.log2(e2 / e1)
    assert 1.5 < order < 2.5, (e2, e1, order)


def test_f32_matches_f64_activation_times():
    """Same 1D run in f32 and f64 (seed settings: dx 0.3 mm, dt 0.2 ms, 3 cm): activation times agree
    within dt/100 = 2 us. f32 round-off (6e-8 relative per step) perturbs the front by far less than
    the activation map resolves (it interpolates within one step); measured difference ~1e-8 s."""
    import taichi as ti

    res = {}
    for prec in ("f64", "f32"):
        ti.init(arch=ti.cpu, default_fp=getattr(ti, prec), offline_cache=True,
                offline_cache_max_size_of_files=OFFLINE_CACHE_BYTES, log_level=ti.WARN)
        try:
            res[prec] = _cv(0.3e-3, 2e-4, Fibers.uniform(0.0), 0.03, precision=prec)
        finally:
            ti.reset()
    a, b = res["f64"], res["f32"]
    on = a.t_act > 0
    assert np.array_equal(on, b.t_act > 0) and on.sum() > 0.6 * on.size
    assert np.abs(a.t_act[on] - b.t_act[on]).max() < 2e-6
    assert abs(a.apd - b.apd) <= 2e-4 + 1e-12        # one step of the probe's threshold test
    assert abs(a.ta_peak - b.ta_peak) < 1e-5


def test_h_table_costs_nothing_measurable(ti_f64):
    """The h(U) table (8192 intervals, linear) against exp: CV and APD identical to 1e-5 relative."""
    a = _cv(0.3e-3, 2e-4, Fibers.uniform(0.0), 0.012, h_table=True)
    b = _cv(0.3e-3, 2e-4, Fibers.uniform(0.0), 0.012, h_table=False)
    assert abs(a.cv / b.cv - 1) < 1e-5
    assert abs(a.apd - b.apd) <= 2e-4


# ------------------------------------------------------------------------------------------------
# stimuli
# ------------------------------------------------------------------------------------------------
def test_stimulus_boxes_and_timing():
    s = Stimulus(0.01, (None, 0.0), (1.0e-3, 0.6e-3), duration=2e-3, period=0.1, count=3)
    lo, hi = s.index_box((10, 10), 0.3e-3)
    assert lo == (0, 0) and hi == (4, 2)          # x < 1 mm -> nodes 0..3 ; y < 0.6 mm -> 0, 1
    on = [t for t in np.arange(0, 0.35, 1e-3) if s.is_on(t, 1e-3)]
    assert np.allclose(on, [0.01, 0.011, 0.11, 0.111, 0.21, 0.211])
    sched = s1s2((150, 150), 0.3e-3)
    (lo1, hi1), (lo2, hi2) = (st.index_box((150, 150), 0.3e-3) for st in sched)
    assert hi2[0] == 75 and hi2[1] == 150           # S2: exactly the half x < L/2
    assert hi1[1] == 3 and hi1[0] == 150            # S1: the y = 0 edge
    with pytest.raises(ConfigError):
        Stimulus(0.0, (None,), (1e-3,), duration=0.0)
    with pytest.raises(ConfigError):
        s1s2((10, 10), 0.3e-3, t_s1=0.4, t_s2=0.35)


def test_focal_pacing_top_centre_3d(ti_f32):
    shape = (21, 21, 6)
    ex = Excitation(shape, DX)
    st = focal_pacing(top_centre(shape, DX), period=0.3, count=2, radius=0.3e-3)
    sched = StimulusSchedule([st])
    assert sched.apply(ex, 0.0, 1e-4) == 1
    U = ex.U.to_numpy()
    hit = np.argwhere(U > 0)
    assert set(map(tuple, hit)) == {(i, j, k) for i in (9, 10, 11) for j in (9, 10, 11) for k in (4, 5)}
    assert sched.apply(ex, 0.1, 1e-4) == 0 and sched.apply(ex, 0.3, 1e-4) == 1


# ------------------------------------------------------------------------------------------------
# spiral
# ------------------------------------------------------------------------------------------------
def state_phase_charges(U, v):
    """Topological charges of the plaquettes of the state-space phase atan2(v - <v>, U - <U>)."""
    ph = np.arctan2(v - v.mean(), U - U.mean())

    def w(a):
        return (a + np.pi) % (2 * np.pi) - np.pi
    s = (w(ph[1:, :-1] - ph[:-1, :-1]) + w(ph[1:, 1:] - ph[1:, :-1]) + w(ph[:-1, 1:] - ph[1:, 1:])
         + w(ph[:-1, :-1] - ph[:-1, 1:]))
    return np.rint(s / (2 * np.pi)).astype(int)


def _spiral_tips(n, t_end, dt=0.2e-3, Re=0.8, every=0.05):
    dx = 4.5e-2 / n
    ex = Excitation((n, n), dx, params=KarmaParams(Re=Re), fibers=Fibers.uniform(0.0))
    sched = s1s2((n, n), dx)
    rec = []
    next_t = 0.75          # the S1 remnants have left by ~0.7 s
    while ex.t < t_end - 1e-9:
        sched.apply(ex, ex.t, dt)
        ex.step(dt)
        if ex.t >= next_t - 1e-9:
            st = ex.state()
            q = state_phase_charges(st["U"], st["v"])
            rec.append((ex.t, np.argwhere(q != 0) * dx + dx / 2, q[q != 0]))
            next_t += every
    return rec


def _check_single_tip(rec, L=4.5e-2):
    for t, pos, q in rec:
        assert len(q) == 1, (t, pos, q)
        assert np.all(pos > 0.15 * L) and np.all(pos < 0.85 * L), (t, pos)


def test_spiral_re08_single_tip(ti_f32):
    """Re = 0.8, S1-S2 in the seed's 4.5 cm square (fibers along x, 0.3 mm, dt 0.2 ms): from 0.75 s to
    1.5 s (about 11 rotations of the ~69 ms period) exactly one phase singularity, never near the edge
    (the tip sits near (2.4, 1.56) cm; before 0.7 s remnants of the S1 wave add transient pairs)."""
    _check_single_tip(_spiral_tips(150, 1.5))


@pytest.mark.slow
def test_spiral_re08_single_tip_long(ti_f32):
    """The same over 6 s (~80 rotations)."""
    _check_single_tip(_spiral_tips(150, 6.0, every=0.1))


# ------------------------------------------------------------------------------------------------
# the API a fused stepper uses
# ------------------------------------------------------------------------------------------------
def test_external_fused_kernel_reproduces_step(ti_f64):
    """A kernel written outside the class, calling the per-node ti.funcs and taking U/Ta as templates
    (what the fused excitation + mechanics pass will do), reproduces Excitation.step to round-off (the
    compiler may contract multiply-adds differently in another kernel, so not bit for bit)."""
    import taichi as ti

    shape = (10, 9, 5)
    a = Excitation(shape, DX, fibers=Fibers.rotating(), precision="f64")
    b = Excitation(shape, DX, fibers=Fibers.rotating(), precision="f64")
    rng = np.random.default_rng(5)
    st = (rng.random(shape) * 4, rng.random(shape), rng.random(shape) * 0.1)
    a.set_state(*st)
    b.set_state(*st)
    ta_sum = ti.field(ti.f64, shape=())

    @ti.kernel
    def fused(exc: ti.template(), Us: ti.template(), Ud: ti.template(), Tas: ti.template(),
              Tad: ti.template(), dt: ti.f64):
        for i, j in ti.ndrange(shape[0], shape[1]):
            for k in range(shape[2]):
                lap = exc.diffusion_boundary(Us, i, j, k)
                if 0 < i < shape[0] - 1 and 0 < j < shape[1] - 1:
                    lap = exc.diffusion_interior(Us, i, j, k)
                exc.update_node(Us, Ud, Tas, Tad, ti.Vector([i, j, k]), lap, dt, 0.0)

    @ti.kernel
    def read_ta(Ta: ti.template()):
        for I in ti.grouped(Ta):
            ta_sum[None] += Ta[I]

    for _ in range(3):
        fused(b, *b.buffers(), 1e-4)
        b.swap()
    a.step(1e-4, 3)
    for k in ("U", "v", "Ta"):
        assert np.allclose(a.state()[k], b.state()[k], rtol=1e-13, atol=1e-14)
    # Ta passed to another kernel as a template is the current buffer the step wrote: after the 3
    # steps it holds the forward-Euler tension of the independent numpy implementation (exact h(U);
    # the kernels' h table differs by ~1e-7 in h, ~1e-14 in this sum)
    read_ta(b.Ta)
    ref = NumpyKarma(shape, DX, fibers=Fibers.rotating(), dtype=np.float64)
    ref.U, ref.v, ref.Ta = (x.astype(np.float64) for x in st)
    for _ in range(3):
        ref.step(1e-4)
    assert ta_sum[None] == pytest.approx(ref.Ta.sum(), rel=1e-10)
    T_ref, T_ = ref.Ta, st[2]
    assert not np.allclose(T_ref, T_)  # the tension did change in 3 steps
