"""Where a cell looks for its nodes: the scan targets.

Decides nothing; the value a cell's scan section (``scan.kind joints``) or the simulated row
(:meth:`harvest.simworld.SimWorld.scan_targets`) gives the harvest cycle, one per node.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from harvest_core.transforms import Transform


@dataclass
class ScanTarget:
    """Where to look for the next node: a scan configuration, and for the simulated row the
    trolley stop (``X_W_B``) and the node the scan was aimed at (ground truth, for benchmarks)."""

    name: str
    q_scan: np.ndarray | None
    viewpoint: str = "configured"
    X_W_B: Transform | None = None
    node_id: int | None = None
    note: str = ""
    """for people: why the target is where it is (or has no scan pose)"""
    restationed: bool = False
    """moved to another trolley stop for a reachable scan view
    (:func:`harvest.planning.station.restation_targets`)"""
