"""Preprocessing of noisy, coarse strain movies before the phase analysis (numpy and scipy, no taichi).

Arrays index ``[t, x, y(, z)]``; coordinates are 1D, uniformly spaced (the mean spacing is used).

Filters (what a user applies to measured data; ``emtaichi analyse --smooth/--lowpass/--downsample``)
-------------------------------------------------------------------------------------------------------
:func:`spatial_filter`
    Gaussian smoothing in space with standard deviation ``sigma`` (coordinate units; FWHM =
    2.355 sigma), kernel truncated at 4 sigma, edges continued by the nearest sample. With a tissue
    mask it is a *normalised* convolution, ``G*(s m) / G*m``: only tissue samples contribute, so the
    mask edge is not dragged towards the values outside (a constant stays exactly constant). It
    attenuates a spatial wave of wavelength ``lambda`` by ``exp(-2 pi^2 sigma^2 / lambda^2)``: sigma =
    0.05 lambda keeps 95 %, 0.1 lambda 82 % of the pattern while white noise, spread over all spatial
    frequencies, loses most of its power (by ``1 / (4 pi sigma^2 / h^2)`` in 2D for sigma >> h).
:func:`temporal_filter`
    Low-pass in time below ``cutoff`` (1 / time units). ``mode="butter"``: zero-phase Butterworth
    (``scipy.signal.sosfiltfilt``, order ``order``, so the magnitude response is that of order
    ``2 * order`` and the cutoff is its -6 dB point), for any movie; ``mode="periodic"``: FFT brick-wall,
    exact for a movie that spans a whole number of periods (the 2D scenes', a gated loop), no edge
    transient. A cutoff of about 2 to 3 times the rotation frequency keeps the waveform's first harmonics,
    which is what the Hilbert phase uses, and removes the noise above.
:func:`downsample`
    Block mean over ``factor`` samples per spatial axis (a remainder at the far edge is dropped):
    the coarse sample is the average over its voxel, its coordinate the mean of the block's. With a mask,
    a coarse sample is tissue only when its whole block is.
:func:`decimate_frames`
    Every ``step``-th frame (a lower frame rate, as an acquisition at that rate samples it: no
    anti-alias filter).

Degradation (what a measurement does; used by the ``noise_robustness`` scene)
-----------------------------------------------------------------------------
:func:`white_noise`
    Additive Gaussian white noise at a given SNR (dB) relative to the strain amplitude:
    ``SNR = 10 log10(P_s / sigma_n^2)`` with ``P_s`` the mean over tissue points and frames of
    ``(s - <s>_t)^2`` (the power of the oscillation the analysis uses; a pure sinusoid of amplitude
    A has ``P_s = A^2 / 2``).
:func:`degrade_resolution`
    An imaging system of resolution ``r``: a Gaussian point-spread function of FWHM ``r`` then voxels
    of side ``r`` (block mean, :func:`downsample`).

:class:`Preprocess` holds the filters' parameters (a validated :class:`~emtaichi.core.config.Config`) and
:meth:`Preprocess.apply` applies them in the order spatial filter, temporal filter, downsampling,
frame decimation.
"""
from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np

from emtaichi.core.config import Config, ConfigError, param

log = logging.getLogger(__name__)

__all__ = ["Preprocess", "spatial_filter", "temporal_filter", "dominant_frequency", "downsample",
           "decimate_frames",
           "white_noise", "signal_power", "degrade_resolution", "FWHM_PER_SIGMA"]

#: Full width at half maximum of a Gaussian in units of its standard deviation, 2 sqrt(2 ln 2).
FWHM_PER_SIGMA = 2.0 * math.sqrt(2.0 * math.log(2.0))


def _spacing(coords) -> np.ndarray:
    return np.array([float(np.mean(np.diff(np.asarray(c, dtype=np.float64)))) for c in coords])


def _float(signal):
    s = np.asarray(signal)
    return s if s.dtype in (np.float32, np.float64) else s.astype(np.float64)


def spatial_filter(signal, coords, sigma: float, tissue=None) -> np.ndarray:
    """Gaussian smoothing in space (see the module docstring).

    Parameters
    ----------
    signal : ndarray [t, x, y(, z)]
    coords : (x, y[, z]) coordinate arrays (uniform spacing)
    sigma : float
        Standard deviation in coordinate units (0: no smoothing).
    tissue : bool ndarray [x, y(, z)], optional
        Normalised convolution over tissue only; points outside keep their values.

    Returns
    -------
    ndarray, the dtype of ``signal``.
    """
    from scipy.ndimage import gaussian_filter

    s = _float(signal)
    if not sigma >= 0 or not math.isfinite(sigma):
        raise ConfigError(f"spatial sigma must be a finite number >= 0 (coordinate units), got {sigma}")
    if sigma == 0:
        return s.copy()
    h = _spacing(coords)
    sig = (0.0,) + tuple(float(sigma / hk) for hk in h)
    work = s.astype(np.float64)
    if tissue is None:
        out = gaussian_filter(work, sig, mode="nearest", truncate=4.0)
    else:
        m = np.broadcast_to(np.asarray(tissue, dtype=np.float64)[None], s.shape)
        num = gaussian_filter(np.where(m > 0, work, 0.0), sig, mode="nearest", truncate=4.0)
        den = gaussian_filter(np.ascontiguousarray(m), sig, mode="nearest", truncate=4.0)
        with np.errstate(invalid="ignore", divide="ignore"):
            out = np.where(m > 0, num / np.where(den > 0, den, 1.0), work)
    return out.astype(s.dtype, copy=False)


def temporal_filter(signal, times, cutoff: float, mode: str = "butter", order: int = 4) -> np.ndarray:
    """Low-pass in time below ``cutoff`` (1 / time units of ``times``); see the module docstring.

    Parameters
    ----------
    signal : ndarray [t, ...]
    times : (T,) uniformly spaced frame times
    cutoff : float
        Cutoff frequency, 0 < cutoff < Nyquist = 1 / (2 dt) (0: no filtering).
    mode : {"butter", "periodic"}
    order : int
        Butterworth order (1..10); applied forward and backward.
    """
    s = _float(signal)
    if not cutoff >= 0 or not math.isfinite(cutoff):
        raise ConfigError(f"temporal cutoff must be a finite number >= 0 (1/time units), got {cutoff}")
    if cutoff == 0:
        return s.copy()
    t = np.asarray(times, dtype=np.float64)
    n = s.shape[0]
    dt = float(np.mean(np.diff(t)))
    nyq = 0.5 / dt
    if cutoff >= nyq:
        raise ConfigError(f"temporal cutoff must be below the Nyquist frequency 1/(2 dt) = {nyq:.6g}, "
                          f"got {cutoff:g}")
    if mode == "periodic":
        freqs = np.fft.rfftfreq(n, d=dt)
        spec = np.fft.rfft(s.astype(np.float64), axis=0)
        spec[freqs > cutoff] = 0.0
        return np.fft.irfft(spec, n=n, axis=0).astype(s.dtype, copy=False)
    if mode != "butter":
        raise ConfigError(f"temporal mode must be one of butter, periodic, got {mode!r}")
    if int(order) != order or not (1 <= order <= 10):
        raise ConfigError(f"temporal order must be an integer in [1, 10], got {order}")
    from scipy.signal import butter, sosfiltfilt

    sos = butter(int(order), cutoff, btype="low", fs=1.0 / dt, output="sos")
    padlen = min(3 * (2 * sos.shape[0] + 1), n - 1)
    out = sosfiltfilt(sos, s.astype(np.float64), axis=0, padtype="odd", padlen=padlen)
    return out.astype(s.dtype, copy=False)


def dominant_frequency(signal, times, tissue=None) -> float:
    """The frequency (1 / time units) of the largest peak of the power spectrum in time, summed over
    the (tissue) points, the mean removed: the rotation frequency of a movie with one rotor (the
    resolution is one over the movie's duration)."""
    s = np.asarray(signal, dtype=np.float64)
    if tissue is not None:
        s = s[:, np.asarray(tissue, bool)]
    s = s.reshape(s.shape[0], -1)
    s = s - s.mean(axis=0, keepdims=True)
    dt = float(np.mean(np.diff(np.asarray(times, dtype=np.float64))))
    power = (np.abs(np.fft.rfft(s, axis=0)) ** 2).sum(axis=1)
    freqs = np.fft.rfftfreq(s.shape[0], d=dt)
    if power.size < 2 or not np.any(power[1:] > 0):
        raise ConfigError("the movie has no temporal variation: no dominant frequency")
    return float(freqs[1 + int(np.argmax(power[1:]))])


def downsample(signal, coords, factor: int, tissue=None):
    """Block mean over ``factor`` samples per spatial axis.

    Returns
    -------
    signal : ndarray [t, x', y'(, z')], coords : tuple of the block-mean coordinates,
    tissue : bool ndarray or None (a block is tissue when all its samples are).
    """
    if int(factor) != factor or factor < 1:
        raise ConfigError(f"downsample factor must be an integer >= 1, got {factor}")
    factor = int(factor)
    s = _float(signal)
    coords = tuple(np.asarray(c, dtype=np.float64) for c in coords)
    if factor == 1:
        return s.copy(), coords, None if tissue is None else np.asarray(tissue, bool).copy()
    shape = s.shape[1:]
    new = tuple(n // factor for n in shape)
    if min(new) < 2:
        raise ConfigError(f"downsample factor {factor} leaves fewer than 2 samples along an axis of "
                          f"shape {shape}")
    sl = (slice(None),) + tuple(slice(0, k * factor) for k in new)
    blk = s[sl].astype(np.float64)
    rs = [s.shape[0]]
    for k in new:
        rs += [k, factor]
    blk = blk.reshape(rs)
    out = blk.mean(axis=tuple(range(2, 2 + 2 * len(new), 2)))
    nc = tuple(c[:k * factor].reshape(k, factor).mean(axis=1) for c, k in zip(coords, new))
    nt = None
    if tissue is not None:
        tm = np.asarray(tissue, bool)[sl[1:]]
        trs = []
        for k in new:
            trs += [k, factor]
        nt = tm.reshape(trs).all(axis=tuple(range(1, 2 * len(new), 2)))
    return out.astype(s.dtype, copy=False), nc, nt


def decimate_frames(signal, times, step: int):
    """Every ``step``-th frame of ``signal`` and ``times`` (no anti-alias filter)."""
    if int(step) != step or step < 1:
        raise ConfigError(f"frame step must be an integer >= 1, got {step}")
    step = int(step)
    return np.asarray(signal)[::step].copy(), np.asarray(times)[::step].copy()


def signal_power(signal, tissue=None) -> float:
    """Mean over tissue points and frames of ``(s - <s>_t)^2``."""
    s = np.asarray(signal, dtype=np.float64)
    d = s - s.mean(axis=0, keepdims=True)
    if tissue is not None:
        d = d[:, np.asarray(tissue, bool)]
    return float(np.mean(d * d))


def white_noise(signal, snr_db: float, rng: np.random.Generator, tissue=None) -> np.ndarray:
    """``signal`` plus Gaussian white noise at ``snr_db`` relative to its power (module docstring)."""
    if not math.isfinite(snr_db):
        raise ConfigError(f"snr_db must be finite, got {snr_db}")
    s = _float(signal)
    p = signal_power(s, tissue)
    sd = math.sqrt(p / 10.0 ** (snr_db / 10.0))
    return (s + rng.normal(0.0, sd, size=s.shape)).astype(s.dtype, copy=False)


def degrade_resolution(signal, coords, factor: int, tissue=None):
    """Gaussian PSF of FWHM ``factor`` samples, then block mean over ``factor`` (module docstring).

    Returns ``(signal, coords, tissue)`` as :func:`downsample`.
    """
    h = float(np.mean(_spacing(coords)))
    blurred = spatial_filter(signal, coords, factor * h / FWHM_PER_SIGMA, tissue) if factor > 1 \
        else _float(signal)
    return downsample(blurred, coords, factor, tissue)


@dataclass(frozen=True)
class Preprocess(Config):
    """Preprocessing of a measured movie (all off by default)."""

    spatial_sigma: float = param(0.0, "Gaussian smoothing standard deviation in space (0: off)",
                                 unit="coordinate units", ge=0.0)
    temporal_cutoff: float = param(0.0, "low-pass cutoff frequency in time (0: off)",
                                   unit="1/time units", ge=0.0)
    temporal_mode: str = param("butter", "low-pass: butter (zero-phase Butterworth, any movie) or "
                               "periodic (FFT, a movie spanning whole periods)", unit="-",
                               choices=("butter", "periodic"))
    temporal_order: int = param(4, "Butterworth order (applied forward and backward)", unit="-",
                                ge=1, le=10)
    downsample: int = param(1, "block-mean factor per spatial axis (1: off)", unit="-", ge=1)
    frame_step: int = param(1, "keep every frame_step-th frame (1: all)", unit="-", ge=1)

    @property
    def active(self) -> bool:
        return bool(self.spatial_sigma or self.temporal_cutoff or self.downsample > 1
                    or self.frame_step > 1)

    def apply(self, signal, coords, times, tissue=None, filters: bool = True):
        """Spatial filter, temporal filter (when ``filters``), downsampling, frame decimation.

        Returns ``(signal, coords, times, tissue)``. ``filters=False`` applies only the resampling (for an
        electrical reference movie that must stay on the same grid).
        """
        s = _float(signal)
        coords = tuple(np.asarray(c, dtype=np.float64) for c in coords)
        times = np.asarray(times, dtype=np.float64)
        if filters and self.spatial_sigma:
            s = spatial_filter(s, coords, self.spatial_sigma, tissue)
        if filters and self.temporal_cutoff:
            s = temporal_filter(s, times, self.temporal_cutoff, self.temporal_mode, self.temporal_order)
        if self.downsample > 1:
            s, coords, tissue = downsample(s, coords, self.downsample, tissue)
        if self.frame_step > 1:
            s, times = decimate_frames(s, times, self.frame_step)
        return s, coords, times, tissue
