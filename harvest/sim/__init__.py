"""Synthetic greenhouse: procedural tomato plants, ray-cast RGB-D frames, exact truth.

Modules: ``geometry`` (mesh primitives), ``plant`` (stems, peduncle and leaf nodes),
``plant_generator`` (``make_plant``: a plant's mesh parts and truth), ``render`` (open3d ray
casting and shading), ``depth_noise`` (L515 / D435 / ideal), ``viewpoints`` (V1..V5 and random
camera poses), ``truth`` (keypoints, visibility, boxes, angles), ``scene`` (``Greenhouse``,
``render_dataset``).
"""
