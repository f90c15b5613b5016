# Simulated cell: the synthetic greenhouse row, a UR5e on a trolley with a lift, an L515-like
# camera on the flange (eye-in-hand), the in-process SimulatedArm. Nothing real moves.
# Run: harvest run --config configs/cells/sim.yaml
name: sim
camera:
  kind: simulated
  mounting: eye_in_hand
  noise: l515
  image_scale: 0.5          # 640x360 (the detector works at 360 px high anyway)
arm:
  kind: simulated
  model: ur5e
  realtime: false           # as fast as the CPU allows (motion time = the trajectories' duration)
calibration:
  file: sim-calibration.yaml   # the simulated mount (harvest.simworld.write_calibration)
keypoints:
  source: detector          # or ground_truth (the scene's truth: an oracle for benchmarks and tests)
  weights: models/detector_light.pt  # the shipped light model; a run folder works too; local files only
  min_score: 0.5
  confirm_below_score: null  # off. When set (e.g. 0.85), a trusted view scored below it is cut on only once another
                             # trusted view agrees, or a confident one replaces it; else the node is not cut. 0.85 came
                             # from the logged cycles of rows 100-111 and 200-211 (8 of their 9 cuts out of tolerance
                             # came from views scored in [0.50, 0.85)); on rows 300-305, never used to choose anything,
                             # it cut 131 of 147 nodes within tolerance against 134 with it off, and the same one cut
                             # out of tolerance (bench harvest, session 16): off
perception:
  method: improved
  max_residual_mm: 4.0
  min_points: 12
  viewpoints: [V2, V1]      # the paper's best views first; a second view uses the next one
  second_view: true
  max_views: 4
  view_distance_m: 0.5
  view_offset_deg: 45.0
  max_depth_offset_m: 0.2     # a detection this far off the aimed-at depth is another row's node
  max_aim_offset_mm: 30.0     # an estimated N this far from where the scan aimed is another node: never cut (the
                              # simulated row map is exact: 99 % of trusted estimates lie within 15 mm of it; a leaf
                              # node can sit 50 mm from the peduncle node, the neighbours 150-250 mm, the next row 0.65 m)
  max_pick_offset_mm: 80.0    # a detection this far across the image from the aim point is another node: not chosen
  max_out_of_plane_deg: 40.0  # a peduncle slanted further out of the image plane is a poor view of it, unless
  slanted_peduncle_deg: 60.0  # ... up to this far, min_connected_share of its band is depth-connected to N
  min_connected_share: 0.3    #     (an occluder's fit slants away from N's depth: 0-10 % connected)
planning:
  robot: ur5e
  cutter: default
  speed_fraction: 1.0
  floor_z_m: -0.6           # the trolley deck below the base
  cut_distance_mm: 15.0
  drop_deg: [135.0, -120.0, 110.0, 10.0, 90.0, 0.0]   # the crate beside the arm (scan pose turned 45 deg)
  drop_window_mm: [100.0, 100.0, 50.0]   # release anywhere within +-10 cm of it (a 60 x 40 cm crate)
scan:
  kind: sim_row
sim:
  greenhouse_seed: 1
  nodes: 5
  row_distance_m: 0.65
  base_below_node_m: 0.3
log:
  path: logs/sim-cycles.jsonl
