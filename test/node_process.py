"""Test helpers that meet the package as a user does: the installed executables as child processes
(started from a directory that holds a decoy `fastmap_ros/` source tree), and a plain rclpy client
in a context of its own that talks to them over DDS. Both are in the run's ROS namespace
(ros_env.run_namespace(), NS here): the client's names are relative, the child completer is
started in it."""
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from nav_msgs.msg import OccupancyGrid
from nav_msgs.srv import GetMap
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rcl_interfaces.srv import SetParameters
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import String

import ros_env
from fastmap_ros.tools.bag_player import stamp_of, TopicLog

TIMEOUT = 60.0
# the node's start-up line, logged once it serves ("model <name> (<MB>, <n> params), backend=...");
# a bare 'model ' would also match a library's warning that names a model file
STARTUP = ' params), backend='
NS = ros_env.run_namespace()
LIB = Path(sys.prefix) / 'lib' / 'fastmap_ros'
LATCHED = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)
DECOY = 'raise ImportError("the source tree shadowed the installed fastmap_ros")\n'
os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')  # this process's client and every child


def executable(name: str) -> Path:
    """lib/fastmap_ros/<name> of the environment the tests run in (what `ros2 run` starts)."""
    path = LIB / name
    assert path.exists(), f'{path} missing: install the package (pip install --no-deps .)'
    return path


def decoy_dir(tmp_path: Path) -> Path:
    """A working directory with a fastmap_ros/ package that fails on import."""
    (tmp_path / 'fastmap_ros').mkdir(parents=True, exist_ok=True)
    (tmp_path / 'fastmap_ros' / '__init__.py').write_text(DECOY)
    return tmp_path


def fresh_domain() -> str:
    """A ROS domain for child processes (and in-process nodes that need a domain of their own):
    claimed on this host (ros_env.claim_domain), so no other call, test run or the run's own domain
    has it."""
    return str(ros_env.claim_domain(avoid={int(os.environ.get('ROS_DOMAIN_ID', '0'))}))


def own_shm_segments(pid: int) -> set:
    """The Fast DDS shared memory segments that process `pid` created: /dev/shm/fastrtps_<name>
    whose lock file <name>_el that process holds (flock, listed with its pid in /proc/locks).
    Other processes' segments it merely maps (a peer's) are not counted, nor port segments
    (fastrtps_port<N>): every participant listening on a port locks it, so a port is nobody's own
    (one another process made, or left behind, is locked by the child as well)."""
    inodes = set()
    with open('/proc/locks') as f:
        for line in f:
            parts = line.split()
            if '->' not in parts and parts[1] == 'FLOCK' and parts[4] == str(pid):
                inodes.add(int(parts[5].rsplit(':', 1)[1]))
    owned = set()
    for name in os.listdir('/dev/shm'):
        if name.startswith('fastrtps_') and name.endswith('_el') and not name.startswith('fastrtps_port'):
            try:
                if os.stat(f'/dev/shm/{name}').st_ino in inodes:
                    owned.add(name[:-len('_el')])
            except FileNotFoundError:  # another process removed its segment meanwhile
                pass
    return owned


def shm_left(segments) -> set:
    """Those of the segments (and their lock files) still in /dev/shm."""
    present = set(os.listdir('/dev/shm'))
    return {name for seg in segments for name in (seg, seg + '_el', f'sem.{seg}_mutex')
            if name in present}


def in_run_namespace(args) -> list:
    """A node's command line moved into the run's namespace: `__ns:=/r1` becomes `__ns:=<NS>/r1`,
    a node without one gets `__ns:=<NS>`; and ros_env.remaps() (/diagnostics)."""
    moved = [f'__ns:={NS}{a[len("__ns:="):]}'.rstrip('/') if a.startswith('__ns:=') else a for a in args]
    own = [] if any(a.startswith('__ns:=') for a in args) else ['-r', f'__ns:={NS}']
    return [*moved, '--ros-args', *own, *ros_env.remaps()]


def sigint_default():
    """Popen's preexec_fn for a child that a test interrupts: SIGINT at its default. A shell runs
    background jobs (a CI script's `pytest &`) with SIGINT ignored, children inherit that, and
    Python then installs no KeyboardInterrupt handler: the SIGINT would be lost."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def child_env(tmp_path: Path, domain: str) -> dict:
    env = dict(os.environ, ROS_DOMAIN_ID=domain, ROS_LOG_DIR=str(tmp_path / 'log'),
               AMENT_PREFIX_PATH=sys.prefix, PYTHONUNBUFFERED='1')
    env.pop('PYTHONPATH', None)
    return env


class Process:
    """An installed executable as a child process, its output collected line by line; the
    `completer` node in the run's namespace (in_run_namespace)."""

    def __init__(self, name: str, args, tmp_path: Path, domain: str = None):
        self.domain = domain or fresh_domain()
        cwd = decoy_dir(tmp_path)
        if name == 'completer':
            args = in_run_namespace(args)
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

    def mark(self) -> int:
        """The number of output lines so far: wait_line(..., start=mark()) takes only later ones."""
        with self._cond:
            return len(self.lines)

    def wait_line(self, text: str, timeout: float = TIMEOUT, start: int = 0) -> str:
        """-> the first output line from index start on containing text; fails if the process ends
        first."""
        deadline = time.monotonic() + timeout
        with self._cond:
            while True:
                for line in self.lines[start:]:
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


def start_completer(tmp_path: Path, *params, ready: str = STARTUP, domain: str = None) -> Process:
    """lib/fastmap_ros/completer with `-p` params (e.g. 'threads:=1'), waited for until its
    start-up line."""
    args = ['--ros-args'] + [a for p in params for a in ('-p', p)]
    node = Process('completer', args, tmp_path, domain)
    node.wait_line(ready)
    return node


class Inbox(TopicLog):
    """A TopicLog of an output topic, latched (reliable, transient local) unless told otherwise."""

    def __init__(self, node: Node, topic: str, msg_type, qos=LATCHED):
        super().__init__(node, topic, msg_type, qos)

    count = TopicLog.mark


class Client:
    """A plain rclpy node in the child's ROS domain and the run's namespace: publishers of maps and
    goals, inboxes of the outputs, a client of the service; spun by its own executor thread. Topic
    names are relative (they resolve in the run's namespace, as the child's do)."""

    def __init__(self, domain: str, prefix: str = 'fastmap', input_topic: str = 'fastmap/semantic_map',
                 goal_topic: str = 'fastmap/goal', outputs=('completed_map', 'goal_likelihood'),
                 layer_inputs=(), diagnostics: bool = False):
        """layer_inputs: topics to publish layer grids on (publish_layer_set); diagnostics: keep
        a TopicLog of the node's diagnostics (/diagnostics, remapped into the run's namespace) as
        self.diag."""
        self.context = Context()
        rclpy.init(context=self.context, domain_id=int(domain))
        self.node = Node('fastmap_test_user', context=self.context, **ros_env.node_options())
        self.maps = self.node.create_publisher(OccupancyGrid, input_topic, LATCHED)
        self.goals = self.node.create_publisher(String, goal_topic, LATCHED)
        self.layer_pubs = {t: self.node.create_publisher(OccupancyGrid, t, LATCHED) for t in layer_inputs}
        self.inbox = {name: Inbox(self.node, f'{prefix}/{name}', OccupancyGrid) for name in outputs}
        self.info = TopicLog(self.node, f'{prefix}/layers', String, LATCHED)
        if diagnostics:
            self.diag = TopicLog(self.node, 'diagnostics', DiagnosticArray,
                                 QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE))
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
        marks = {name: self.inbox[name].mark() for name in outputs}
        self.maps.publish(msg)
        return self.outputs_for(stamp_of(msg), marks, timeout)

    def outputs_for(self, stamp, marks: dict, timeout: float = TIMEOUT) -> dict:
        return {name: self.inbox[name].wait(lambda m: stamp_of(m) == stamp, start, timeout)
                for name, start in marks.items()}

    def marks(self, outputs=('completed_map', 'goal_likelihood')) -> dict:
        return {name: self.inbox[name].mark() for name in outputs}

    def publish_layer_set(self, msgs: dict, outputs=('completed_map', 'goal_likelihood'),
                          timeout: float = TIMEOUT) -> dict:
        """Publish one layer grid per topic ({topic: grid}, one stamp); -> the outputs for it."""
        for topic in msgs:
            self.wait_connected(self.layer_pubs[topic])
        marks = {name: self.inbox[name].mark() for name in outputs}
        for topic, msg in msgs.items():
            self.layer_pubs[topic].publish(msg)
        return self.outputs_for(stamp_of(next(iter(msgs.values()))), marks, timeout)

    def set_parameters(self, node_name: str, timeout: float = TIMEOUT, **values) -> list:
        """What `ros2 param set` does: the node's SetParameters service; -> [SetParametersResult].
        node_name: relative to the run's namespace ('completer', 'r1/completer')."""
        client = self.node.create_client(SetParameters, f'{node_name}/set_parameters')
        try:
            assert client.wait_for_service(timeout_sec=timeout), f'{node_name} offers no parameters'
            request = SetParameters.Request(
                parameters=[Parameter(k, value=v).to_parameter_msg() for k, v in values.items()])
            return result_of(client.call_async(request), timeout).results
        finally:
            self.node.destroy_client(client)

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
