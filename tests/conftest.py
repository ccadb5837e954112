"""Shared fixtures. Taichi is initialised here (and in the scene runner), never in library modules."""

import os

os.environ.setdefault("MPLBACKEND", "Agg")
# Dense linear algebra in the tests is small (eigenvalues of matrices of a few hundred rows): OpenBLAS's
# threads only contend with each other and with other processes there (a 324-row eig took 4 s with its
# default threads on a loaded 2-core machine, 0.04 s with one). Set before numpy is first imported.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import pytest


def _init_taichi(precision: str):
    import taichi as ti

    ti.init(arch=ti.cpu, default_fp=getattr(ti, precision), offline_cache=True, log_level=ti.WARN,
            random_seed=0)
    return ti


@pytest.fixture
def ti_f64():
    """Taichi on the CPU with f64 default floats; yields the ``taichi`` module."""
    ti = _init_taichi("f64")
    yield ti
    ti.reset()


@pytest.fixture
def ti_f32():
    """Taichi on the CPU with f32 default floats; yields the ``taichi`` module."""
    ti = _init_taichi("f32")
    yield ti
    ti.reset()


@pytest.fixture(params=["f32", "f64"])
def ti_any(request):
    """Taichi in each precision in turn; yields ``(ti, precision)``."""
    ti = _init_taichi(request.param)
    yield ti, request.param
    ti.reset()
