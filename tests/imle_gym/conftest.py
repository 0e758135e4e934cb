"""Fixtures of the imle_gym tests: ``serve``, a SimDriver robot server on loopback."""

import pytest

from imle_gym.real import SimDriver
from tests.imle_gym.robot_proxy import TOKEN


@pytest.fixture
def serve(robot_servers):
    """Start SimDriver servers in threads; stop them after the test."""

    def start(**kwargs):
        driver = kwargs.pop("driver", None) or SimDriver("imle/PushT-v0")
        return robot_servers(driver, TOKEN, **kwargs)

    return start
