# A real cell: UR5e e-Series through ur_rtde, a RealSense (L515 or D435) on the flange
# (eye-in-hand), the Keypoint R-CNN. Edit host, calibration file, weights and scan poses.
# Check it offline first: harvest dry-run RECORDING --calibration samples/handeye.yaml
# Run: harvest run --config configs/cells/ur5e-realsense.yaml
name: ur5e-realsense
camera:
  kind: realsense
  mounting: eye_in_hand
  serial: null              # null: the first camera found
  record_to: null           # e.g. recordings/today: every capture saved in our dataset format
arm:
  kind: ur_rtde
  model: ur5e
  host: 192.168.1.10        # the controller; the TCP offset must not matter (flange from joints)
calibration:
  file: samples/handeye.yaml   # written by `harvest calibrate solve samples` (relative: the working folder)
keypoints:
  source: detector
  weights: models/detector_light.pt   # trained on synthetic scenes only: train on your own images (harvest train)
  min_score: 0.5
perception:
  method: improved
  max_residual_mm: 4.0
  min_points: 12
  viewpoints: [V2, V1]
  second_view: true
  max_views: 3
  view_distance_m: 0.5
  view_offset_deg: 45.0
  max_depth_offset_m: 0.2     # a detection this far off the aimed-at depth is another row's node
  max_aim_offset_mm: 300.0    # an estimated N this far from the aim point is another row's node: never cut
  max_pick_offset_mm: 80.0    # a detection this far across the image from the aim point is another node: not chosen
  max_out_of_plane_deg: 40.0  # a peduncle slanted further out of the image plane is a poor view of it, unless
  slanted_peduncle_deg: 60.0  # ... up to this far, min_connected_share of its band is depth-connected to N
  min_connected_share: 0.3    #     (an occluder's fit slants away from N's depth: 0-10 % connected)
planning:
  robot: ur5e
  cutter: default
  speed_fraction: 0.5       # start slow on a real arm
  floor_z_m: -0.3
  cut_distance_mm: 15.0
  drop_deg: [180.0, -120.0, 110.0, 10.0, 90.0, 0.0]
  home_deg: [90.0, -120.0, 110.0, 10.0, 90.0, 0.0]
scan:
  kind: joints
  poses_deg:                # one scan configuration per target, e.g. taught with freedrive
    - [90.0, -120.0, 110.0, 10.0, 90.0, 0.0]
    - [75.0, -115.0, 105.0, 10.0, 90.0, 0.0]
log:
  path: logs/ur5e-cycles.jsonl
