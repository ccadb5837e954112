"""The whole analysis (pipeline.analyse) of a 3D record: a tilted scroll wave with an unpaired pair."""
import numpy as np
import pytest

from emtaichi.analysis.pipeline import analyse, write_analysis

XS = np.linspace(-1.5, 1.5, 48)
YS = np.linspace(-1.5, 1.5, 48)
ZS = np.linspace(0.0, 0.8, 5)
NT = 16
T = np.arange(NT) / NT
TILT = 0.25   # the filament leans along x: x0(z) = TILT z


def _fields():
    """[t, x, y, z]: in every z slice the 2D test's fields (pipeline test), the electrical rotor at
    (TILT z, 0) and, in the mechanical signal, the rotor plus an opposite-charge pair at
    (TILT z -+ 0.25, 1.0) inside a wide region of small amplitude."""
    X, Y, Z = np.meshgrid(XS, YS, ZS, indexing="ij")
    Xc = X - TILT * Z
    th_core = np.arctan2(Y, Xc)
    th_pair = np.arctan2(Y - 1.0, Xc + 0.25) - np.arctan2(Y - 1.0, Xc - 0.25)
    r_core = np.hypot(Xc, Y)
    r_pair = np.hypot(Xc, Y - 1.0)
    amp = np.tanh(r_core / 0.3) * (1 - 0.97 * np.exp(-(r_pair / 0.6) ** 8)) + 0.02 * np.tanh(r_pair / 0.05)
    w = 2 * np.pi * T[:, None, None, None]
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


def test_3d_tilted_scroll_paired_and_unpaired_per_slice():
    """Every z slice of every frame: one electrical singularity (charge +1) on the tilted filament,
    three mechanical ones of which the one on the filament is paired; the positions follow the tilt
    within 0.05 (under an eighth of the 0.3 core radius, the cell is 0.064); the circle-score
    classifier separates them in 3D as in 2D; the tables carry z and write_analysis stores the 3D
    arrays."""
    mech, elec = _fields()
    a = analyse(mech, (XS, YS, ZS), T, elec_signal=elec)
    s = a.summary
    nz = ZS.size
    assert s["elec_count_hist"] == {str(nz): NT}
    assert s["mech_count_hist"] == {str(3 * nz): NT}
    assert s["mech_paired_total"] == NT * nz and s["mech_unpaired_total"] == 2 * NT * nz
    assert s["classifier_r"]["precision"] == 1.0 and s["classifier_r"]["recall"] == 1.0
    cls = a.mech["singularities"]
    assert "z" in cls.dtype.names
    core = cls[cls["paired"]]
    assert np.all(core["charge"] == 1)
    # the core of each slice sits on the tilted filament
    assert np.abs(core["x"] - TILT * core["z"]).max() < 0.05 and np.abs(core["y"]).max() < 0.05
    assert sorted(set(np.round(core["z"], 9))) == pytest.approx(list(ZS))
    pair = cls[~cls["paired"]]
    assert sorted(np.unique(pair["charge"])) == [-1, 1]
    assert np.abs(pair["y"] - 1.0).max() < 0.05
    esing = a.elec["singularities"]
    assert esing.size == NT * nz and np.all(esing["charge"] == 1)
    rec = _Rec()
    write_analysis(rec, a)
    assert rec.items["analysis/mech/phase"].shape == mech.shape
    assert rec.items["analysis/elec/phase"].shape == elec.shape
    assert set(rec.items["analysis/mech/singularities"].dtype.names) >= {"frame", "x", "y", "z",
                                                                         "charge", "paired"}
