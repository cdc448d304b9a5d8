"""``CARCTL_STRICT=1`` (set by .ci/run): a skipped test is a failed one.

A skip hides a missing prerequisite (a browser, a tool, a data folder) behind a green run.
Every way a test skips ends in a report with the outcome "skipped": ``skipif`` marks and
``pytest.skip()`` in a fixture (setup) or the test (call), and ``importorskip`` or a
module-level skip while collecting. Both reports are turned into failures here, with the
skip's own reason, so the log says what to install.
"""

from __future__ import annotations

import os
from collections.abc import Generator

import pytest

ENV = "CARCTL_STRICT"


def strict() -> bool:
    return os.environ.get(ENV, "") not in ("", "0")


def _reason(report: pytest.CollectReport | pytest.TestReport) -> str:
    longrepr = report.longrepr
    if isinstance(longrepr, tuple) and len(longrepr) == 3:
        return str(longrepr[2]).removeprefix("Skipped: ")
    return str(longrepr)


def _fail(report: pytest.CollectReport | pytest.TestReport) -> None:
    report.outcome = "failed"
    report.longrepr = f"{ENV}=1: this test may not skip: {_reason(report)}"


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(
    item: pytest.Item, call: pytest.CallInfo[None]
) -> Generator[None, pytest.TestReport, None]:
    outcome = yield
    report: pytest.TestReport = outcome.get_result()  # type: ignore[attr-defined]
    if strict() and report.skipped and not hasattr(report, "wasxfail"):
        _fail(report)


@pytest.hookimpl(hookwrapper=True)
def pytest_make_collect_report(
    collector: pytest.Collector,
) -> Generator[None, pytest.CollectReport, None]:
    outcome = yield
    report: pytest.CollectReport = outcome.get_result()  # type: ignore[attr-defined]
    if strict() and report.skipped:
        _fail(report)
