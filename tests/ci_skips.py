"""Under CI (CI=true), a skipped test in a module that must run there fails instead.

The security and deploy modules skip without the openssl command; .ci/run installs it, so a skip
there means CI would check less than the README says it does. Imported by tests/conftest.py;
`-p ci_skips` loads it into any pytest run."""

from __future__ import annotations

import os

import pytest

MUST_RUN_IN_CI = frozenset({"test_security.py", "test_deploy.py"})


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item: pytest.Item, call: pytest.CallInfo):
    outcome = yield
    report = outcome.get_result()
    if (
        report.skipped
        and not hasattr(report, "wasxfail")
        and item.path.name in MUST_RUN_IN_CI
        and os.environ.get("CI") == "true"
    ):
        reason = report.longrepr[2] if isinstance(report.longrepr, tuple) else report.longrepr
        report.outcome = "failed"
        report.longrepr = (
            f"{item.nodeid} was skipped under CI=true ({reason}): this module must run in CI, "
            "and .ci/run must provide what it needs"
        )
