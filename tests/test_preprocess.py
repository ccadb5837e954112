"""Preprocessing filters against analytic responses, and white noise against its definition.

References: a Gaussian of standard deviation sigma multiplies a sinusoid of wavenumber k by
exp(-k^2 sigma^2 / 2); a periodic brick-wall low-pass passes the harmonics below the cutoff unchanged
and removes the rest; a zero-phase Butterworth (forward-backward) of order n has |H|^2 at the cutoff,
i.e. a -6 dB gain of 1/2 there; the block mean of a linear field is its value at the block centre;
the power estimate of Gaussian noise has relative standard deviation sqrt(2 / N). Random phases: four
independent uniform phases on a plaquette wind with probability 1/3 (the wrapped differences around it
sum to +-2 pi with probability 1/6 each), the density of singularities of the Hilbert phase of pure
white noise.
"""
import math

import numpy as np
import pytest

from emtaichi.analysis.preprocess import (FWHM_PER_SIGMA, Preprocess, decimate_frames,
                                          degrade_resolution, downsample, signal_power,
                                          spatial_filter, temporal_filter, white_noise)
from emtaichi.core.config import ConfigError


def test_gaussian_attenuates_a_wave_as_its_fourier_transform():
    n, h = 256, 0.01
    xs = np.arange(n) * h
    lam, sigma = 0.32, 0.03       # 32 samples per wavelength, sigma = 3 samples
    k = 2 * np.pi / lam
    s = np.broadcast_to(np.cos(k * xs)[None, :, None], (2, n, 8)).copy()
    out = spatial_filter(s, (xs, np.arange(8) * h), sigma)
    inner = slice(40, n - 40)      # away from the edges (truncated kernel: 4 sigma = 12 samples)
    gain = np.exp(-0.5 * (k * sigma) ** 2)
    np.testing.assert_allclose(out[:, inner, :], gain * s[:, inner, :], atol=2e-4)


def test_masked_smoothing_is_a_normalised_convolution():
    rng = np.random.default_rng(0)
    s = np.full((3, 32, 32), 2.5)
    tissue = np.ones((32, 32), bool)
    tissue[:, :10] = False
    s[:, ~tissue] = rng.normal(0, 100, size=(3, int((~tissue).sum())))  # garbage outside
    out = spatial_filter(s, (np.arange(32.0), np.arange(32.0)), 2.0, tissue)
    # a constant stays exactly constant on the tissue; outside is left as it was
    np.testing.assert_allclose(out[:, tissue], 2.5, rtol=1e-12)
    assert np.array_equal(out[:, ~tissue], s[:, ~tissue])


def test_periodic_lowpass_keeps_low_harmonics_exactly():
    T = 64
    t = np.arange(T) / T
    low = 1.0 + np.cos(2 * np.pi * t + 0.3) + 0.5 * np.sin(4 * np.pi * t)
    high = 0.7 * np.cos(2 * np.pi * 5 * t) + 0.2 * np.cos(2 * np.pi * 17 * t)
    s = (low + high)[:, None, None] * np.ones((1, 4, 3))
    out = temporal_filter(s, t, 2.5, mode="periodic")
    np.testing.assert_allclose(out, low[:, None, None] * np.ones((1, 4, 3)), atol=1e-12)


def test_butterworth_zero_phase_half_gain_at_cutoff():
    dt, n, fc = 1e-3, 8000, 20.0
    t = np.arange(n) * dt
    for f, expect in ((fc, 0.5), (2.0, 1.0)):
        s = np.cos(2 * np.pi * f * t)[:, None, None]
        out = temporal_filter(s, t, fc, mode="butter", order=4)[2000:6000, 0, 0]
        ref = s[2000:6000, 0, 0]
        gain = np.dot(out, ref) / np.dot(ref, ref)
        assert gain == pytest.approx(expect, abs=2e-3)
        # zero phase: no quadrature component
        quad = np.sin(2 * np.pi * f * t)[2000:6000]
        assert abs(np.dot(out, quad) / np.dot(quad, quad)) < 2e-3


def test_downsample_block_mean_of_a_linear_field():
    xs = np.linspace(0, 1, 30)
    ys = np.linspace(-1, 2, 31)          # 31: the last sample is dropped at factor 3
    X, Y = np.meshgrid(xs, ys, indexing="ij")
    s = np.stack([2 * X - 3 * Y + f for f in range(4)])
    tissue = np.ones((30, 31), bool)
    tissue[4, 5] = False
    out, (cx, cy), tis = downsample(s, (xs, ys), 3, tissue)
    assert out.shape == (4, 10, 10)
    CX, CY = np.meshgrid(cx, cy, indexing="ij")
    np.testing.assert_allclose(out, np.stack([2 * CX - 3 * CY + f for f in range(4)]), atol=1e-12)
    np.testing.assert_allclose(cx, xs[:30].reshape(10, 3).mean(axis=1))
    assert not tis[1, 1] and tis.sum() == 99    # the block holding (4, 5) is not tissue


def test_degrade_resolution_is_psf_then_voxels():
    """A cosine of wavelength 32 samples along x through a 4-sample resolution: its amplitude away from
    the edges is the Gaussian PSF's transfer exp(-k^2 sigma^2 / 2) (sigma = 4 h / FWHM_PER_SIGMA) times
    the 4-sample block mean's |sin(2 k h) / (4 sin(k h / 2))|, and the voxel centres are the blocks'
    mean coordinates (analytic; 1e-3 allows the sampled Gaussian against the continuous one)."""
    h, n, lam = 0.1, 160, 3.2
    xs = np.arange(n) * h
    k = 2 * np.pi / lam
    s = np.broadcast_to(np.cos(k * xs)[None, :, None], (2, n, 8)).copy()
    out, c, _ = degrade_resolution(s, (xs, xs[:8]), 4)
    sigma = 4 * h / FWHM_PER_SIGMA
    amp = math.exp(-0.5 * (k * sigma) ** 2) * abs(math.sin(2 * k * h) / (4 * math.sin(0.5 * k * h)))
    np.testing.assert_allclose(c[0], xs.reshape(-1, 4).mean(axis=1), atol=1e-12)
    inner = slice(4, -4)                 # blocks away from the filter's edges
    np.testing.assert_allclose(out[0, inner, 0], amp * np.cos(k * c[0][inner]), atol=1e-3)


def test_white_noise_has_the_requested_snr():
    rng = np.random.default_rng(2)
    T = 64
    t = np.arange(T) / T
    A = 0.03
    s = A * np.cos(2 * np.pi * t)[:, None, None] * np.ones((1, 48, 48)) + 0.1
    assert signal_power(s) == pytest.approx(A * A / 2, rel=1e-12)   # sinusoid: A^2 / 2
    for snr in (20.0, 0.0):
        noisy = white_noise(s, snr, rng)
        noise = noisy - s
        n = noise.size
        measured = 10 * np.log10(signal_power(s) / np.mean(noise ** 2))
        # 5 standard deviations of the power estimate, in dB
        assert measured == pytest.approx(snr, abs=5 * 10 / np.log(10) * np.sqrt(2 / n))
        assert abs(noise.mean()) < 5 * np.sqrt(np.mean(noise ** 2) / n)


def test_pure_noise_winds_on_a_third_of_the_plaquettes():
    from emtaichi.analysis.phase import hilbert_phase
    from emtaichi.analysis.singularities import plaquette_charges

    rng = np.random.default_rng(3)
    s = rng.normal(size=(64, 40, 40))
    ph, amp = hilbert_phase(s)
    q, _ = plaquette_charges(ph, amp, floor=0.0)
    n = q.size
    frac = np.count_nonzero(q) / n
    # plaquettes share corners, so allow 3x the binomial spread on top of 5 standard deviations
    assert frac == pytest.approx(1 / 3, abs=15 * np.sqrt((1 / 3) * (2 / 3) / n))
    assert np.count_nonzero(q == 1) == pytest.approx(np.count_nonzero(q == -1), rel=0.05)


def test_decimate_and_refusals():
    s = np.arange(16.0)[:, None, None] * np.ones((1, 3, 3))
    d, t = decimate_frames(s, np.arange(16) / 16, 4)
    assert np.array_equal(d[:, 0, 0], [0, 4, 8, 12]) and np.allclose(t, [0, 0.25, 0.5, 0.75])
    with pytest.raises(ConfigError, match="Nyquist"):
        temporal_filter(s, np.arange(16.0), 0.5)
    with pytest.raises(ConfigError, match="downsample factor"):
        downsample(s, (np.arange(3.0), np.arange(3.0)), 2)
    with pytest.raises(ConfigError, match="temporal_mode"):
        Preprocess(temporal_mode="fft")
    p = Preprocess(spatial_sigma=1.0, downsample=3)
    out, c, t2, _ = p.apply(np.ones((5, 9, 9)), (np.arange(9.0), np.arange(9.0)), np.arange(5.0))
    assert out.shape == (5, 3, 3) and np.allclose(out, 1.0) and p.active


def test_noise_robustness_quick(tmp_path):
    """The scene's claims on its quick preset (48 cells = 0.5 mm at lambda_s = 8 mm, 16 frames, SNR 20 and
    0 dB, one noise seed): the noise-free anisotropic spiral is classified perfectly (the seed's 2D result)
    and the target pattern has no false positive; noise adds spurious singularities that destroy the
    precision of the raw analysis; the preprocessing removes most of them at 0 dB and never adds any."""
    import json

    import h5py

    from emtaichi.apps.registry import find_scene

    res = find_scene("noise_robustness").execute(tmp_path, quick=True, rerun=False)
    s = json.loads(res.json.read_text())
    rows = s["conditions"]

    def row(scene, res_mm, snr, pre, sweep="noise"):
        (r,) = [r for r in rows if r["scene"] == scene and r["resolution_mm"] == res_mm
                and r["snr_db"] == snr and r["preprocess"] == pre and r["sweep"] == sweep
                and r["frames_per_rotation"] == 16]
        return r

    clean = row("aniso_spiral", 0.5, None, False)
    assert clean["mech_per_frame"] == 5.0 and clean["elec_per_frame"] == 1.0
    assert clean["r_precision"] == 1.0 and clean["r_recall"] == 1.0
    assert row("aniso_target", 0.5, None, False)["r_fp_per_frame"] == 0.0
    for res_mm in (0.5, 1.0):
        raw, pre = row("aniso_spiral", res_mm, 0.0, False), row("aniso_spiral", res_mm, 0.0, True)
        assert pre["spurious_per_frame"] < 0.5 * raw["spurious_per_frame"]
        assert raw["r_precision"] < 0.5 and pre["r_precision"] > 2 * raw["r_precision"]
    noisy = [r for r in rows if r["snr_db"] is not None and not r["preprocess"]]
    for r in noisy:
        p = row(r["scene"], r["resolution_mm"], r["snr_db"], True, r["sweep"]) \
            if r["frames_per_rotation"] == 16 else None
        if p is not None:
            assert p["spurious_per_frame"] <= r["spurious_per_frame"]
    assert {t["scene"] for t in s["thresholds"]} == {"aniso_spiral"}
    md = (tmp_path / "noise_robustness.md").read_text()
    assert "| aniso_spiral | 0.5 mm | yes |" in md
    with h5py.File(res.h5) as f:
        assert f["analysis/noise/rows"].shape[0] == sum(r["seeds"] for r in rows)
    assert res.png.exists()


def test_dominant_frequency():
    from emtaichi.analysis.preprocess import dominant_frequency

    t = np.arange(200) * 0.01                     # 2 s: 0.5 Hz resolution
    s = (np.cos(2 * np.pi * 3.0 * t) + 0.6 * np.cos(2 * np.pi * 7.5 * t))[:, None, None] * np.ones((1, 3, 2))
    assert dominant_frequency(s + 4.0, t) == pytest.approx(3.0, abs=1e-12)
    with pytest.raises(ConfigError, match="no temporal variation"):
        dominant_frequency(np.ones((10, 2, 2)), np.arange(10.0))
