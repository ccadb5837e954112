"""Shared fixtures. Taichi is initialised here (and in the scene runner), never in library modules."""

import os

os.environ.setdefault("MPLBACKEND", "Agg")
# Dense linear algebra in the tests is small (eigenvalues of matrices of a few hundred rows): OpenBLAS's
# threads only contend with each other and with other processes there (a 324-row eig took 4 s with its
# default threads on a loaded 2-core machine, 0.04 s with one). Set before numpy is first imported.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import pytest

# Every figure the suite saves is checked as a reader would look at it (emtaichi.record.figure_audit:
# overlapping labels, diverging maps not centred on 0, colour bars without a label); a finding fails the
# test that saved it. The scenes' quick figures are all saved by some test.
_FIGURE_FINDINGS: list[str] = []


def _audit_every_saved_figure():
    from matplotlib.figure import Figure

    from emtaichi.record.figure_audit import audit

    save = Figure.savefig

    def audited(fig, fname, *args, **kwargs):
        # saved first: the audit lays the figure out once more, which may move a constrained layout by
        # a pixel, and the saved figure must be the one emtaichi plot redraws
        out = save(fig, fname, *args, **kwargs)
        name = os.path.basename(str(fname))
        _FIGURE_FINDINGS.extend(f"{name}: {p}" for p in audit(fig))
        if os.environ.get("EMTAICHI_FIGURE_AUDIT_LOG"):   # which figures were audited (to check coverage)
            with open(os.environ["EMTAICHI_FIGURE_AUDIT_LOG"], "a") as log:
                log.write(name + "\n")
        return out

    Figure.savefig = audited


_audit_every_saved_figure()


@pytest.fixture(autouse=True)
def _figures_a_reader_trusts():
    _FIGURE_FINDINGS.clear()
    yield
    if _FIGURE_FINDINGS:
        found, _FIGURE_FINDINGS[:] = list(_FIGURE_FINDINGS), []
        pytest.fail("figure audit: " + "; ".join(found), pytrace=False)


from emtaichi.run.context import OFFLINE_CACHE_BYTES  # noqa: E402


def _init_taichi(precision: str, arch: str = "cpu", log_level: str = "warn"):
    """``ti.init`` as every test wants it (``arch`` and ``log_level`` by name: a GPU comparison's)."""
    import taichi as ti

    from emtaichi.run.taichi_frontend import install

    install()     # Taichi's source-position messages memoised, as the scene runner does (same kernels)

    # the suite's compiled kernels outgrow Taichi's default 100 MB offline cache, whose LRU cleaning then
    # evicts a quarter on every run: the next run recompiles them (a 14-minute suite took 22)
    ti.init(arch=getattr(ti, arch), default_fp=getattr(ti, precision), offline_cache=True,
            log_level=getattr(ti, log_level.upper()), random_seed=0,
            offline_cache_max_size_of_files=OFFLINE_CACHE_BYTES)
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


@pytest.fixture
def wedge_tool():
    """The example-tissue script ``scenes/make_wedge_tissue.py`` as a module (``wedge``,
    ``rotating_fibers``): the tests build their tissue with the code a user runs."""
    import importlib.util
    from pathlib import Path

    spec = importlib.util.spec_from_file_location(
        "_wedge", Path(__file__).resolve().parents[1] / "scenes" / "make_wedge_tissue.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod
