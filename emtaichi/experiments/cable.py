"""1D cable measurements of the excitation model: conduction velocity, APD, tension timing.

Used by the ``pulse_1d`` scene, the convergence tests and the benchmark's accuracy check. A cable of
``cells`` nodes (spacing ``dx``) is stimulated at its left end (``x < stim_width``) and run with
forward Euler on the shared time loop (:class:`Cable`: a :class:`~emtaichi.run.driver.Driver` with the
stimulus before each step and the probe after it as handlers); the activation map ``t_act`` (upward
crossings of ``U_v``, interpolated within the step) gives the conduction velocity as the inverse slope of
``t_act(x)`` over the middle half of the cable, away from the stimulus and the far end. The probe node
records U, v and Ta against time.
"""

import logging
from dataclasses import dataclass, field
from typing import Callable, Optional

import numpy as np

from emtaichi.core import units
from emtaichi.excitation.karma import Excitation, KarmaParams
from emtaichi.core.fibers import Fibers
from emtaichi.excitation.stimulus import Stimulus, StimulusSchedule

log = logging.getLogger(__name__)

__all__ = ["Cable", "CableResult", "run_cable", "conduction_velocity"]


@dataclass
class CableResult:
    """Outcome of :func:`run_cable` (SI units)."""

    x: np.ndarray                 #: node coordinates (m)
    t_act: np.ndarray             #: activation time per node (s), -1 where never activated
    times: np.ndarray             #: probe sample times (s)
    U: np.ndarray                 #: probe U(t)
    v: np.ndarray                 #: probe v(t)
    Ta: np.ndarray                #: probe Ta(t)
    probe: int                    #: probe node index
    cv: float                     #: conduction velocity (m/s), NaN if the wave failed
    apd: float                    #: action potential duration at the probe: time with U >= U_v (s)
    ta_peak: float                #: peak Ta at the probe (strain units)
    ta_delay: float               #: time from the probe's activation to its Ta peak (s)
    u_peak: float
    v_peak: float
    frames: list = field(default_factory=list)  #: (t, U, v, Ta) full-cable frames if requested


def conduction_velocity(x: np.ndarray, t_act: np.ndarray, lo: float = 0.25, hi: float = 0.75) -> float:
    """Inverse slope (m/s) of a least-squares line ``t_act(x)`` over ``lo L < x < hi L``; NaN if any
    node there never activated."""
    L = x[-1] - x[0]
    m = (x > x[0] + lo * L) & (x < x[0] + hi * L)
    if m.sum() < 2 or np.any(t_act[m] < 0):
        return float("nan")
    return float(1.0 / np.polyfit(x[m], t_act[m], 1)[0])


class Cable:
    """One pulse down a cable on the shared time loop (:class:`~emtaichi.run.driver.Driver`).

    Builds the :class:`~emtaichi.excitation.karma.Excitation` (:attr:`ex`) and its :attr:`driver`, with
    the stimulus at the left end before each of the first steps and the probe node sampled after every
    step; the time the handlers see is the excitation's own (``ex.t``, ``dt`` added at each step). A
    caller registers what it records on :attr:`driver` (frames, progress) before :meth:`run`.

    Parameters: as :func:`run_cable`.
    """

    def __init__(self, cells: int, dx: float, dt: float, t_end: float, params: Optional[KarmaParams] = None,
                 fibers: Optional[Fibers] = None, precision: str = "f32", probe: Optional[int] = None,
                 stim_width: float = 0.9 * units.MM, stim_amplitude: float = 3.0,
                 stim_duration: float = 2.0 * units.MS, h_table: bool = True) -> None:
        from emtaichi.run.driver import Driver

        self.p = p = params if params is not None else KarmaParams()
        self.dx, self.dt = dx, dt
        self.ex = ex = Excitation((cells,), dx, params=p,
                                  fibers=fibers if fibers is not None else Fibers.uniform(0.0),
                                  precision=precision, track_activation=True, h_table=h_table)
        ex.check_dt(dt)
        self.probe = cells // 2 if probe is None else int(probe)
        sched = StimulusSchedule([Stimulus(0.0, (None,), (stim_width,), stim_duration, stim_amplitude,
                                           label="cable end")])
        self.driver = drv = Driver(lambda: ex.step(dt), dt, t_end, clock=lambda: ex.t)
        nsteps = drv.n_steps
        n_stim = int(np.ceil(stim_duration / dt)) + 1
        self.times = np.arange(nsteps + 1) * dt
        self.Up, self.vp, self.Tp = (np.zeros(nsteps + 1) for _ in range(3))
        drv.before_step(lambda t, s: sched.apply(ex, t, dt) if s < n_stim else None)
        drv.every_steps(1, self._sample, name="probe_s")

    def _sample(self, t: float, step: int) -> None:
        # probe reads through the fields' indexing are cheap for 1D
        ex, k = self.ex, self.probe
        self.Up[step] = ex.U[k]
        self.vp[step] = ex.v[k]
        self.Tp[step] = ex.Ta[k]

    def run(self, stop: Optional[Callable[[], None]] = None) -> CableResult:
        """Take the steps (``stop`` as :meth:`Driver.run`) and measure the pulse."""
        self.driver.run(stop=stop)
        return self.result()

    def result(self) -> CableResult:
        """The measurements of the steps taken (see :class:`CableResult`)."""
        ex, p, probe, dt = self.ex, self.p, self.probe, self.dt
        Up, vp, Tp, times = self.Up, self.vp, self.Tp, self.times
        x = np.arange(ex.shape[0]) * self.dx
        t_act = ex.t_act.to_numpy().astype(np.float64)
        cv = conduction_velocity(x, t_act)
        apd = float(np.sum(Up[1:] >= p.U_v) * dt)
        k = int(np.argmax(Tp))
        ta_delay = float(times[k] - t_act[probe]) if t_act[probe] >= 0 else float("nan")
        return CableResult(x=x, t_act=t_act, times=times, U=Up, v=vp, Ta=Tp, probe=probe, cv=cv, apd=apd,
                           ta_peak=float(Tp[k]), ta_delay=ta_delay, u_peak=float(Up.max()),
                           v_peak=float(vp.max()))


def run_cable(cells: int, dx: float, dt: float, t_end: float, params: Optional[KarmaParams] = None,
              fibers: Optional[Fibers] = None, precision: str = "f32", probe: Optional[int] = None,
              stim_width: float = 0.9 * units.MM, stim_amplitude: float = 3.0,
              stim_duration: float = 2.0 * units.MS, h_table: bool = True,
              frame_every: int = 0, on_frame: Optional[Callable] = None,
              progress: Optional[Callable[[float], None]] = None) -> CableResult:
    """Run one pulse down a cable and measure it (a :class:`Cable` with these handlers).

    Parameters
    ----------
    cells, dx, dt, t_end : cable nodes, spacing (m), time step (s), end time (s)
    params, fibers, precision, h_table : passed to :class:`~emtaichi.excitation.karma.Excitation`
    probe : int, optional
        Probe node (default: the middle).
    frame_every : int
        If > 0, call ``on_frame(t, U, v, Ta)`` every ``frame_every`` steps (and at t = 0).
    progress : callable, optional
        Called with the simulated time every 500 steps.
    """
    cable = Cable(cells, dx, dt, t_end, params=params, fibers=fibers, precision=precision, probe=probe,
                  stim_width=stim_width, stim_amplitude=stim_amplitude, stim_duration=stim_duration,
                  h_table=h_table)
    drv = cable.driver
    if frame_every > 0 and on_frame is not None:
        def frame(t, s):
            st = cable.ex.state()
            on_frame(t, st["U"], st["v"], st["Ta"])

        drv.at(0.0, frame, name="frames_s")
        drv.every_steps(int(frame_every), frame, name="frames_s")
    if progress is not None:
        drv.every_steps(500, lambda t, s: progress(t), name="progress_s")
    return cable.run()
