"""Recording a harvest run as it happens: the cell's arm wrapped so that every streamed
trajectory and cutter output is recorded, and each cycle's transitions, views and plan
handed to a recording thread that the cycle never waits for (:class:`CycleRecorder`)."""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np

from harvest.interop.mcap_cycle import ArmFrames, outcome_level, record_plan, record_view
from harvest.interop.mcap_log import TF_EVERY, McapRecording, now_ns


class _RecordingArm:
    """The cell's arm, passed through; what was sent to it is recorded: every streamed joint
    trajectory (its samples at their times, TF every :data:`TF_EVERY`-th) and the cutter output."""

    def __init__(self, arm, recorder: CycleRecorder):
        object.__setattr__(self, "_arm", arm)
        object.__setattr__(self, "_recorder", recorder)

    def __getattr__(self, name):
        return getattr(self._arm, name)

    def __setattr__(self, name, value):
        setattr(self._arm, name, value)

    def stream_joint_trajectory(self, samples, dt: float = 0.002, *args, **kwargs):
        rec = self._recorder
        t0, w0 = rec.clock(), time.perf_counter_ns()
        out = self._arm.stream_joint_trajectory(samples, dt, *args, **kwargs)
        # an arm faster than real time (the simulated one): the recording's clock runs on with the motion
        rec.offset_ns += max(0, int(round((len(samples) - 1) * dt * 1e9)) - (time.perf_counter_ns() - w0))
        rec.streamed(t0, samples, dt)
        return out

    def set_cutter(self, closed: bool) -> None:
        self._arm.set_cutter(closed)
        self._recorder._guard(self._recorder.rec.cutter, self._recorder.clock(), closed)


class CycleRecorder:
    """Records a :class:`harvest.cycle.HarvestCycle` run into ``rec``: wraps ``cell.arm``
    (:class:`_RecordingArm`), logs every transition (:meth:`on_event`, chain it with the
    progress line) and, at the end of each cycle, its views (at their capture times) and plan
    (at its planning time). ``keep_frames=False`` drops each view's images once recorded (run
    the cycle with ``keep_frames=True`` so that they are there to record).

    Times are the wall clock plus the motion a simulated arm did faster than real time
    (:meth:`clock`): a stream's samples lie ``dt`` apart from when it started, and what
    happens after it comes after its last sample, on any arm."""

    def __init__(self, rec: McapRecording, cell, keep_frames: bool = False):
        self.rec, self.cell, self.keep_frames = rec, cell, keep_frames
        self.arm_frames = ArmFrames(cell.robot, cell.calibration)
        self.cycle = None
        self._captures: list[int] = []
        self._plan_ns: int | None = None
        self._index: int | None = None
        self.failures = 0
        self.offset_ns = 0
        self._thread = None
        rec.before_close.append(self.drain)
        cell.arm = _RecordingArm(cell.arm, self)

    def attach(self, cycle) -> None:
        self.cycle = cycle

    def clock(self) -> int:
        """The recording's time [ns since the epoch]."""
        return now_ns() + self.offset_ns

    def _guard(self, fn, *args) -> None:
        """Hand ``fn(*args)`` to the recording thread: the cycle never waits for the recording
        (images to encode, thousands of joint samples to log). A recording that fails must not
        stop the arm or end the run: the first failure is printed, later ones are counted."""
        if self._thread is None:
            import queue
            import threading

            self._queue = queue.SimpleQueue()
            self._thread = threading.Thread(target=self._work, name="mcap-recording", daemon=True)
            self._thread.start()
        self._queue.put((fn, args))

    def _work(self) -> None:
        while True:
            job = self._queue.get()
            if job is None:
                return
            fn, args = job
            try:
                fn(*args)
            except Exception as exc:  # noqa: BLE001 - whatever the recording does, the cycle goes on
                self.failures += 1
                if self.failures == 1:
                    import sys

                    print(f"\nwarning: the --mcap recording failed ({type(exc).__name__}: {exc}); the run goes on, "
                          "the recording misses what failed", file=sys.stderr)

    def drain(self) -> None:
        """Wait until everything handed to the recording thread is recorded (before closing)."""
        if self._thread is not None:
            self._queue.put(None)
            self._thread.join()
            self._thread = None

    def streamed(self, t0_ns: int, samples, dt: float) -> None:
        self._guard(self._streamed, t0_ns, np.array(samples, float), dt)

    def on_event(self, index: int, total: int, name: str, state: str, text: str) -> None:
        results = getattr(self.cycle, "results", None)
        res = results[-1] if total < 0 and results and results[-1].index == index else None
        self.rec.keep()  # a cycle has begun: the recording stays, whatever happens next
        self._guard(self._on_event, index, total, name, state, text, self.clock(), res)

    def _streamed(self, t0_ns: int, samples, dt: float) -> None:
        q = np.asarray(samples, float)
        step = int(round(dt * 1e9))
        for i, qi in enumerate(q):
            t = t0_ns + i * step
            self.rec.joint_states(t, qi)
            if i % TF_EVERY == 0 or i == len(q) - 1:
                self.rec.transforms(t, self.arm_frames.at(qi))

    def _on_event(self, index: int, total: int, name: str, state: str, text: str, t: int, res) -> None:
        if index != self._index:
            self._index, self._captures, self._plan_ns = index, [], None
            self.arm_frames.extra.clear()
            target = next((x for x in self.cell.targets if x.name == name), None)  # (run() may be given others)
            if getattr(target, "X_W_B", None) is not None:
                self.arm_frames.X_W_B = target.X_W_B
        if total >= 0:
            if state == "capture":
                self._captures.append(t)
            elif state == "plan":
                self._plan_ns = t
            self.rec.log(t, f"{state}" + (f": {text}" if text else ""), name=name, level="info")
            return
        # the end of a cycle: its outcome, views and plan
        self.rec.log(t, f"{state}" + (f": {text.splitlines()[0]}" if text else ""), name=name,
                     level=outcome_level(_outcome(state)))
        if res is None:
            return
        for k, view in enumerate(res.views):
            record_view(self.rec, self.arm_frames, self._captures[k] if k < len(self._captures) else t, view,
                        joints=True)
            if not self.keep_frames:
                view.frame = None
        if res.plan is not None:
            record_plan(self.rec, self.arm_frames, self._plan_ns or t, res.plan)


def _outcome(value: str):
    from harvest.cycle import Outcome

    try:
        return Outcome(value)
    except ValueError:
        return value


def chain(*callbacks: Callable) -> Callable:
    """One ``on_event`` callback that calls each of ``callbacks`` in turn."""

    def call(*args):
        for cb in callbacks:
            cb(*args)

    return call
