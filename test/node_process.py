"""Test helpers that meet the package as a user does: the installed executables as child processes
(started from a directory that holds a decoy `fastmap_ros/` source tree), and a plain rclpy client
in a context of its own that talks to them over DDS."""
import itertools
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import rclpy
from nav_msgs.msg import OccupancyGrid
from nav_msgs.srv import GetMap
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import String

TIMEOUT = 60.0
LIB = Path(sys.prefix) / 'lib' / 'fastmap_ros'
LATCHED = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)
DECOY = 'raise ImportError("the source tree shadowed the installed fastmap_ros")\n'
# ROS domains for child processes: within the documented safe range 0..101, apart from the
# test process's own domain (conftest: 1 + pid % 100)
_domains = itertools.count(1)


def executable(name: str) -> Path:
    """lib/fastmap_ros/<name> of the environment the tests run in (what `ros2 run` starts)."""
    path = LIB / name
    assert path.exists(), f'{path} missing: install the package (pip install --no-deps .)'
    return path


def decoy_dir(tmp_path: Path) -> Path:
    """A working directory with a fastmap_ros/ package that fails on import."""
    (tmp_path / 'fastmap_ros').mkdir(exist_ok=True)
    (tmp_path / 'fastmap_ros' / '__init__.py').write_text(DECOY)
    return tmp_path


def fresh_domain() -> str:
    own = int(os.environ['ROS_DOMAIN_ID'])
    domain = next(_domains)
    while domain == own:
        domain = next(_domains)
    assert domain <= 101, 'ran out of ROS domains in the safe range'
    return str(domain)


def child_env(tmp_path: Path, domain: str) -> dict:
    env = dict(os.environ, ROS_DOMAIN_ID=domain, ROS_LOG_DIR=str(tmp_path / 'log'),
               AMENT_PREFIX_PATH=sys.prefix, PYTHONUNBUFFERED='1')
    env.pop('PYTHONPATH', None)
    return env


class Process:
    """An installed executable as a child process, its output collected line by line."""

    def __init__(self, name: str, args, tmp_path: Path, domain: str = None):
        self.domain = domain or fresh_domain()
        cwd = decoy_dir(tmp_path)
        self.proc = subprocess.Popen([str(executable(name)), *args], cwd=cwd,
                                     env=child_env(tmp_path, self.domain), stdout=subprocess.PIPE,
                                     stderr=subprocess.STDOUT, text=True)
        self.lines = []
        self._cond = threading.Condition()
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self):
        for line in self.proc.stdout:
            with self._cond:
                self.lines.append(line)
                self._cond.notify_all()
        self.proc.wait()
        with self._cond:
            self._cond.notify_all()

    @property
    def output(self) -> str:
        with self._cond:
            return ''.join(self.lines)

    def wait_line(self, text: str, timeout: float = TIMEOUT) -> str:
        """-> the first output line containing text; fails if the process ends first."""
        deadline = time.monotonic() + timeout
        with self._cond:
            while True:
                for line in self.lines:
                    if text in line:
                        return line
                assert self.proc.poll() is None or self._reader.is_alive(), \
                    f'process ended before {text!r}:\n{"".join(self.lines)}'
                left = deadline - time.monotonic()
                assert left > 0, f'no line with {text!r} in {timeout} s:\n{"".join(self.lines)}'
                self._cond.wait(min(left, 0.5))

    def stop(self, sig=signal.SIGINT, timeout: float = TIMEOUT) -> int:
        """Send sig, wait for the exit; -> the exit code."""
        if self.proc.poll() is None:
            self.proc.send_signal(sig)
        try:
            self.proc.wait(timeout=timeout)
        finally:
            if self.proc.poll() is None:
                self.proc.kill()
                self.proc.wait()
        self._reader.join(timeout=5.0)
        return self.proc.returncode

    def wait(self, timeout: float = TIMEOUT) -> int:
        try:
            return self.proc.wait(timeout=timeout)
        finally:
            self._reader.join(timeout=5.0)

    def kill(self):
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait()


def start_completer(tmp_path: Path, *params, ready: str = 'model ') -> Process:
    """lib/fastmap_ros/completer with `-p` params (e.g. 'threads:=1'), waited for until its
    start-up line."""
    args = ['--ros-args'] + [a for p in params for a in ('-p', p)]
    node = Process('completer', args, tmp_path)
    node.wait_line(ready)
    return node


class Inbox:
    """Every message received on one topic, and waiting for one that matches."""

    def __init__(self, node: Node, topic: str, msg_type, qos=LATCHED):
        self.msgs = []
        self._cond = threading.Condition()
        node.create_subscription(msg_type, topic, self._add, qos)

    def _add(self, msg):
        with self._cond:
            self.msgs.append(msg)
            self._cond.notify_all()

    def count(self) -> int:
        with self._cond:
            return len(self.msgs)

    def wait(self, pred=lambda msg: True, start: int = 0, timeout: float = TIMEOUT):
        """-> the first message from index start on for which pred holds."""
        deadline = time.monotonic() + timeout
        with self._cond:
            while True:
                for msg in self.msgs[start:]:
                    if pred(msg):
                        return msg
                left = deadline - time.monotonic()
                assert left > 0, f'no matching message in {timeout} s ({len(self.msgs)} received)'
                self._cond.wait(min(left, 0.5))


def stamp_of(msg) -> tuple:
    return (msg.header.stamp.sec, msg.header.stamp.nanosec)


class Client:
    """A plain rclpy node in the child's ROS domain: publishers of maps and goals, inboxes of the
    outputs, a client of the service; spun by its own executor thread."""

    def __init__(self, domain: str, prefix: str = '/fastmap', input_topic: str = '/fastmap/semantic_map',
                 goal_topic: str = '/fastmap/goal', outputs=('completed_map', 'goal_likelihood')):
        self.context = Context()
        rclpy.init(context=self.context, domain_id=int(domain))
        self.node = Node('fastmap_test_user', context=self.context)
        self.maps = self.node.create_publisher(OccupancyGrid, input_topic, LATCHED)
        self.goals = self.node.create_publisher(String, goal_topic, LATCHED)
        self.inbox = {name: Inbox(self.node, f'{prefix}/{name}', OccupancyGrid) for name in outputs}
        self.service = self.node.create_client(GetMap, f'{prefix}/complete')
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self._thread = threading.Thread(target=self.executor.spin, daemon=True)
        self._thread.start()

    def wait_connected(self, publisher, timeout: float = TIMEOUT):
        deadline = time.monotonic() + timeout
        while publisher.get_subscription_count() == 0:
            assert time.monotonic() < deadline, f'nobody subscribes {publisher.topic_name}'
            time.sleep(0.02)

    def publish_map(self, msg, outputs=('completed_map', 'goal_likelihood'), timeout: float = TIMEOUT) -> dict:
        """Publish one map; -> {output: message} of the outputs stamped like it."""
        self.wait_connected(self.maps)
        marks = {name: self.inbox[name].count() for name in outputs}
        self.maps.publish(msg)
        return self.outputs_for(stamp_of(msg), marks, timeout)

    def outputs_for(self, stamp, marks: dict, timeout: float = TIMEOUT) -> dict:
        return {name: self.inbox[name].wait(lambda m: stamp_of(m) == stamp, start, timeout)
                for name, start in marks.items()}

    def marks(self, outputs=('completed_map', 'goal_likelihood')) -> dict:
        return {name: self.inbox[name].count() for name in outputs}

    def set_goal(self, text: str):
        self.wait_connected(self.goals)
        self.goals.publish(String(data=text))

    def call_async(self, timeout: float = TIMEOUT):
        assert self.service.wait_for_service(timeout_sec=timeout), 'service not offered'
        return self.service.call_async(GetMap.Request())

    def call(self, timeout: float = TIMEOUT):
        """-> the GetMap response (the service's map)."""
        return result_of(self.call_async(timeout), timeout)

    def close(self):
        self.executor.shutdown(timeout_sec=2.0)
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)
        self._thread.join(timeout=5.0)


def result_of(future, timeout: float = TIMEOUT):
    deadline = time.monotonic() + timeout
    while not future.done():
        assert time.monotonic() < deadline, 'service call got no response'
        time.sleep(0.005)
    return future.result()
