"""The test run's isolation (conftest, ros_env): ROS domains claimed per host, the run's ROS
namespace, the package's own variables and the ROS environment set for every test and child
process. (That a child node's names all carry the namespace: test_node_process.)"""
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

import conftest
import ros_env

HERE = Path(__file__).resolve().parent


def test_a_domain_held_by_another_process_is_not_claimed(monkeypatch):
    child = subprocess.Popen(
        [sys.executable, '-c', 'import sys, ros_env; print(ros_env.claim_domain(), flush=True); sys.stdin.read()'],
        cwd=HERE, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    try:
        domain = int(child.stdout.readline())
        assert domain in ros_env.DOMAINS and domain != int(os.environ['ROS_DOMAIN_ID'])
        monkeypatch.setattr(ros_env, 'DOMAINS', range(domain, domain + 1))
        with pytest.raises(RuntimeError, match='taken on this host'):
            ros_env.claim_domain()
    finally:
        child.communicate('', timeout=30)
    assert child.returncode == 0


def test_the_run_s_own_domain_is_locked_by_this_process():
    domain = int(os.environ['ROS_DOMAIN_ID'])
    assert domain in ros_env._held and not ros_env._held[domain].closed


def test_each_test_gets_the_run_s_environment():
    assert 'FASTMAP_BACKEND' not in os.environ  # an outer $FASTMAP_BACKEND=onnx-int8 stays outside
    assert os.environ['FASTMAP_CACHE'] != conftest.ENV['FASTMAP_CACHE'] and not os.listdir(os.environ['FASTMAP_CACHE'])
    assert os.environ['ROS_LOG_DIR'].startswith(conftest.RUN_DIR)
    assert os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] == 'LOCALHOST'
    assert os.environ['RMW_IMPLEMENTATION'] == 'rmw_fastrtps_cpp'
    assert os.environ[ros_env.NAMESPACE_VARIABLE] == conftest.NAMESPACE == ros_env.run_namespace()
    foreign = [k for k in os.environ if k.startswith(ros_env.ROS_PREFIXES) and k not in conftest.ENV]
    assert not foreign


def test_the_run_s_namespace_and_a_child_node_s_command_line():
    from node_process import in_run_namespace
    ns = conftest.NAMESPACE
    assert re.fullmatch(rf'/fastmap_test_{os.getpid()}_[0-9a-f]{{6}}', ns)
    diagnostics = ['-r', f'/diagnostics:={ns}/diagnostics']
    assert in_run_namespace([]) == ['--ros-args', '-r', f'__ns:={ns}', *diagnostics]
    assert in_run_namespace(['--ros-args', '-r', '__ns:=/r1', '-p', 'threads:=1']) == [
        '--ros-args', '-r', f'__ns:={ns}/r1', '-p', 'threads:=1', '--ros-args', *diagnostics]


def test_a_domain_claimed_for_a_child_is_released_after_the_test():
    """Inside released_after() (each test's call) a claimed domain is held, so another process cannot
    take it; after it, another process can: a run does not hold one domain per test till its end."""
    probe = ('import fcntl, sys\nf = open(sys.argv[1], "a")\n'
             'try:\n    fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)\nexcept OSError:\n    sys.exit(3)\n')
    with ros_env.released_after() as claimed:
        domain = ros_env.claim_domain()
        lock = os.path.join(ros_env.LOCK_DIR, f'{domain}.lock')
        assert claimed == [domain]
        assert subprocess.run([sys.executable, '-c', probe, lock]).returncode == 3
    assert domain not in ros_env._held
    assert subprocess.run([sys.executable, '-c', probe, lock]).returncode == 0


def test_time_limits_are_tiered(request):
    """pytest.ini's limit is the unit tests'; the modules that start processes get the process tier."""
    assert request.config.getini('timeout') == '120'
    assert request.node.get_closest_marker('timeout').args == (conftest.PROCESS_TIMEOUT_S,)
    assert all(os.path.exists(os.path.join(os.path.dirname(__file__), f'{m}.py')) for m in conftest.PROCESS_MODULES)
