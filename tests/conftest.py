"""Shared fixtures. Data-dependent tests skip when the data folder is absent, unless
MOCAP_GRAPH_REQUIRE_DATA=1 (as in CI), in which case they fail."""

from __future__ import annotations

import os

import pytest

from mocap_graph.data import data_root
from mocap_graph.errors import DataNotFoundError


def _require() -> bool:
    return os.environ.get("MOCAP_GRAPH_REQUIRE_DATA", "") not in ("", "0")


@pytest.fixture(scope="session")
def data_dir():
    """The shared data folder (skip, or fail under MOCAP_GRAPH_REQUIRE_DATA=1, when absent)."""
    try:
        return data_root()
    except DataNotFoundError as exc:
        if _require():
            pytest.fail(f"MOCAP_GRAPH_REQUIRE_DATA=1 but {exc}")
        pytest.skip(str(exc))


@pytest.fixture(scope="session")
def load_ref(data_dir):
    """load_ref('ref_hand') -> dict of the reference MAT file's variables."""
    import scipy.io

    cache: dict[str, dict] = {}

    def _load(name: str) -> dict:
        if name not in cache:
            p = data_dir / "reference" / f"{name}.mat"
            if not p.exists():
                if _require():
                    pytest.fail(f"reference file {p} is missing")
                pytest.skip(f"reference file {p} is missing")
            cache[name] = {k: v for k, v in scipy.io.loadmat(str(p)).items() if not k.startswith("__")}
        return cache[name]

    return _load


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item, call):
    """Under MOCAP_GRAPH_REQUIRE_DATA=1 (CI) a skipped test is a failure: CI installs every test
    extra and has the data, so a skip there can only hide something broken."""
    outcome = yield
    rep = outcome.get_result()
    if _require() and rep.skipped and not hasattr(rep, "wasxfail"):
        rep.outcome = "failed"
        reason = rep.longrepr[2] if isinstance(rep.longrepr, tuple) else str(rep.longrepr)
        rep.longrepr = f"skipped under MOCAP_GRAPH_REQUIRE_DATA=1: {reason}"


@pytest.fixture(autouse=True)
def _restore_locale():
    """biorbd sets the C locale when it loads a model (for its number parsing), which turns
    Python's default text encoding into ASCII for the rest of the process: isolate every test
    from that side effect (the package itself always names its encodings)."""
    import locale

    saved = locale.setlocale(locale.LC_ALL)
    yield
    if locale.setlocale(locale.LC_ALL) != saved:
        locale.setlocale(locale.LC_ALL, saved)
