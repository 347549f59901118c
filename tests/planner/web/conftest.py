"""The live map's fixtures: ``browser``, a headless Chromium (see support.py)."""

import pytest

from tests.planner.web.support import chrome


@pytest.fixture
def browser():
    driver = chrome()
    try:
        yield driver
    finally:
        driver.quit()
