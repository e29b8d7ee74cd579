import numpy as np
import pytest

from ocrl import models


@pytest.fixture(scope="session")
def cart():
    return models.get_system("cart_pendulum")


@pytest.fixture(scope="session")
def pendulum():
    return models.get_system("inverted_pendulum")


@pytest.fixture(scope="session")
def leo():
    return models.get_system("leo_squat")


@pytest.fixture
def rng():
    return np.random.default_rng(1234)
