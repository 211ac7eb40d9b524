import pytest


@pytest.fixture(autouse=True)
def _rerun_on(monkeypatch):
    # tests/conftest.py sets RERUN=off for the whole suite; these tests need real files.
    # Rerun reads the variable when a RecordingStream is created.
    monkeypatch.setenv("RERUN", "on")
    yield
