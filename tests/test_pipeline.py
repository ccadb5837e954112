"""The whole analysis on a synthetic field with one paired and two unpaired singularities."""
import numpy as np

from emtaichi.analysis.pipeline import analyse, write_analysis

XS = np.linspace(-1.5, 1.5, 61)
YS = np.linspace(-1.5, 1.5, 61)
X, Y = np.meshgrid(XS, YS, indexing="ij")
NT = 16
T = np.arange(NT) / NT


def _fields():
    # electrical rotor at the origin; the mechanical phase has the rotor plus an opposite-charge pair
    # at (+-0.25, 1.0) inside a wide region of small amplitude (the seed's unpaired singularities)
    th_core = np.arctan2(Y, X)
    th_pair = np.arctan2(Y - 1.0, X + 0.25) - np.arctan2(Y - 1.0, X - 0.25)
    r_core = np.hypot(X, Y)
    r_pair = np.hypot(X, Y - 1.0)
    amp = np.tanh(r_core / 0.3) * (1 - 0.97 * np.exp(-(r_pair / 0.6) ** 8)) + 0.02 * np.tanh(r_pair / 0.05)
    w = 2 * np.pi * T[:, None, None]
    elec = np.cos(th_core[None] + w)
    mech = amp[None] * np.cos(th_core[None] + th_pair[None] + w) - 0.1
    return mech, elec


class _Rec:
    def __init__(self):
        self.items = {}

    def write_dataset(self, path, data, units="", description="", **attrs):
        self.items[path] = np.asarray(data)

    def write_table(self, path, table, description="", **attrs):
        self.items[path] = np.asarray(table)


def test_paired_and_unpaired_classified():
    mech, elec = _fields()
    a = analyse(mech, (XS, YS), T, elec_signal=elec)
    s = a.summary
    assert s["mech_count_hist"] == {"3": NT}          # core + pair in every frame
    assert s["elec_count_hist"] == {"1": NT}
    assert s["mech_paired_total"] == NT and s["mech_unpaired_total"] == 2 * NT
    # the circle score separates them (paired: amplitude grows within 0.15 of the core)
    assert s["classifier_r"]["precision"] == 1.0 and s["classifier_r"]["recall"] == 1.0
    cls = a.mech["singularities"]
    core = cls[cls["paired"]]
    assert np.all(np.hypot(core["x"], core["y"]) < 0.05) and np.all(core["charge"] == 1)
    rec = _Rec()
    write_analysis(rec, a)
    for key in ("analysis/mech/phase", "analysis/mech/amplitude", "analysis/mech/singularities",
                "analysis/mech/tips", "analysis/elec/phase", "analysis/elec/singularities"):
        assert key in rec.items
    assert set(rec.items["analysis/mech/singularities"].dtype.names) >= {
        "frame", "x", "y", "charge", "paired", "score", "score_r", "pred_seed", "pred_r"}
