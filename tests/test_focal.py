"""Focal pacing from rest (emtaichi.experiments.focal.pace) on a small slab: 1:1 at a long period, block at a short one.

The slab is 40 x 40 x 8 nodes at dx = 0.5 mm (2 x 2 x 0.4 cm), dt = 0.1 ms, rotating fibers, Re = 0.8,
f32. Karma's action potential from rest lasts about 208 ms (U >= U_v, docs/excitation.md), so a period
of 0.3 s lets the tissue recover between beats and 0.03 s does not.
"""

import math

import numpy as np
import pytest

from emtaichi.core.config import ConfigError

SHAPE, DX, DT = (40, 40, 8), 0.5e-3, 1e-4


def test_long_period_paces_one_to_one(ti_f32):
    """Pacing every 0.3 s for 1.5 s (stimuli at 0, 0.3, ..., 1.2 s): at every probe, the far corners
    included, each stimulus that had time to arrive (``k T + d <= t_end``, with ``d`` the probe's
    first activation, the conduction delay from rest) produced exactly one activation, and the far
    probe's response period is the pacing period.

    Tolerance of the period: one time step. The stimuli start exactly at step boundaries (T is 3000
    steps), so once the start-up transient has decayed the discrete system repeats itself every T and
    the crossings recur at the same position within their step; each crossing time is located within
    its step by linear interpolation (error below dt), so a response locked to the stimulus has
    intervals equal to T far within dt, and a slip of one step is the smallest deviation the sampling
    resolves. The start-up transient (beat 2 meets tissue not yet fully recovered and conducts a
    little more slowly) changes single intervals by about 2 ms, which the median over the beats
    absorbs in a 1:1 response but not in any other pattern (2:1 would give 2 T).
    """
    from emtaichi.experiments.focal import pace

    T, t_end = 0.3, 1.5
    r = pace(SHAPE, DX, DT, T, t_end)
    assert r.stimulus_times == pytest.approx([0.0, 0.3, 0.6, 0.9, 1.2])
    for name, c in r.crossings.items():
        d = c[0]
        assert 0 < d < T, name                      # the first wave reaches every probe within a period
        arrive = sum(1 for s in r.stimulus_times if s + d <= t_end)
        assert len(c) == arrive == 5, (name, c)
        # one activation per stimulus: the k-th lies after the k-th stimulus and before the next
        assert np.all(c >= np.asarray(r.stimulus_times)), (name, c)
        assert np.all(c[:-1] < np.asarray(r.stimulus_times[1:]) + d), (name, c)
    far = r.crossings[r.far]
    assert r.delay == max(c[0] for c in r.crossings.values())
    assert abs(float(np.median(np.diff(far))) - T) <= DT
    assert abs(r.response_period - T) <= DT
    assert abs(np.diff(far)[-1] - T) <= DT          # the last interval: the transient has decayed
    assert r.ratio == 1.0 and r.one_to_one
    assert r.capture == "xxxxx"


def test_short_period_does_not_pace_one_to_one(ti_f32):
    """Pacing every 0.03 s, far below the ~0.2 s refractory period from rest: most stimuli fall into
    refractory tissue, so the far probe activates less often than the stimuli come (ratio < 1) and
    never twice within one pacing period (no wave can follow another that closely)."""
    from emtaichi.experiments.focal import pace

    T, t_end = 0.03, 0.6
    r = pace(SHAPE, DX, DT, T, t_end)
    far = r.crossings[r.far]
    assert r.stimuli == 20
    assert len(far) >= 1
    assert r.ratio < 1.0 and not r.one_to_one
    assert len(far) < r.expected[r.far]
    assert np.all(np.diff(far) > T)
    assert "." in r.capture                    # stimuli were blocked at the pacing site itself


@pytest.mark.parametrize("kwargs, name, allowed", [
    (dict(period=0.0, t_end=1.0), "period", "> 0"),
    (dict(period=-0.1, t_end=1.0), "period", "> 0"),
    (dict(period=float("nan"), t_end=1.0), "period", "> 0"),
    (dict(period=0.3, t_end=0.1), "t_end", ">= period"),
])
def test_bad_input_raises_config_error(kwargs, name, allowed):
    """Refused before anything is allocated; the message names the parameter, the value and the rule."""
    from emtaichi.experiments.focal import pace

    with pytest.raises(ConfigError) as exc:
        pace(SHAPE, DX, DT, **kwargs)
    msg = str(exc.value)
    assert msg.startswith(name + " ")
    assert repr(kwargs[name]) in msg
    assert allowed in msg


def test_verdict_counts_synthetic_patterns():
    """The verdict on hand-made activation trains: 1:1 gives 1, 2:1 gives 1/2, a wave per stimulus
    plus one extra gives more than 1; the wave of a stimulus without time to arrive is not counted."""
    from emtaichi.experiments.focal import verdict

    T, d, t_end = 0.1, 0.15, 1.0
    s = np.arange(10) * T                                  # stimuli at 0 .. 0.9 s
    one = s + d                                            # 1:1
    v = verdict(s, t_end, one[one <= t_end])
    # s_k + d + max(d / 2, 20 ms) <= 1.0: k <= 7
    assert v["expected"] == 8 and v["counted"] == 8 and v["delay"] == pytest.approx(d)
    # a late wave of stimulus 8 arriving just before t_end is not counted (no time by the rule)
    v = verdict(s, t_end, np.append(one[:8], 0.98))
    assert v["counted"] == 8
    two = s[::2] + d                                       # 2:1
    v = verdict(s, t_end, two[two <= t_end])
    assert v["counted"] / v["expected"] == pytest.approx(0.5)
    extra = np.sort(np.append(one[:8], 0.5))               # re-entry: one wave more
    v = verdict(s, t_end, extra)
    assert v["counted"] / v["expected"] > 1.0
    v = verdict(s, t_end, np.array([]))                    # never activated
    assert v["counted"] == 0 and v["expected"] >= 1 and math.isnan(v["delay"])
