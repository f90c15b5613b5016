"""Motion planning: node pose in the base frame -> checked, time-parametrised joint trajectory.

* :mod:`harvest.planning.ik` — closed-form UR IK (8 branches) polished and verified on the
  Pinocchio model, nearest-to-seed, with failure reasons; plain Pinocchio DLS as a baseline.
* :mod:`harvest.planning.cutpose` — cut, pre-cut and retreat poses from N, P, U, D (the entry
  point), built from :mod:`~harvest.planning.cut_geometry` (the keypoints, the blade frame, the
  stems against the blade plane), :mod:`~harvest.planning.cut_search` (the settings, the score,
  the nominal and wide searches) and :mod:`~harvest.planning.cut_tolerance` (the tolerance model).
* :mod:`harvest.planning.trajectory` — Ruckig (Community) joint moves with target velocities,
  straight strokes timed with 1-DoF Ruckig on the arc length, 500 Hz samples.
* :mod:`harvest.planning.checks` — vectorised limit checks on every sample, collision checks
  per segment (conservative advancement, swept volumes for strokes).
* :mod:`harvest.planning.plan` — the whole cut cycle (:class:`~harvest.planning.plan.Planner`);
  its result, :class:`~harvest.planning.cycle_plan.CyclePlan`, in :mod:`~harvest.planning.cycle_plan`.
* :mod:`harvest.planning.workspace` — the scan and drop configurations, synthetic nodes in reach.
* :mod:`harvest.planning.errors` — why a plan could not be made (PlanningError subclasses).
* :mod:`harvest.planning.verdicts` — what the checks found, as values (blockers, kinds of check,
  the cut candidates' records, a cycle's failed check); :mod:`harvest.planning.diagnosis` reads
  them to say what blocks a node.
* :mod:`harvest.planning.plotting` — joint plots and a 3D picture of the arm at the cut.
"""
