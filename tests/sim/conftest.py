"""Shared fixtures for the sim tests: backends are built once per session (model compilation is the slow part)."""

import pytest

import sim


@pytest.fixture(scope="session")
def torque_env():
    return sim.make_backend({"id": "dmc_humanoid", "actuation": "torque"})


@pytest.fixture(scope="session")
def pd_env():
    return sim.make_backend({"id": "dmc_humanoid", "actuation": "pd", "pd_scale": 0.15, "pd_leg_scale": None})


@pytest.fixture(scope="session")
def suite_env():
    from dm_control import suite

    return suite.load("humanoid", "stand", task_kwargs={"random": 0})
