"""Suite-wide set-up: the Mitsuba backend is chosen before any test module imports Dr.Jit."""
from harness.mitsuba_backend import backend


def pytest_configure(config):
    print(f"\n{backend().describe()}")
