"""The tools robotics people already use: MCAP recordings for Foxglove (:mod:`.mcap_log`, what a
cycle becomes in one :mod:`.mcap_cycle`, a run recorded live :mod:`.mcap_live`), rosbag2
recordings as dry-run input (:mod:`.rosbag_input`). Frame names come from
:mod:`harvest_core.frames`. Parallel replay on Ray is :mod:`harvest.parallel`."""
