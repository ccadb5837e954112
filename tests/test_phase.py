"""Hilbert phase and amplitude: exact results on pure tones, windows, streaming."""
import numpy as np
import pytest

from emtaichi.analysis.phase import StreamingHilbert, hilbert_phase, window_plan


def wrap_angle(a):
    return (a + np.pi) % (2 * np.pi) - np.pi


def test_pure_cosine_exact_phase():
    # cos(w t + c) over exactly 3 periods: its FFT has only bins +-3, so the discrete Hilbert transform
    # is exact (sin) and phase = w t + c to rounding (1e-12 for f64).
    n = 64
    t = np.arange(n)
    w = 2 * np.pi * 3 / n
    c = 0.7
    s = 2.5 * np.cos(w * t + c) + 4.0  # offset removed by the mean subtraction
    ph, amp = hilbert_phase(s[:, None, None] * np.ones((1, 3, 2)))
    assert np.allclose(wrap_angle(ph[:, 0, 0] - (w * t + c)), 0, atol=1e-12)
    assert np.allclose(amp, 2.5, atol=1e-12)
    assert ph.shape == (n, 3, 2)


def test_float32_and_3d_shapes():
    n = 32
    t = np.arange(n)
    s = np.cos(2 * np.pi * t / n).astype(np.float32)[:, None, None, None] * np.ones((1, 4, 5, 3), np.float32)
    ph, amp = hilbert_phase(s)
    assert ph.dtype == np.float32 and ph.shape == (n, 4, 5, 3)
    # float32 rounding: 1e-5 is ~100 ulp of values of order 1 after two FFTs of 32 points
    assert np.allclose(wrap_angle(ph[:, 1, 2, 0] - 2 * np.pi * t / n), 0, atol=1e-5)
    assert np.allclose(amp, 1, atol=1e-5)


@pytest.mark.parametrize("n,window,hop", [(100, 20, 20), (100, 20, 7), (64, 16, None), (37, 10, 3), (8, 16, None)])
def test_window_plan_partitions(n, window, hop):
    plan = window_plan(n, window, hop)
    covered = np.zeros(n, int)
    for w in plan:
        assert 0 <= w.start <= w.emit_lo < w.emit_hi <= w.stop <= n
        covered[w.emit_lo:w.emit_hi] += 1
    assert np.all(covered == 1)


@pytest.mark.parametrize("n,window,hop", [(100, 20, 20), (100, 20, 7), (37, 10, 3), (40, 16, 8)])
def test_streaming_equals_batch(n, window, hop):
    rng = np.random.default_rng(1)
    s = rng.normal(size=(n, 3, 4))
    ph, amp = hilbert_phase(s, window, hop)
    sh = StreamingHilbert(window, hop)
    got_p = np.full_like(ph, np.nan)
    got_a = np.full_like(amp, np.nan)
    for f in range(n):
        for r in sh.push(s[f]):
            # a result is only emitted once its window is complete
            assert r.hi <= f + 1
            got_p[r.lo:r.hi] = r.phase
            got_a[r.lo:r.hi] = r.amplitude
    for r in sh.finish():
        got_p[r.lo:r.hi] = r.phase
        got_a[r.lo:r.hi] = r.amplitude
    assert np.allclose(got_p, ph, atol=1e-12) and np.allclose(got_a, amp, atol=1e-12)


def test_windowed_tone_is_exact_in_window_of_whole_periods():
    # window of 20 frames = 1 period of a tone of period 20: each window sees an exact period
    n = 100
    t = np.arange(n)
    s = np.cos(2 * np.pi * t / 20)
    ph, amp = hilbert_phase(s[:, None], window=20, hop=10)
    assert np.allclose(wrap_angle(ph[:, 0] - 2 * np.pi * t / 20), 0, atol=1e-12)


def test_bad_window_rejected():
    with pytest.raises(ValueError, match="window"):
        hilbert_phase(np.zeros((10, 2)), window=2)
    with pytest.raises(ValueError, match="hop"):
        hilbert_phase(np.zeros((10, 2)), window=5, hop=6)
