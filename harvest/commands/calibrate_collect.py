"""``harvest calibrate collect``: samples (image, TCP pose, joints) from the simulated arm and a
synthetic camera, or from a real UR arm and RealSense camera, automatic or in freedrive."""

from __future__ import annotations


def _pose_config(args, mounting: str):
    from calibration.collect import PoseSetConfig
    from harvest_core.config import load_config

    if args.poses:
        return load_config(PoseSetConfig, args.poses, "calibration")
    cfg = load_config(PoseSetConfig, "collect", "calibration")
    if mounting == "eye_to_hand":
        cfg = cfg.model_copy(update={"pivot_in_tcp_m": (0.0, 0.0, 0.01)})
    return cfg


def collect(args) -> int:
    import numpy as np

    from calibration.board import load_board
    from calibration.collect import (
        CallbackRobot,
        collect_automatic,
        detector_check,
        generate_pose_set,
    )
    from calibration.samples import SampleWriter, SessionConfig
    from harvest_core.errors import InputError

    board = load_board(args.board)
    poses_cfg = _pose_config(args, args.mounting)
    if args.robot_ip:
        return _collect_real(args, board, poses_cfg)
    if args.manual:
        raise InputError("--manual needs a real arm (--robot-ip); the simulation collects automatically")
    from calibration.synthetic import make_rig
    from harvest.arm.simulated import SimulatedArm
    from harvest.planning.ik import IKSolver
    from harvest_core.camera import CameraIntrinsics

    rng = np.random.default_rng(args.seed)
    arm = SimulatedArm("ur5e")
    arm.connect()
    intr = CameraIntrinsics(1280, 720, 913.7, 913.9, 639.4, 361.2)
    X0 = arm.tcp_pose()
    rig = make_rig(args.mounting, X0, board, intr, rng)
    session = SessionConfig(mounting=args.mounting, camera_name="synthetic L515-like 1280x720",
                            intrinsics=intr.to_dict(), board=board, robot="ur5e")
    writer = SampleWriter(args.out, session, overwrite=args.overwrite)
    ik = IKSolver(arm.model)

    def reachable(X):
        try:
            ik.solve(X, arm.joint_positions())
            return True
        except Exception as exc:  # PlanningError subclasses
            from harvest_core.errors import PlanningError

            if isinstance(exc, PlanningError):
                return False
            raise

    # joint moves to the IK solution nearest the current joints (no straight-line path needed)
    robot = CallbackRobot(lambda X: arm.move_j(ik.solve(X, arm.joint_positions()).q), arm.tcp_pose,
                          arm.joint_positions)
    report = collect_automatic(generate_pose_set(X0, poses_cfg), robot, lambda: rig.render(arm.tcp_pose()),
                               writer, reachable, detector_check(board), return_to=X0)
    _print_report(report, args.out)
    truth = {"mounting": args.mounting, "X_camera": rig.X_camera.to_dict(), "X_board": rig.X_board.to_dict(),
             "note": "ground truth of the simulation (not read by solve)"}
    from pathlib import Path

    import yaml

    (Path(args.out) / "truth.yaml").write_text(yaml.safe_dump(truth, sort_keys=False))
    return 0


def _collect_real(args, board, poses_cfg) -> int:
    import cv2

    from calibration.collect import CallbackRobot, collect_automatic, collect_manual, detector_check, generate_pose_set
    from calibration.samples import SampleWriter, SessionConfig
    from harvest_core.errors import DependencyError

    try:
        import rtde_control  # noqa: F401  (the client the arm runs in its own process)

        from harvest.arm.isolated import IsolatedURArm
    except ImportError as exc:
        raise DependencyError(f"the real-UR arm driver is not available ({exc}); use --sim") from None
    from harvest.camera.realsense import RealSenseCamera
    from harvest_core.transforms import Transform

    # calibrate against the flange: zero TCP offset on the controller while collecting
    arm = IsolatedURArm(args.robot_ip, tcp_offset=Transform())
    arm.connect()
    cam = RealSenseCamera(serial=args.camera_serial)
    cam.start()
    try:
        intr = cam.intrinsics
        intr = intr() if callable(intr) else intr
        session = SessionConfig(mounting=args.mounting, camera_name=f"RealSense {args.camera_serial or ''}".strip(),
                                intrinsics=intr.to_dict(), board=board, robot="ur5e")
        writer = SampleWriter(args.out, session, overwrite=args.overwrite)

        def capture():
            return cv2.cvtColor(cam.capture().color, cv2.COLOR_RGB2BGR)

        from harvest.planning.ik import IKSolver
        from harvest.robot import RobotModel

        ik = IKSolver(RobotModel.load("ur5e"))
        robot = CallbackRobot(lambda X: arm.move_j(ik.solve(X, arm.joint_positions()).q, speed=0.3, acc=0.5),
                              arm.tcp_pose, arm.joint_positions)
        if args.manual:
            def wait_key() -> str:
                try:
                    return input()
                except EOFError:  # stdin closed: finish
                    return "q"

            report = collect_manual(robot, capture, writer, wait_key, arm.freedrive, detector_check(board))
        else:

            def reachable(X):
                from harvest_core.errors import PlanningError

                try:
                    ik.solve(X, arm.joint_positions())
                    return True
                except PlanningError:
                    return False

            X0 = arm.tcp_pose()
            report = collect_automatic(generate_pose_set(X0, poses_cfg), robot, capture, writer, reachable,
                                       detector_check(board), return_to=X0)
    finally:
        cam.stop()
        arm.disconnect()
    _print_report(report, args.out)
    return 0


def _print_report(report, out) -> None:
    print(f"captured {len(report.captured)} samples into {out}")
    for i, why in report.skipped:
        print(f"  pose {i} skipped: {why}")
    print(f"next: harvest calibrate solve {out}")
