"""Fixtures shared by the sitl_sim tests."""

import pytest

from tests.sitl_sim.helpers import Ground


@pytest.fixture
def ground():
    """Factory ``ground(signing_key=None)`` -> a bare :class:`Ground` station; all closed after."""
    made: list[Ground] = []

    def make(**kw) -> Ground:
        made.append(Ground(**kw))
        return made[-1]

    yield make
    for g in made:
        g.close()
