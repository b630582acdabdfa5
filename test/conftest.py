"""Shared fixtures: ROS and package isolation for the test run, one loaded model, the bundled bags."""
import importlib.util
import os
import shutil
import tempfile
from pathlib import Path

import pytest

import ros_env

ROOT = Path(__file__).resolve().parent.parent
BAGS = ROOT / 'bags'

# Every ROS participant the test run creates (in-process or child processes) stays on this
# machine and in a domain of its own, claimed on this host (ros_env), so parallel test runs and
# other robots do not interfere; its names carry the run's namespace (NAMESPACE, exported as
# $FASTMAP_TEST_NS), so that even runs on one domain do not talk to each other's nodes. Set at
# import: rclpy reads the domain when a context starts, and module fixtures start nodes before any
# test runs (and test modules read the namespace when imported).
RUN_DIR = tempfile.mkdtemp(prefix=f'fastmap_ros_tests_{os.getpid()}_')
NAMESPACE = ros_env.new_namespace()  # a fresh one, whatever $FASTMAP_TEST_NS an outer run left
ENV = ros_env.environment(ros_env.claim_domain(), os.path.join(RUN_DIR, 'cache'), os.path.join(RUN_DIR, 'log'),
                          NAMESPACE)
for _k, _v in ENV.items():
    if _v is None:
        os.environ.pop(_k, None)
    else:
        os.environ[_k] = _v
TORCH_THREADS = 1  # a model trains beside the tests: torch runs on one thread unless a test asks
# hypothesis keeps no example database (it would write .hypothesis/ into the source tree)
os.environ['HYPOTHESIS_STORAGE_DIRECTORY'] = os.path.join(RUN_DIR, 'hypothesis')
try:
    from hypothesis import settings as _hypothesis_settings
    _hypothesis_settings.register_profile('fastmap_ros', database=None)
    _hypothesis_settings.load_profile('fastmap_ros')
except ImportError:  # the hypothesis tests skip themselves
    pass


# the time-limit tier of the modules that start child processes, ROS nodes, exports or training runs
# (pytest.ini's limit is the unit tests'); a test's own timeout mark wins
PROCESS_TIMEOUT_S = 600
PROCESS_MODULES = {
    'test_backends', 'test_bag_complete', 'test_completer_node', 'test_defaults_agree', 'test_flake8',
    'test_goal_pose_node', 'test_homes', 'test_house_completion', 'test_model_quality', 'test_navbench',
    'test_node_navbench', 'test_node_occupancy_input', 'test_node_process', 'test_node_ros_stack',
    'test_predict_cli', 'test_prior_onnx', 'test_prior_train', 'test_robustness', 'test_train_cli',
    'test_train_distributed', 'test_likelihood_auc', 'test_vq_tokenizer', 'test_isolation'}


def pytest_collection_modifyitems(items):
    for item in items:
        if item.module.__name__.rpartition('.')[2] in PROCESS_MODULES and item.get_closest_marker('timeout') is None:
            item.add_marker(pytest.mark.timeout(PROCESS_TIMEOUT_S))


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_call(item):
    """The ROS domains the test claims for its children are given back once it has run."""
    with ros_env.released_after():
        yield


def pytest_sessionfinish(session):
    shutil.rmtree(RUN_DIR, ignore_errors=True)


@pytest.fixture(autouse=True)
def isolated(monkeypatch):
    """Each test starts in the run's environment (no $FASTMAP_BACKEND, the whitelisted ROS
    variables), with an export cache of its own, removed after it (module fixtures export into the
    run's), and on
    TORCH_THREADS torch threads, whatever an earlier test or in-process tool (demo.main, a FastMap
    with threads=N) changed; what it changes is undone."""
    import torch
    ros_env.apply(ENV, monkeypatch)
    # each test's export cache (ONNX graphs, tens of MB) in the run's folder, removed after the test
    cache = tempfile.mkdtemp(prefix='fastmap_cache_', dir=RUN_DIR)
    monkeypatch.setenv('FASTMAP_CACHE', cache)
    torch.set_num_threads(TORCH_THREADS)
    yield
    torch.set_num_threads(TORCH_THREADS)
    shutil.rmtree(cache, ignore_errors=True)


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
