"""Calibration: ChArUco board, camera intrinsics and hand-eye (camera <-> robot). Knows nothing of tomatoes.

Modules, in the order data flows:

- :mod:`calibration.board`: board config (``configs/calibration/board.yaml``), printable image at true scale;
- :mod:`calibration.detect`: ChArUco corners (``cv2.aruco.CharucoDetector``) and board pose ``X_C_G`` by PnP;
- :mod:`calibration.intrinsics`: camera intrinsics from ChArUco views (``cv2.calibrateCamera``);
- :mod:`calibration.samples`: samples on disk (image, TCP pose ``X_B_T``, joints) with consistency checks;
- :mod:`calibration.collect`: automatic pose set around a start pose, or manual capture (callables, no arm code);
- :mod:`calibration.handeye`: every OpenCV method, residuals in mm and deg per sample, best by residual;
- :mod:`calibration.refine`: refinement weighted by noise estimated from the data, outlier tests on the
  image and robot-pose residuals, uncertainty, a held-out check against the starting method; its parts:
  :mod:`calibration.refine_types` (values in and out), :mod:`calibration.discrepancy` (the measurement
  model), :mod:`calibration.noise_fit` (fit and noise levels), :mod:`calibration.heldout`;
- :mod:`calibration.solve`: the chain from a sample folder to a :class:`~calibration.solve.CalibrationOutcome`;
- :mod:`calibration.result`: the YAML result file (validated on load) and the check image;
- :mod:`calibration.export`: the result for ROS tools (easy_handeye, easy_handeye2, a static-TF launch file, JSON);
- :mod:`calibration.render`: rendered board views (lens distortion, blur, noise) with exact ground truth;
- :mod:`calibration.synthetic`: synthetic hand-eye sets, rigs and sample folders with exact ground truth.

Eye-in-hand solves ``X_T_C`` (camera in the flange frame) with the board fixed at ``X_B_G``;
eye-to-hand solves ``X_B_C`` (camera in the base frame) with the board on the flange at ``X_T_G``.
"""
