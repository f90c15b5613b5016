"""The harvest cycle: a state machine with named states and outcomes, every transition logged.

Per scan target (a scan configuration; in the simulator also the trolley stop)::

    MOVE_TO_SCAN -> CAPTURE -> DETECT -> LIFT_3D -> TO_BASE [-> SECOND_VIEW -> CAPTURE ...]
      -> PLAN (cut pose + IK + trajectory + checks) -> APPROACH (joint move + cut stroke)
      -> CUT (cutter output on, dwell) -> RETREAT -> DROP (cutter output off) -> DONE

The parts, each deciding one kind of thing:

* :mod:`~harvest.cycle.outcomes` — the states, the outcomes (codes) and how a cycle ends;
* :mod:`~harvest.cycle.keypoints` — where detections come from (detector, ground truth);
* :mod:`~harvest.cycle.perceive` — which detection is the node, its 3D estimate in the base
  frame ``X_B_C = X_B_T(q at capture) @ X_T_C`` (eye-in-hand) or ``X_B_C`` (eye-to-hand),
  or why there is none (:class:`~harvest.cycle.outcomes.ViewFailure`);
* :mod:`~harvest.cycle.trust` — whether an estimate is trusted (:class:`~harvest.cycle.trust.Doubt`
  codes with sentences): confidence, fit residual, depth support, aim, plausibility, occluders;
* :mod:`~harvest.cycle.view_policy` — which view next while it is not: the next preferred
  viewpoint (``perception.viewpoints``, default V2 then V1, the paper's best) around the
  estimated node, then the first view swung 20 and 35 deg either way about it, and first,
  for a peduncle out of the image plane, the square-on view (the paper's section 4.2); up to
  ``perception.max_views`` in all; the best trusted estimate is used, else the node is
  skipped (LOW_QUALITY);
* :mod:`~harvest.cycle.retries` — planning on the estimate: the collision model of the stem
  and truss is the estimate, so on COLLISION or PLANNING_FAILED the other trusted views'
  estimates are planned on, then more views are taken while ``max_views`` allows;
* :mod:`~harvest.cycle.execution` — streaming the plan, and the safe retreat;
* :mod:`~harvest.cycle.machine` — :class:`HarvestCycle`, the order of it all.

Failures: after a perception or planning failure (nothing was sent toward the plant) the arm
retreats from the scan pose to home (SAFE_RETREAT) and the run goes on with the next node.
Arm faults (protective stop, emergency stop, lost connection) stop the arm (``stop()``,
where the controller still answers) and end the run with the reason; other arm errors
during a motion (refused, timeout) stop the arm, back it out along the cut stroke and home
(SAFE_RETREAT) and go on when the arm is ready again (after one reconnect), else end the
run. Ctrl-C (or SIGTERM) stops the arm and ends the run (INTERRUPTED). A view whose frame has no depth
fails that view (the next one is tried); two scan views in a row without depth, and no capture
with depth between, end the run (CAMERA_ERROR: the depth stream, not the view).

Every cycle appends one JSON line to the cycle log (:class:`harvest.cyclelog.CycleLog`,
flushed and fsynced): inputs, detections, poses, plan summary, timings, transitions,
outcome, error; each view with its codes (``failure``, ``doubts``) beside its sentences.
The run adds a ``run_start`` and a ``run_end`` line.
"""

from harvest.cycle.keypoints import Candidate, DetectorKeypoints, GroundTruthKeypoints
from harvest.cycle.machine import HarvestCycle
from harvest.cycle.outcomes import RETREAT_AFTER, CycleAborted, Outcome, State, ViewFailure, summarize
from harvest.cycle.perceive import choose, depth_gate, perceive, pick_gate
from harvest.cycle.records import CycleResult, View
from harvest.cycle.trust import (
                                 Doubt,
                                 Finding,
                                 TrustVerdict,
                                 depth_consistency,
                                 depth_support,
                                 fit_residual_m,
                                 peduncle_connected,
                                 plausibility,
                                 views_agree,
)
from harvest.cycle.view_policy import nominal_node, placed_node, square_on_yaw

__all__ = ["RETREAT_AFTER", "Candidate", "CycleAborted", "CycleResult", "DetectorKeypoints", "Doubt", "Finding",
           "GroundTruthKeypoints", "HarvestCycle", "Outcome", "State", "TrustVerdict", "View", "ViewFailure",
           "choose", "depth_consistency", "depth_gate", "depth_support", "fit_residual_m", "nominal_node",
           "peduncle_connected", "perceive", "pick_gate", "placed_node", "plausibility", "square_on_yaw",
           "summarize", "views_agree"]
