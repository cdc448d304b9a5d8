"""CARCTL_STRICT=1 turns every kind of skip into a failure that keeps the skip's reason."""

from __future__ import annotations

import pytest

SUITE = {
    "conftest.py": 'pytest_plugins = ["tests.strict"]\n',
    "test_skips.py": """
import pytest

@pytest.fixture
def tool():
    pytest.skip("fixture: the tool is missing")

@pytest.mark.skipif(True, reason="mark: no browser")
def test_marked():
    pass

def test_called():
    pytest.skip("call: no data")

def test_fixture(tool):
    pass

def test_runs():
    assert True
""",
    "test_imports.py": """
import pytest
pytest.importorskip("no_such_module_for_carctl", reason="import: a dev dependency")

def test_never_collected():
    pass
""",
}


@pytest.fixture
def suite(pytester: pytest.Pytester) -> pytest.Pytester:
    pytester.makeini("[pytest]\nasyncio_default_fixture_loop_scope = function\n")
    pytester.makepyfile(**{name.removesuffix(".py"): text for name, text in SUITE.items()})
    return pytester


def test_without_strict_mode_the_skips_skip(
    suite: pytest.Pytester, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.delenv("CARCTL_STRICT", raising=False)
    result = suite.runpytest("-p", "no:cacheprovider")
    result.assert_outcomes(passed=1, skipped=4)


def test_strict_mode_fails_every_skip_with_its_reason(
    suite: pytest.Pytester, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("CARCTL_STRICT", "1")
    # A skip while collecting fails the collection, which stops the run (loudly); here it
    # goes on, to show the other three too.
    result = suite.runpytest("-p", "no:cacheprovider", "-rfE", "--continue-on-collection-errors")
    # Skips in setup (marks, fixtures) and while collecting count as errors, in the test as
    # a failure: either way the run fails.
    result.assert_outcomes(passed=1, failed=1, errors=3, skipped=0)
    out = result.stdout.str()
    for reason in ("mark: no browser", "call: no data", "fixture: the tool is missing",
                   "import: a dev dependency"):  # fmt: skip
        assert f"CARCTL_STRICT=1: this test may not skip: {reason}" in out, reason
