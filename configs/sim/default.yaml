# Synthetic greenhouse (harvest.sim.scene_config.SceneConfig). Lengths in metres unless the key
# says mm; angles in degrees. `harvest synth --config default` uses this file; other files
# in this folder can change any key (unknown keys are errors). Its plant ranges are the stress
# preset's (stress.yaml: the same scenes); paper.yaml holds plants anchored in measurements.
plants_in_row: 7                 # harvest row (row 0), along +x at y = 0
plant_spacing_m: [0.25, 0.40]
background_rows_m: [0.4, 1.3]    # rows behind the harvest row (each jittered +-0.1 m)
background_plants_per_row: 11
target_rows: [0]                 # rows the camera is aimed at
annotate_rows: null              # rows whose nodes are annotated (null: every row)
annotate_max_distance_m: 1.5     # nodes farther from the camera are not annotated
annotate_min_visible: 2          # datasets: annotate a node when N or this many keypoints are visible
stem_diameter_mm: [9.0, 14.0]
peduncle_diameter_mm: [6.0, 8.0]
alpha_up_deg: [40.0, 150.0]      # angle between peduncle and stem above at N (bounds)
alpha_up_mean_deg: null          # null: uniform over alpha_up_deg; a number: truncated normal
alpha_up_sd_deg: 12.0            #   with this standard deviation
node_bend_deg: [0.0, 0.0]        # stem bend at a truss node, away from the peduncle (0: straight)
peduncle_length_mm: [35.0, 75.0] # N to P (the bend)
truss_spacing_mm: [170.0, 280.0]
leaves_between_trusses: [1, 2]   # leaf nodes drawn between successive trusses
fruits_per_truss: [5, 10]
fruit_radius_mm: [20.0, 35.0]
leaf_stub_share: 0.6             # leaf nodes in the truss zone that are cut stubs
ud_mode: image80                 # image80 (paper: 80 px from N in the image) or fixed3d
ud_image_px: 80.0
ud_fixed_mm: 30.0
shadows: true
pipes: true
