"""Suite-wide set-up: the Mitsuba backend is chosen before any test module imports Dr.Jit, and
fixtures every test file may use. Imports need no ``sys.path`` patching: ``pyproject.toml`` puts
the repository root and ``tests/`` on pytest's ``pythonpath``."""
import numpy as np
import pytest

from harness.mitsuba_backend import backend


def pytest_configure(config):
    print(f"\n{backend().describe()}")


@pytest.fixture
def np_rng():
    """A fresh seeded generator per test (Mitsuba's ``np_rng`` fixture)."""
    return np.random.default_rng(seed=12345)
