"""Keypoint R-CNN peduncle-node detector (torchvision): configs, model, data, training, inference.

Importing this package is cheap; torch is imported by ``model``, ``data``, ``train`` (with
``ranks``, its torchrun helpers), ``infer`` and ``depth_input`` (depth as a 4th input channel) only. The output value :class:`Detection`
lives in ``detection`` (numpy only).
"""

from perception.detector.detection import Detection

__all__ = ["Detection"]
