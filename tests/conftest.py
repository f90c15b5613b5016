import signal

import numpy as np
import pytest

# a helper module with asserts of its own (the tests' shared UR emulator cell): pytest rewrites them as in a test
pytest.register_assert_rewrite("ur_conformance")


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(12345)


# the 3D stage's scenes (tests/pose3d_scenes.py), shared by test_perception_pose3d*.py; built once per module
@pytest.fixture(scope="module")
def scenes():
    """Stem-and-peduncle scenes at alpha_up 45, 70 and 110 deg: {alpha: (frame, keypoints, box, points)}."""
    from pose3d_scenes import make_scene

    return {a: make_scene(alpha_up_deg=a) for a in (45.0, 70.0, 110.0)}


@pytest.fixture(scope="module")
def noisy():
    """A scene at alpha_up 65 deg with depth noise (0.4 % x z^2, seed 3): (frame, keypoints, box, points)."""
    from pose3d_scenes import make_scene

    return make_scene(alpha_up_deg=65.0, noise_rel=0.004, seed=3)


@pytest.fixture
def ctrl_c_reaches_python():
    """During the test, SIGINT raises KeyboardInterrupt in this process, as at a terminal. A suite started
    as a background job of a script inherits SIGINT ignored (POSIX), and Python then installs no handler
    for it: a Ctrl-C test would fail for how the suite was started, not for what it tests."""
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    yield
    signal.signal(signal.SIGINT, previous)
