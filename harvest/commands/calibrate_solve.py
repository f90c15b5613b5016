"""``harvest calibrate solve``: a sample folder solved into a result file and a check image, with
the table of every method, the refinement's residuals, uncertainty and rejections."""

from __future__ import annotations


def _fk_for(name):
    if not name:
        return None
    try:
        from harvest.robot import RobotModel
    except ImportError:
        return None
    model = RobotModel.load(name)
    return model.fk_flange


def solve(args) -> int:
    from pathlib import Path

    import cv2
    import numpy as np

    from calibration.result import as_result, build_result, draw_check, save_result
    from calibration.samples import read_session
    from calibration.solve import load_solve_config, solve_folder

    folder = Path(args.folder)
    config = load_solve_config(args.config)
    session = read_session(folder)
    fk = _fk_for(args.robot or session.robot)
    outcome, sample_set = solve_folder(folder, config, fk=fk, progress=True, intrinsics=args.intrinsics)
    print(f"intrinsics: {outcome.intrinsics_source}")
    result_file = build_result(outcome, sample_set.intrinsics, sample_set.session.board,
                               sample_set.session.camera_name, n_total=len(sample_set))
    out = Path(args.out) if args.out else folder / "handeye.yaml"
    save_result(result_file, out)
    _print_outcome(outcome, result_file)
    # check image on the first used sample
    result = as_result(result_file)
    used = outcome.refined.used if outcome.refined else range(len(outcome.observations))
    o = outcome.observations[list(used)[0]]
    sample = next(s for s in sample_set.samples if s.name == o.name)
    ids = _ids_of(sample_set.session.board, o.points_G)
    img = draw_check(sample.image(), result, sample.X_B_T, o.corners_px, ids)
    check = Path(args.check_image) if args.check_image else folder / "check.png"
    cv2.imwrite(str(check), img)
    print(f"wrote {out} and {check}")
    truth_path = folder / "truth.yaml"
    if truth_path.exists():  # simulated collection: compare with the ground truth
        import yaml

        from harvest_core.transforms import Transform

        truth = Transform.from_dict(yaml.safe_load(truth_path.read_text())["X_camera"])
        dt, dr = outcome.X_camera.distance_to(truth)
        print(f"simulation ground truth: error {dt * 1e3:.3f} mm, {np.rad2deg(dr):.4f} deg")
    return 0


def _ids_of(board, points_G):
    import numpy as np

    if points_G is None:
        return None
    c = board.corners_G()
    return np.array([int(np.argmin(np.linalg.norm(c - p, axis=1))) for p in points_G])


def _print_outcome(outcome, rf) -> None:
    from harvest.bench.common import Table

    for w in outcome.warnings:
        print(f"warning: {w}")
    t = Table(f"hand-eye methods ({outcome.mounting}, {len(outcome.observations)} samples), best first",
              ["method", "rms mm", "rms deg", "score mm", "note"])
    for s in outcome.initial:
        t.add(s.method, s.rms_mm, s.rms_deg, s.score_mm, "start of the refinement" if s is outcome.initial[0] else "")
    for method, why in outcome.failed:
        t.add(method, float("nan"), float("nan"), float("nan"), f"could not run: {why}")
    print(t.render())
    r = outcome.refined
    print()
    name = rf.camera_pose_name
    X = outcome.X_camera
    print(f"{name} ({rf.method}, from {rf.initial_method}): t = {[round(float(v) * 1e3, 2) for v in X.translation]} mm, "
          f"rotvec = {[round(float(v), 5) for v in X.as_rotvec()]} rad")
    if r is not None:
        print(f"  residuals: {r.rms_mm:.3f} mm, {r.rms_deg:.4f} deg RMS"
              + (f", corner reprojection {r.rms_px:.3f} px RMS" if r.rms_px is not None else ""))
        print(f"  1-sigma: translation {[round(float(v), 3) for v in r.std_translation_mm]} mm, "
              f"rotation {[round(float(v), 4) for v in r.std_rotation_deg]} deg")
        print(f"  how: {r.uncertainty_note}")
        if r.heldout is not None:
            print(f"  held-out check: {r.heldout.note}")
        for rej in r.rejected:
            print(f"  rejected {rej.name}: {rej.reason}")
    for name_, why in outcome.skipped:
        print(f"  skipped {name_}: {why}")
