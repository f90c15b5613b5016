"""``harvest calibrate board|collect|solve|check|export|intrinsics``: camera-to-robot calibration.

The parser and the short steps are here; ``collect`` and ``solve`` live in
:mod:`harvest.commands.calibrate_collect` and :mod:`harvest.commands.calibrate_solve`."""

from __future__ import annotations

import argparse

from harvest.commands.calibrate_collect import collect
from harvest.commands.calibrate_solve import solve

HELP = "camera-to-robot (hand-eye) calibration with a ChArUco board"

DESCRIPTION = """\
Camera-to-robot calibration with a ChArUco board.

  harvest calibrate board --out board.png --dpi 300     print this at 100 % scale
  harvest calibrate board --page a4 --out board.pdf     a whole A4 (or --page letter) page; collect with --board board_page
  harvest calibrate collect --out samples/ --sim        collect samples (simulated arm + synthetic camera)
  harvest calibrate collect --out samples/ --robot-ip 192.168.1.10 [--manual]
  harvest calibrate solve samples/                      -> samples/handeye.yaml + samples/check.png
  harvest calibrate check samples/handeye.yaml samples/ --out check.png
  harvest calibrate intrinsics samples/                 intrinsics from the sample images (solve then uses them)
  harvest calibrate export samples/handeye.yaml --format ros2-static-tf    for ROS (also easy_handeye, easy_handeye2, json)

Eye-in-hand (camera on the wrist) solves X_T_C, the camera in the tool flange frame;
eye-to-hand (fixed camera, board on the flange) solves X_B_C, the camera in the base frame.
Calibrate against the flange: set the controller's TCP offset to zero while collecting.
"""


def register(sub) -> None:
    p = sub.add_parser("calibrate", help=HELP, description=DESCRIPTION,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    cmds = p.add_subparsers(dest="calibrate_command", metavar="STEP")

    b = cmds.add_parser("board", help="write a printable ChArUco board at true scale")
    b.add_argument("--board", default=None, help="board config name in configs/calibration/ or a path "
                   "(default: board, or board_page with --page)")
    b.add_argument("--page", choices=("a4", "letter"), help="lay the board out on a whole A4 or US Letter page "
                   "that prints at 100 %% (the default board with --page is board_page: 7x5 squares of 32 mm)")
    b.add_argument("--out", default="charuco_board.png", help="output .png or .pdf (default charuco_board.png)")
    b.add_argument("--dpi", type=int, default=300, help="printer resolution (default 300)")
    b.set_defaults(func=_board)

    c = cmds.add_parser("collect", help="collect samples (image, TCP pose, joints) into a folder",
                        description="Move the arm through an automatic pose set around its current pose "
                        "(or capture manually in freedrive) and write every sample to --out.")
    c.add_argument("--out", required=True, help="sample folder (must be empty)")
    c.add_argument("--mounting", choices=("eye_in_hand", "eye_to_hand"), default="eye_in_hand")
    c.add_argument("--board", default="board", help="board config (default configs/calibration/board.yaml)")
    c.add_argument("--poses", default=None, help="pose-set config (default configs/calibration/collect.yaml; "
                   "eye-to-hand uses a pivot at the flange)")
    src = c.add_mutually_exclusive_group()
    src.add_argument("--sim", action="store_true", help="simulated arm and synthetic camera images (default)")
    src.add_argument("--robot-ip", help="a real UR controller (with a RealSense camera)")
    c.add_argument("--manual", action="store_true", help="freedrive the arm and press Enter to capture")
    c.add_argument("--camera-serial", help="RealSense serial (default: the first found)")
    c.add_argument("--seed", type=int, default=0, help="random seed of the simulation")
    c.add_argument("--overwrite", action="store_true", help="replace samples already in --out")
    c.set_defaults(func=collect)

    s = cmds.add_parser("solve", help="solve a sample folder: all OpenCV methods, refinement, result file",
                        description="Detect the board in every sample, run every OpenCV hand-eye method, pick "
                        "the best by residual, refine jointly (board-corner reprojection), reject outliers and "
                        "write the result file and a check image.")
    s.add_argument("folder", help="sample folder written by `harvest calibrate collect`")
    s.add_argument("--config", default="solve", help="solve config (default configs/calibration/solve.yaml)")
    s.add_argument("--out", help="result file (default FOLDER/handeye.yaml)")
    s.add_argument("--check-image", help="check image (default FOLDER/check.png)")
    s.add_argument("--robot", default=None, help="robot model to check joints against the TCP poses "
                   "(default: the session's robot, if any)")
    s.add_argument("--intrinsics", default="auto",
                   help="auto (FOLDER/intrinsics.yaml when it is there, else the session's camera), session, or a "
                   "file written by `harvest calibrate intrinsics`")
    s.set_defaults(func=solve)

    k = cmds.add_parser("check", help="draw the base and board frames of a result on a sample image")
    k.add_argument("result", help="result file (handeye.yaml)")
    k.add_argument("folder", help="sample folder")
    k.add_argument("--sample", help="sample name (default: the first)")
    k.add_argument("--out", default="check.png",
                   help="picture to write: the sample image with the base and board frames drawn (default check.png)")
    k.set_defaults(func=_check)

    e = cmds.add_parser("export", help="write a result for ROS: easy_handeye, easy_handeye2, a static-TF launch file, JSON",
                        description="Write a hand-eye result in a format ROS tools load, with ur_description's frames "
                        "(base, tool0) and realsense-ros's camera_color_optical_frame, and say how to publish it.")
    e.add_argument("result", help="result file (handeye.yaml)")
    e.add_argument("--format", required=True, choices=("easy_handeye", "easy_handeye2", "ros2-static-tf", "json"))
    e.add_argument("--out", help="output file (default: the name the tool expects, beside RESULT)")
    e.add_argument("--name", default="harvest_handeye", help="calibration name (file and namespace; default harvest_handeye)")
    e.add_argument("--tf-prefix", default="", help="prefix of the robot's frames (ur_robot_driver's tf_prefix, e.g. ur_)")
    e.add_argument("--camera-name", default="camera", help="realsense-ros camera_name (default camera)")
    e.add_argument("--camera-link-to-optical", nargs=7, metavar=("X", "Y", "Z", "QX", "QY", "QZ", "QW"),
                   help="the driver's camera_link -> camera_color_optical_frame (as `ros2 run tf2_ros tf2_echo "
                   "camera_link camera_color_optical_frame` prints it): export to camera_link instead, so the optical "
                   "frame keeps one parent")
    e.set_defaults(func=_export)

    i = cmds.add_parser("intrinsics", help="camera intrinsics from the ChArUco views of a sample folder")
    i.add_argument("folder", help="sample folder written by `harvest calibrate collect` (its ChArUco views)")
    i.add_argument("--out", help="intrinsics YAML (default FOLDER/intrinsics.yaml)")
    i.set_defaults(func=_intrinsics)
    p.set_defaults(func=lambda _a: p.print_help() or 1)


def _board(args) -> int:
    from calibration.board import PAGES_MM, load_board, write_printable

    name = args.board or ("board_page" if args.page else "board")
    board = load_board(name)
    path = write_printable(board, args.out, args.dpi, page=args.page)
    if args.page:
        w, h = PAGES_MM[args.page]
        where = f"a whole {args.page} page ({w:g} x {h:g} mm)"
    else:
        from calibration.board import printable_image

        h_px, w_px = printable_image(board, args.dpi).shape
        where = f"{w_px / args.dpi * 25.4:.0f} x {h_px / args.dpi * 25.4:.0f} mm (fits neither A4 nor Letter: see --page)"
    print(f"wrote {path}: {board.describe()} on {where}, {args.dpi} dpi. Print at 100 % (no 'fit to page') and check "
          f"that a square measures {board.square_length_m * 1e3:.1f} mm and the scale bar 100 mm.")
    if name != "board":
        print(f"collect with --board {name} so that the samples record this board")
    return 0


def _export(args) -> int:
    from pathlib import Path

    from calibration.export import export_result, parse_tf
    from calibration.result import load_result

    result = load_result(args.result)
    link = parse_tf(args.camera_link_to_optical) if args.camera_link_to_optical else None
    ex = export_result(result, args.format, name=args.name, tf_prefix=args.tf_prefix, camera=args.camera_name,
                       camera_link_to_optical=link)
    out = Path(args.out) if args.out else Path(args.result).parent / ex.filename
    out.write_text(ex.text)
    t = ex.X_parent_child.translation * 1e3
    print(f"wrote {out}: {ex.child} in {ex.parent}, t = [{t[0]:.2f}, {t[1]:.2f}, {t[2]:.2f}] mm")
    print(f"publish it: {ex.publish}")
    return 0

def _check(args) -> int:
    import cv2

    from calibration.detect import BoardDetector
    from calibration.errors import BoardNotFoundError, SampleError
    from calibration.result import draw_check, load_result
    from calibration.samples import load_samples

    result = load_result(args.result)
    ss = load_samples(args.folder)
    if not ss.samples:
        raise SampleError(f"{args.folder} holds no samples")
    sample = ss.samples[0] if not args.sample else next((s for s in ss.samples if s.name == args.sample), None)
    if sample is None:
        raise SampleError(f"no sample {args.sample!r} in {args.folder}; names: {', '.join(s.name for s in ss.samples)}")
    img = sample.image()
    px = ids = None
    try:
        det = BoardDetector(result.board).detect(img)
        px, ids = det.corners_px, det.ids
    except BoardNotFoundError:
        pass
    cv2.imwrite(args.out, draw_check(img, result, sample.X_B_T, px, ids))
    print(f"wrote {args.out} (sample {sample.name})")
    return 0


def _intrinsics(args) -> int:
    from pathlib import Path

    from calibration.intrinsics import INTRINSICS_FILE, calibrate_intrinsics_from_images, write_intrinsics_file
    from calibration.samples import load_samples

    ss = load_samples(args.folder, check_sizes=False)  # new intrinsics for these images, whatever the session says
    res = calibrate_intrinsics_from_images([s.image() for s in ss.samples], ss.session.board)
    out = Path(args.out) if args.out else Path(args.folder) / INTRINSICS_FILE
    write_intrinsics_file(res, out)
    i = res.intrinsics
    print(f"fx {i.fx:.2f} fy {i.fy:.2f} ppx {i.ppx:.2f} ppy {i.ppy:.2f} coeffs {[round(c, 5) for c in i.coeffs]} "
          f"({res.n_views} views, RMS {res.rms_px:.3f} px); wrote {out}"
          + (f" (`harvest calibrate solve {args.folder}` uses it)" if out.parent == Path(args.folder) and
             out.name == INTRINSICS_FILE else ""))
    return 0
