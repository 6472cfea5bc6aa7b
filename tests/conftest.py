"""Suite-wide set-up: the Mitsuba backend is chosen before any test module imports Dr.Jit, and
fixtures every test file may use. Imports need no ``sys.path`` patching: ``pyproject.toml`` puts
the repository root and ``tests/`` on pytest's ``pythonpath``. CI sets ``CMIS_SKIPS_FAIL=1`` (a run
with any skipped test exits non-zero: on the CI machine nothing should skip) and
``CMIS_REQUIRE_LLVM=1`` (the references, and the thresholds measured with them, use Mitsuba's
LLVM variants: a scalar fallback there is a set-up failure, not a slower pass)."""
import os

import numpy as np
import pytest

from harness.mitsuba_backend import backend


def pytest_configure(config):
    be = backend()
    print(f"\n{be.describe()}")
    if os.environ.get("CMIS_REQUIRE_LLVM") == "1" and be.kind != "llvm":
        pytest.exit(f"CMIS_REQUIRE_LLVM=1 but Mitsuba's LLVM variants are unusable: {be.reason}",
                    returncode=pytest.ExitCode.USAGE_ERROR)


def pytest_sessionfinish(session, exitstatus):
    if os.environ.get("CMIS_SKIPS_FAIL") == "1" and exitstatus == pytest.ExitCode.OK:
        reporter = session.config.pluginmanager.get_plugin("terminalreporter")
        skipped = reporter.stats.get("skipped", []) if reporter else []
        if skipped:
            print(f"\nCMIS_SKIPS_FAIL=1: {len(skipped)} test(s) skipped, which CI counts as a failure")
            session.exitstatus = pytest.ExitCode.TESTS_FAILED


@pytest.fixture
def np_rng():
    """A fresh seeded generator per test (Mitsuba's ``np_rng`` fixture)."""
    return np.random.default_rng(seed=12345)
