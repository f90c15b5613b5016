"""Perception: pixels and depth -> peduncle-node pose in the camera frame.

Knows nothing of robots. Modules: ``dataset`` (the on-disk format), ``dataset_import``
(reading other tools' exports), ``pose3d`` (the paper's 3D stage and the improved one, in
``pose3d_improved``; the pose, its parameters and errors in ``node_pose``),
``node_axes`` (a node's directions from its 3D keypoints), ``detector`` (Keypoint R-CNN).
Here: the names every module shares (the keypoints, the COCO category of a node).
"""

KEYPOINT_NAMES: tuple[str, ...] = ("U", "N", "D", "P")
"""Peduncle-node keypoints, in this order everywhere: U stem above the node, N the node,
D stem below, P on the peduncle where it starts to bend."""

CATEGORY_NAME = "peduncle_node"
SKELETON: tuple[tuple[int, int], ...] = ((1, 2), (2, 3), (2, 4))
"""COCO skeleton (1-based): U-N, N-D, N-P."""

ANNOTATIONS_FILE = "annotations.json"
"""the COCO keypoints file of a dataset folder (:mod:`perception.dataset`)"""


def coco_categories() -> list[dict]:
    """The COCO ``categories`` list of a dataset: the one peduncle-node category."""
    return [{"id": 1, "name": CATEGORY_NAME, "supercategory": "plant",
             "keypoints": list(KEYPOINT_NAMES), "skeleton": [list(s) for s in SKELETON]}]
