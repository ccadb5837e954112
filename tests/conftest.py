"""Shared fixtures. Taichi is initialised here (and in the scene runner), never in library modules."""

import os

os.environ.setdefault("MPLBACKEND", "Agg")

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
