"""Shared test settings. The slow marker is registered in pyproject.toml; a plain `pytest`
deselects it, `pytest -m "slow or not slow"` (.ci/run) runs everything."""
import pytest

SLOW_FILES = {"test_shipped.py"}
"""Files slow as a whole: test_shipped.py replays the shipped run's first two minutes."""


@pytest.hookimpl(tryfirst=True)           # before -m deselects by marker
def pytest_collection_modifyitems(items):
    for item in items:
        if item.path.name in SLOW_FILES:
            item.add_marker(pytest.mark.slow)
