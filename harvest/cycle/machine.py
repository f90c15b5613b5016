"""The state machine: one cycle per scan target, every transition logged, every end an outcome.

Decides the order of things and which outcome a cycle has: it moves to the scan pose,
looks (:func:`harvest.cycle.perceive.perceive`), takes more views while the view policy
(:mod:`harvest.cycle.view_policy`) has some and the estimate is not trusted
(:mod:`harvest.cycle.trust`), plans with retries (:mod:`harvest.cycle.retries`), executes
(:mod:`harvest.cycle.execution`), and maps every exception to an
:class:`~harvest.cycle.outcomes.Outcome` by its type: after a perception or planning
failure the arm goes home (SAFE_RETREAT) and the run goes on; arm faults stop the arm and
end the run, other arm errors back it out and go on once the arm is ready again.
"""

from __future__ import annotations

import time
import traceback
from collections.abc import Callable

import numpy as np

from harvest.camera.interface import CameraError, NoDepthFrameError
from harvest.cycle.execution import Motion
from harvest.cycle.keypoints import describe_source
from harvest.cycle.outcomes import (
    RETREAT_AFTER,
    CycleAborted,
    Outcome,
    State,
    ViewFailure,
    arm_outcome,
    view_failure_outcome,
)
from harvest.cycle.perceive import fail, perceive
from harvest.cycle.records import CycleResult, View
from harvest.cycle.retries import PlanAttempt, Retries, plan_on, plan_starts
from harvest.cycle.view_policy import NextView, ViewSearch, camera_poses, scan_aim, view_options
from harvest_core.errors import ArmError, HarvestError
from harvest_core.signals import stop_name

SCANS_WITHOUT_DEPTH = 2
"""scan views in a row without depth (and no capture with depth between) that end the run as a
camera fault; one alone is a blocked view (a leaf against the lens) and only fails that view"""


class HarvestCycle:
    """Runs cycles on a :class:`harvest.cell.Cell`.

    ``on_event(index, total, target_name, state_or_outcome, text)`` is called on every
    transition and at the end of every cycle (the CLI prints a live progress line).
    """

    def __init__(self, cell, log=None, on_event: Callable | None = None, keep_frames: bool = False):
        self.cell = cell
        self.log = log
        self.on_event = on_event or (lambda *a: None)
        self.keep_frames = keep_frames
        self.results: list[CycleResult] = []
        self.motion = Motion(cell)
        self.dt = self.motion.dt
        self._q_next = None
        """where the arm goes after the current cycle's drop (the next scan pose, else home)"""
        self._scans_without_depth = 0
        """scan views in a row that delivered no depth (none with depth since)"""
        self._stopped_by = ""
        """what interrupted the run: "Ctrl-C" or "SIGTERM" (:func:`harvest_core.signals.stop_name`)"""

    # -------------------------------------------------------------- run
    def run(self, targets=None) -> list[CycleResult]:
        """Connect, move home, run one cycle per target, stop; returns the results.

        Raises :class:`CycleAborted` when an arm fault, Ctrl-C or SIGTERM ended the run (after the
        arm was stopped and the log written)."""
        cell, motion = self.cell, self.motion
        targets = cell.targets if targets is None else targets
        arm = cell.arm
        self._log({"kind": "run_start", "cell": cell.config.name, "config": cell.config.model_dump(mode="json"),
                   "targets": len(targets), "keypoints": cell.keypoints.name,
                   "keypoint_source": describe_source(cell.keypoints),
                   "calibration": {"mounting": cell.calibration.mounting, "X_camera": cell.calibration.X_camera,
                                   "method": cell.calibration.method, "date": cell.calibration.date},
                   "q_drop_deg": np.degrees(cell.q_drop), "q_home_deg": np.degrees(cell.q_home)})
        aborted: CycleAborted | None = None
        try:
            try:
                arm.connect()
            except ArmError:  # a controller still starting its script: one more try
                time.sleep(1.0)
                arm.connect()
            motion.stream_to("home", cell.q_home)
            for i, target in enumerate(targets):
                # where the arm goes after this cycle's drop: the next scan pose, else home
                later = [t.q_scan for t in targets[i + 1:i + 2] if t.q_scan is not None]
                self._q_next = np.asarray(later[0], float) if later else cell.q_home
                res = self.run_target(i, len(targets), target)
                if res.outcome.ends_run:
                    aborted = CycleAborted(res.message, res.outcome, self._stopped_by)
                    break
                if res.outcome == Outcome.ARM_ERROR and not motion.ready_again():
                    aborted = CycleAborted(f"{res.message}; the arm is not ready again after a reconnect: "
                                           "check the controller (teach pendant), then start again", Outcome.ARM_ERROR)
                    break
            else:
                motion.stream_to("home", cell.q_home)
        except KeyboardInterrupt as exc:
            motion.stop_arm()
            by = stop_name(exc)
            aborted = CycleAborted(f"stopped by {by}: the arm was stopped", Outcome.INTERRUPTED, by)
        except ArmError as exc:  # outside a cycle (connect, the move home)
            motion.stop_arm()
            aborted = CycleAborted(f"arm error outside a cycle: {exc}", arm_outcome(exc))
        finally:
            counts: dict[str, int] = {}
            for r in self.results:
                counts[r.outcome.value] = counts.get(r.outcome.value, 0) + 1
            self._log({"kind": "run_end", "cycles": len(self.results), "outcomes": counts,
                       "aborted": aborted.outcome.value if aborted else None,
                       "message": str(aborted) if aborted else "completed"})
            try:
                arm.disconnect()
            except HarvestError:
                pass
        if aborted is not None:
            raise aborted
        return self.results

    # -------------------------------------------------------------- one target
    def run_target(self, index: int, total: int, target) -> CycleResult:
        t0 = time.perf_counter()
        transitions: list = []
        timings = {"capture_ms": 0.0, "detect_ms": 0.0, "pose3d_ms": 0.0, "plan_ms": 0.0, "motion_s": 0.0,
                   "scan_motion_s": 0.0, "cycle_motion_s": 0.0, "retreat_motion_s": 0.0}
        views: list[View] = []
        ctx = {"state": State.START, "plan": None, "in_plant": False, "plan_failure": None}

        def enter(state: State, text: str = "") -> None:
            ctx["state"] = state
            transitions.append({"state": state.value, "t_s": round(time.perf_counter() - t0, 4), "text": text})
            self.on_event(index, total, target.name, state.value, text)

        outcome, message = Outcome.HARVESTED, ""
        try:
            outcome, message = self._cycle(target, enter, views, timings, ctx)
            if outcome in RETREAT_AFTER:
                # nothing was cut: the arm leaves the plant, tucked at home, before the trolley moves on
                enter(State.SAFE_RETREAT, f"{outcome.value}: to home")
                timings["retreat_motion_s"] = self.motion.stream_to("safe_retreat", self.cell.q_home)
        except KeyboardInterrupt as exc:
            self._stopped_by = stop_name(exc)
            enter(State.STOPPED, self._stopped_by)
            self.motion.stop_arm()
            outcome, message = Outcome.INTERRUPTED, f"stopped by {self._stopped_by}: the arm was stopped"
        except ArmError as exc:
            oc = arm_outcome(exc)
            during = ctx["state"].value
            if oc.ends_run:
                enter(State.STOPPED, str(exc))
                self.motion.stop_arm()
                outcome, message = oc, f"{oc.value.replace('_', ' ')} during {during}: {exc}; the arm is stopped"
            else:
                enter(State.SAFE_RETREAT, str(exc))
                note = self.motion.safe_retreat(ctx)
                outcome, message = Outcome.ARM_ERROR, f"arm error during {during}: {exc}; {note}"
        except CameraError as exc:
            enter(State.STOPPED, str(exc))  # the arm stands at a scan pose
            self.motion.stop_arm()
            outcome, message = Outcome.CAMERA_ERROR, f"camera error: {exc}"
        except HarvestError as exc:
            from harvest.planning.verdicts import failure_of

            outcome, message = Outcome.PLANNING_FAILED, f"{type(exc).__name__}: {exc}"
            ctx["plan_failure"] = failure_of(exc)
        except Exception as exc:  # noqa: BLE001 - a bug must still stop the arm and be logged
            enter(State.STOPPED, repr(exc))
            self.motion.stop_arm()
            outcome = Outcome.ARM_ERROR
            message = f"internal error ({type(exc).__name__}: {exc}); the arm was stopped\n{traceback.format_exc()}"
            self._finish(index, target, outcome, message, views, ctx["plan"], timings, transitions, t0,
                         ctx["plan_failure"])
            raise
        if outcome not in (Outcome.HARVESTED, Outcome.PLANNED) and not outcome.ends_run:
            enter(State.DONE, message)
        elif outcome in (Outcome.HARVESTED, Outcome.PLANNED):
            enter(State.DONE, outcome.value)
        return self._finish(index, target, outcome, message, views, ctx["plan"], timings, transitions, t0,
                            ctx["plan_failure"])

    def _finish(self, index, target, outcome, message, views, plan, timings, transitions, t0,
                failure=None) -> CycleResult:
        cell = self.cell
        timings["wall_s"] = time.perf_counter() - t0
        timings["motion_s"] = timings["scan_motion_s"] + timings["cycle_motion_s"]
        timings["perception_ms"] = timings["capture_ms"] + timings["detect_ms"]
        record = {"kind": "cycle", "index": index, "target": {
            "name": target.name, "viewpoint": target.viewpoint, "node_id": target.node_id, "note": target.note,
            "q_scan_deg": np.degrees(target.q_scan) if target.q_scan is not None else None,
            "X_W_B": target.X_W_B}, "keypoints": cell.keypoints.name,
            "views": [v.summary() for v in views], "outcome": outcome.value, "error": message,
            "failure": failure.to_dict() if failure is not None else None,
            "timings": timings, "transitions": transitions,
            "planning": {"robot": cell.config.planning.robot, "cutter": cell.config.planning.cutter,
                         "speed_fraction": cell.config.planning.speed_fraction,
                         "floor_z_m": cell.config.planning.floor_z_m,
                         "cut_distance_mm": cell.config.planning.cut_distance_mm,
                         "q_drop_deg": np.degrees(cell.q_drop),
                         "drop_window_mm": list(cell.config.planning.drop_window_mm),
                         "q_next_deg": None if self._q_next is None else np.degrees(self._q_next)}}
        if plan is not None:
            record["plan"] = plan.to_dict()
        if not self.keep_frames:
            for v in views:
                v.frame = None
        res = CycleResult(index, target, outcome, message, views, plan, timings, transitions, record, failure)
        self.results.append(res)
        self._log(record)
        self.on_event(index, -1, target.name, outcome.value, message)
        return res

    def _cycle(self, target, enter, views, timings, ctx) -> tuple[Outcome, str]:
        cell = self.cell
        pcfg = cell.config.perception
        if target.q_scan is None:
            enter(State.MOVE_TO_SCAN, "no scan pose")
            return Outcome.NO_SCAN_POSE, f"{target.name}: {target.note or 'no reachable scan pose'}"
        if cell.world is not None and target.X_W_B is not None:
            cell.world.set_station(target.X_W_B)  # the trolley moves (arm at home or drop)
        enter(State.MOVE_TO_SCAN, target.viewpoint)
        timings["scan_motion_s"] += self.motion.stream_to("to_scan", target.q_scan)
        view = self._look(target.viewpoint, None, enter, timings)
        views.append(view)
        # every view's estimate is checked against where the scan aimed (the row map), not
        # against the previous view's estimate: a wrong first estimate must not lead the
        # second views, step by step, away from the node
        search = ViewSearch(view, scan_aim(view, pcfg.view_distance_m) if self._scan_aimed() else None,
                            confirmed=not pcfg.confirm_view,
                            confirm_below=getattr(cell.keypoints, "confirm_below_score", None))
        if cell.calibration.mounting != "eye_in_hand":
            search.options = []
            if not view.quality_ok or not search.confirmed:
                search.skipped.append("a fixed camera has one view")
        # more views while the estimate is not trusted (or not confirmed)
        self._search_views(search, target, views, enter, timings,
                           lambda: not search.best.quality_ok or not search.confirmed)
        best = search.best
        if search.skipped and not best.quality_ok:
            best.quality_reason += "; other views: " + ", ".join(search.skipped)
        if best.quality_ok and not search.confirmed:
            what = (f"{len(search.trusted)} trusted views disagree" if len(search.trusted) > 1
                    else "no second view confirmed it" + (f" ({', '.join(search.skipped)})" if search.skipped else ""))
            rule = "perception.confirm_view" if pcfg.confirm_view else (
                f"keypoints.confirm_below_score: confidence {best.chosen.score:.3f} < {search.confirm_below:g}")
            return Outcome.LOW_QUALITY, f"{rule}: {what}"
        if best.points_B is None:
            return view_failure_outcome(best.failure), best.error or "no node"
        if not best.quality_ok:
            return Outcome.LOW_QUALITY, f"perception not trusted after {len(views)} view(s): {best.quality_reason}"
        # a cut planned on one estimate can collide with the stem or truss as that estimate
        # places them, while another view's estimate of the same node plans cleanly: on a
        # collision or planning failure the other trusted views are planned on, then (while
        # views remain) more views are taken
        retries = Retries([best])
        attempt = self._plan(best, views, enter, timings)
        while attempt.outcome is not None:
            failure = retries.failure(attempt.reason)
            if not retries.allowed(attempt.outcome, pcfg):
                ctx["plan_failure"] = attempt.failure
                return attempt.outcome, failure
            if retries.unplanned(search.trusted, pcfg) is None and pcfg.second_view:
                self._search_views(search, target, views, enter, timings,
                                   lambda: retries.unplanned(search.trusted, pcfg) is None)
            best = retries.unplanned(search.trusted, pcfg)
            if best is None:
                ctx["plan_failure"] = attempt.failure
                left = [v for v in search.trusted if v not in retries.planned]
                if left:
                    failure += (f"; {len(left)} other trusted estimate(s) not planned on: no other view agreed "
                                "with them")
                return attempt.outcome, failure
            enter(State.PLAN, f"again on the {best.viewpoint} view's estimate: {attempt.reason}")
            retries.planned.append(best)
            attempt = self._plan(best, views, enter, timings)
        if attempt.from_view:
            enter(State.MOVE_TO_SCAN, f"back to the {attempt.from_view} view's pose: no cut cycle from here")
            timings["scan_motion_s"] += self.motion.stream_to("back_to_view", attempt.q_start)
        ctx["plan"] = attempt.plan
        return self.motion.execute(attempt.plan, enter, timings, ctx)

    def _search_views(self, search: ViewSearch, target, views: list, enter, timings, wanted: Callable) -> None:
        """Take more views while ``wanted()`` and options and ``perception.max_views`` remain,
        in the order of the view policy (:meth:`ViewSearch.next_view`), skipping the ones the
        arm cannot reach; updates ``search``."""
        pcfg = self.cell.config.perception
        if search.options is None:
            search.options = view_options(pcfg.viewpoints, target.viewpoint)
        while pcfg.second_view and wanted() and search.options and len(views) < pcfg.max_views:
            nxt = search.next_view(views, pcfg)
            q2 = self._view_joints(nxt)
            if q2 is None:
                search.skipped.append(f"{nxt.label} not reachable")
                continue
            enter(State.SECOND_VIEW, f"{nxt.label}: {nxt.because}")
            timings["scan_motion_s"] += self.motion.stream_to("second_view", q2)
            v2 = self._look(target.viewpoint if nxt.swung else nxt.option, nxt.centre_B, enter, timings,
                            search.origin_B)
            views.append(v2)
            search.record(v2, pcfg)
        if wanted() and search.options:  # views were left that were not taken: say why
            search.skipped.append("perception.second_view is off" if not pcfg.second_view
                                  else f"perception.max_views ({pcfg.max_views}) reached")

    def _view_joints(self, nxt: NextView):
        """Joints for the view ``nxt`` (the first of its camera poses the arm reaches from where
        it stands), or None; a fixed camera has one view."""
        from harvest.planning.camera_ik import camera_ik

        cell = self.cell
        if cell.calibration.mounting != "eye_in_hand":
            return None
        q_now = cell.arm.joint_positions()
        for X_B_C in camera_poses(nxt, cell.config.perception):
            q = camera_ik(cell.planner.solver, X_B_C, cell.calibration.X_T_C, q_now)
            if q is not None:
                return q
        return None

    def _plan(self, best: View, views: list, enter, timings) -> PlanAttempt:
        """Plan the cut cycle on ``best``'s estimate, from where the arm stands or the poses it
        looked from before (:func:`harvest.cycle.retries.plan_starts`)."""
        cell = self.cell
        q_now = cell.arm.joint_positions()
        enter(State.PLAN)
        starts = plan_starts(q_now, views)
        t = time.perf_counter()
        try:
            return plan_on(cell.planner, best, starts, cell.q_drop, self._q_next)
        finally:
            timings["plan_ms"] += (time.perf_counter() - t) * 1e3

    # -------------------------------------------------------------- perception
    def _scan_aimed(self) -> bool:
        """Whether the scan pose aims the camera on the arm at the node (``sim_row``), from
        ``perception.view_distance_m``."""
        return self.cell.config.scan.kind == "sim_row" and self.cell.calibration.mounting == "eye_in_hand"

    def _look(self, viewpoint: str, expect_B, enter, timings, origin_B=None) -> View:
        cell = self.cell
        arm, camera = cell.arm, cell.camera
        enter(State.CAPTURE, viewpoint)
        q = arm.joint_positions()
        X_B_T = cell.robot.fk_flange(q)
        X_B_C = cell.calibration.camera_in_base(X_B_T)
        if hasattr(camera, "extra_source"):
            camera.extra_source = lambda: {"q_deg": np.degrees(q).tolist(), "X_B_T": X_B_T.to_dict(),
                                           "viewpoint": viewpoint}
        t = time.perf_counter()
        try:
            frame = camera.capture()
        except NoDepthFrameError as exc:
            # a view from a new place may see nothing in range (a leaf against the lens, the
            # aisle): this view fails and the next one is tried, the scan view's too. A camera
            # that has lost its depth stream ends the run at the second scan view in a row
            # without depth (no capture with depth between)
            if expect_B is None:
                self._scans_without_depth += 1
                if self._scans_without_depth >= SCANS_WITHOUT_DEPTH:
                    raise NoDepthFrameError(f"{self._scans_without_depth} scan views in a row without depth, and "
                                            f"none with depth between: {exc}") from exc
            timings["capture_ms"] += (time.perf_counter() - t) * 1e3
            view = fail(View(viewpoint, q, X_B_T, X_B_C, None), ViewFailure.NO_DEPTH_FRAME,
                        f"no depth in this view: {exc}")
            enter(State.DETECT, view.error)
            return view
        timings["capture_ms"] += (time.perf_counter() - t) * 1e3
        self._scans_without_depth = 0
        view = View(viewpoint, q, X_B_T, X_B_C, frame)
        perceive(view, cell.keypoints, camera, cell.config.perception, expect_B, timings, enter,
                 aim_depth_m=cell.config.perception.view_distance_m if self._scan_aimed() else None,
                 origin_B=origin_B)
        return view

    def _log(self, record: dict) -> None:
        if self.log is not None:
            self.log.write(record)
