import numpy as np
import pytest

# a helper module with asserts of its own (the tests' shared UR emulator cell): pytest rewrites them as in a test
pytest.register_assert_rewrite("ur_conformance")


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(12345)
