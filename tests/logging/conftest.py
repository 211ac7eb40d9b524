import pytest


@pytest.fixture(autouse=True)
def _rerun_on(monkeypatch):
    # These tests need real files even where the environment disables Rerun (RERUN=off);
    # Rerun reads the variable when a RecordingStream is created.
    monkeypatch.setenv("RERUN", "on")
    yield
