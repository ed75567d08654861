"""The CI guard of tests/conftest.py: under NISTBENCH_CI=1 a test module whose every test skips fails the session,
unless CI_MAY_SKIP lists it with a reason; without NISTBENCH_CI a skip is only a skip."""

from __future__ import annotations

import pytest

from tests import conftest

pytest_plugins = ["pytester"]

# Like tests/labeler/test_app.py: a module-scoped fixture skips when its resource is missing.
ALL_SKIP = """
import pytest

@pytest.fixture(scope="module")
def viewer():
    pytest.skip("no headless Rerun viewer on this machine")

def test_one(viewer):
    pass

def test_two(viewer):
    pass
"""

SOME_SKIP = """
import pytest

def test_runs():
    assert 1 + 1 == 2

@pytest.mark.skip(reason="not this one")
def test_skipped():
    pass
"""

MODULE_SKIP = """
import pytest

pytest.skip("nothing here", allow_module_level=True)

def test_never():
    pass
"""

XFAIL = """
import pytest

@pytest.mark.xfail(reason="known", strict=True)
def test_known():
    assert False
"""


def _run(pytester, **modules):
    pytester.makepyfile(**modules)
    return pytester.runpytest("-p", "no:cacheprovider", plugins=[conftest])


def test_a_module_whose_tests_all_skip_fails_ci(pytester, monkeypatch):
    monkeypatch.setenv("NISTBENCH_CI", "1")
    result = _run(pytester, test_viewer=ALL_SKIP, test_other=SOME_SKIP)
    assert result.ret == pytest.ExitCode.TESTS_FAILED
    result.assert_outcomes(passed=1, skipped=3)
    result.stdout.fnmatch_lines(["CI: every test of test_viewer.py was skipped (*no headless Rerun viewer*)*"])
    assert "test_other.py was skipped" not in result.stdout.str()  # one test of it ran


def test_a_module_skipped_at_collection_fails_ci(pytester, monkeypatch):
    monkeypatch.setenv("NISTBENCH_CI", "1")
    result = _run(pytester, test_gone=MODULE_SKIP, test_other=SOME_SKIP)
    assert result.ret == pytest.ExitCode.TESTS_FAILED
    result.stdout.fnmatch_lines(["CI: every test of test_gone.py was skipped (*nothing here*)*"])


def test_without_ci_a_skipped_module_passes(pytester, monkeypatch):
    monkeypatch.delenv("NISTBENCH_CI", raising=False)
    result = _run(pytester, test_viewer=ALL_SKIP, test_other=SOME_SKIP)
    assert result.ret == pytest.ExitCode.OK
    result.assert_outcomes(passed=1, skipped=3)
    assert "CI: every test" not in result.stdout.str()


def test_an_allow_listed_module_may_skip_in_ci(pytester, monkeypatch):
    monkeypatch.setenv("NISTBENCH_CI", "1")
    monkeypatch.setitem(conftest.CI_MAY_SKIP, "test_viewer.py", "a reason CI cannot run it")
    result = _run(pytester, test_viewer=ALL_SKIP, test_other=SOME_SKIP)
    assert result.ret == pytest.ExitCode.OK
    assert "CI: every test" not in result.stdout.str()


def test_xfail_is_not_a_skip_and_a_failure_stays_a_failure(pytester, monkeypatch):
    monkeypatch.setenv("NISTBENCH_CI", "1")
    result = _run(pytester, test_known=XFAIL)
    assert result.ret == pytest.ExitCode.OK
    result.assert_outcomes(xfailed=1)
    failing = _run(pytester, test_known="def test_bad():\n    assert False\n", test_viewer=ALL_SKIP)
    assert failing.ret == pytest.ExitCode.TESTS_FAILED
    failing.stdout.fnmatch_lines(["CI: every test of test_viewer.py was skipped*"])


def test_no_tests_collected_is_not_success(pytester, monkeypatch):
    monkeypatch.setenv("NISTBENCH_CI", "1")
    result = _run(pytester, test_empty="x = 1\n")
    assert result.ret == pytest.ExitCode.NO_TESTS_COLLECTED != 0


def test_the_allow_list_gives_a_reason_for_every_module():
    for module, reason in conftest.CI_MAY_SKIP.items():
        name = module.rpartition("/")[2]
        assert module.startswith("tests/") and name.startswith("test_") and name.endswith(".py") and reason.strip(), \
            module
