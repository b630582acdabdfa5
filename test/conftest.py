"""Shared fixtures: ROS isolation for the test run, one loaded model, the bundled bags."""
import importlib.util
import os
from pathlib import Path

import pytest

# Every ROS participant the test run creates (in-process or child processes) stays on this
# machine and in a domain of its own, so parallel test runs and other robots do not interfere.
os.environ['ROS_DOMAIN_ID'] = str(1 + os.getpid() % 100)
os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'

ROOT = Path(__file__).resolve().parent.parent
BAGS = ROOT / 'bags'


def _load_make_bags():
    spec = importlib.util.spec_from_file_location('make_bags', BAGS / 'make_bags.py')
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope='session')
def make_bags():
    """bags/make_bags.py as a module (typestore, empty_grid, topic and goal constants)."""
    return _load_make_bags()


@pytest.fixture(scope='session')
def model():
    """The shipped model, loaded once, on one thread (a model trains beside the tests)."""
    from fastmap_ros.runtime.inference import FastMap
    return FastMap(threads=1)


@pytest.fixture(scope='session')
def bag_path():
    def path(name):
        p = BAGS / name
        assert p.exists(), f'{p} missing: run python bags/make_bags.py'
        return p
    return path


@pytest.fixture(scope='session')
def read_bag():
    """-> list of (topic, msgtype, timestamp ns, raw CDR bytes) in recording order."""
    from rosbags.rosbag2 import Reader

    def read(path):
        with Reader(path) as reader:
            return [(c.topic, c.msgtype, t, bytes(raw)) for c, t, raw in reader.messages()]
    return read
