"""Strict test settings (in the spirit of diffrax's conftest): warnings are errors, and numpy
floating-point errors (overflow, division by zero, invalid operations) raise.

* ``filterwarnings = error`` is added here for every run. A test that expects a warning says so
  with ``pytest.warns``; :data:`WARNING_EXCEPTIONS` names the few that do not yet, and
  :data:`IGNORED_WARNINGS` would hold third-party noise (none today).
* ``np.seterr(all="raise", under="ignore")`` holds in every test unless the test is marked
  ``@pytest.mark.numpy_errors_allowed`` (it then runs with numpy's defaults) or is listed in
  :data:`NUMPY_ERRORS_ALLOWED` (tests of other modules that handle inf/nan on purpose).
  Underflow is left alone: a result rounding to a subnormal or to zero is not an error (scipy's
  ``solve_ivp`` itself computes ``nextafter(0, inf)`` on its first step).
"""

from __future__ import annotations

import numpy as np
import pytest

#: Third-party warnings tolerated everywhere, each with why (pytest filter syntax). None is needed
#: today: the whole suite runs clean of third-party warnings with numpy, scipy, pandas, pyarrow,
#: matplotlib, plotly, click, dask and tqdm as installed.
IGNORED_WARNINGS: tuple[str, ...] = ()

#: Tests (node id prefixes) that emit warnings of our own on purpose, with the filters they get,
#: until their owners assert the warning with ``pytest.warns`` (then the entry goes).
WARNING_EXCEPTIONS: dict[str, tuple[str, ...]] = {}

#: Test node ids (prefixes) that compute with inf/nan on purpose and run with numpy's defaults.
NUMPY_ERRORS_ALLOWED: tuple[str, ...] = ()


def pytest_configure(config: pytest.Config) -> None:
    config.addinivalue_line("filterwarnings", "error")
    for line in IGNORED_WARNINGS:  # later lines take precedence over "error"
        config.addinivalue_line("filterwarnings", line)
    config.addinivalue_line("markers", "numpy_errors_allowed: run with numpy's default floating-point error "
                                       "handling instead of np.seterr(all='raise')")


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    for item in items:
        if item.nodeid.startswith(NUMPY_ERRORS_ALLOWED):
            item.add_marker(pytest.mark.numpy_errors_allowed)
        for prefix, filters in WARNING_EXCEPTIONS.items():
            if item.nodeid.startswith(prefix):
                for f in filters:
                    item.add_marker(pytest.mark.filterwarnings(f))


@pytest.fixture(autouse=True)
def strict_numpy(request: pytest.FixtureRequest):
    """``np.seterr(all="raise", under="ignore")`` for the test, restored afterwards."""
    if request.node.get_closest_marker("numpy_errors_allowed") is not None:
        yield
        return
    old = np.seterr(all="raise", under="ignore")
    try:
        yield
    finally:
        np.seterr(**old)
