"""The environment every test and child process runs in: ROS domains claimed per host with a lock
each, a ROS namespace of the run's own, a whitelisted ROS environment, and the package's own
variables cleared.

A domain is claimed with an exclusive flock on a file named after it in LOCK_DIR, so two test runs
on one host never share a domain, whatever their process ids. The run's own domain is held until the
process ends (the kernel drops it then, also after a crash); a domain a test claims for its child
processes is released once the test has run (released_after(): conftest wraps each test's call in
it), when its children have exited, so a run holds a few domains at a time, not one per test. A run
never claims a domain twice (a node an earlier test left may be on it): other runs reuse them.

Every ROS name the run creates carries a per-run prefix as well, so that two runs that did end up on
one domain (in containers with a /tmp, and so domain locks, of their own) still do not talk to each
other's nodes: conftest makes the run's namespace at import (new_namespace(): /fastmap_test_<pid of
the pytest process>_<random>) and exports it as $FASTMAP_TEST_NS, which run_namespace() reads (in
the pytest process, in child processes and in helpers outside pytest, which get one of their own).
Nodes are created in it (node_options() in-process; node_process.Process moves the child
completer's namespace under it, `__ns:=/r1` to `<namespace>/r1`), and tests give topic and service
names relative, so that they resolve in it. The node's /diagnostics is absolute (as nav2's): a
remap (remaps()) moves it to <namespace>/diagnostics. Only the system topics /rosout and
/parameter_events stay at the root."""
import contextlib
import fcntl
import os
import secrets
import tempfile

LOCK_DIR = os.path.join(tempfile.gettempdir(), 'fastmap_ros_test_domains')
DOMAINS = range(1, 102)  # the documented safe range 0..101 on Linux, 0 (everyone's default) left out
# ROS variables a test run sets; every other ROS_*, RMW_*, RCUTILS_* and DDS variable is removed, so
# a developer's shell (another domain, discovery range, RMW, a Fast DDS profile) does not leak in
ROS_PREFIXES = ('ROS_', 'RMW_', 'RCUTILS_', 'FASTRTPS_', 'FASTDDS_', 'CYCLONEDDS_', 'ZENOH_')
PACKAGE_VARIABLES = ('FASTMAP_BACKEND', 'FASTMAP_CACHE')  # set by environment(), never inherited
NAMESPACE_VARIABLE = 'FASTMAP_TEST_NS'  # the run's ROS namespace, set by environment()
_held = {}  # domain -> open lock file
_scopes = []  # lists of the domains claimed inside each released_after(), innermost last
# domains this process claimed before: never claimed again by it, since a node an earlier test left
# running (in this run's namespace) may still be on one; another run may take them once released
_used = set()


def new_namespace() -> str:
    """A ROS namespace of this process's own: its pid, and a random part, since pids repeat across
    containers (which share a host's network, but not its /tmp and so not its domain locks)."""
    return f'/fastmap_test_{os.getpid()}_{secrets.token_hex(3)}'


_OWN_NAMESPACE = new_namespace()  # of a process that no test run exported one to (a benchmark)


def run_namespace() -> str:
    """The run's ROS namespace ($FASTMAP_TEST_NS, which conftest sets at import); outside a test
    run, this process's own."""
    return os.environ.get(NAMESPACE_VARIABLE) or _OWN_NAMESPACE


def remaps() -> list:
    """--ros-args rules that move the absolute names a node publishes into the run's namespace:
    /diagnostics (the completer's, absolute as nav2's) to <namespace>/diagnostics."""
    return ['-r', f'/diagnostics:={run_namespace()}/diagnostics']


def node_options() -> dict:
    """Keyword arguments of an in-process rclpy Node (CompleterNode passes them on) that put it
    into the run's namespace, its /diagnostics included."""
    return {'namespace': run_namespace(), 'cli_args': ['--ros-args', *remaps()]}


def logger_name(name: str) -> str:
    """The logger name of node `name` ('completer', 'r1.completer') in the run's namespace, as log
    lines and /rosout give it: 'fastmap_test_<pid>_<random>.completer'."""
    return f'{run_namespace().strip("/").replace("/", ".")}.{name}'


def claim_domain(avoid=()) -> int:
    """-> a ROS domain no other process on this host holds (nor this one), locked until exit."""
    os.makedirs(LOCK_DIR, exist_ok=True)
    start = os.getpid() % len(DOMAINS)  # runs started together try different domains first
    for k in range(len(DOMAINS)):
        domain = DOMAINS[(start + k) % len(DOMAINS)]
        if domain in _held or domain in _used or domain in avoid:
            continue
        f = open(os.path.join(LOCK_DIR, f'{domain}.lock'), 'a')
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            f.close()
            continue
        _held[domain] = f
        _used.add(domain)
        if _scopes:
            _scopes[-1].append(domain)
        return domain
    raise RuntimeError(f'every ROS domain in {DOMAINS.start}..{DOMAINS.stop - 1} is taken on this host')


def release_domain(domain: int):
    """Give a claimed domain back (its lock dropped): another run may claim it now."""
    f = _held.pop(domain, None)
    if f is not None:
        fcntl.flock(f, fcntl.LOCK_UN)
        f.close()


@contextlib.contextmanager
def released_after():
    """The domains claimed inside are released at its end (a test's call: its children have exited
    and its clients closed in its own finally blocks)."""
    claimed = []
    _scopes.append(claimed)
    try:
        yield claimed
    finally:
        _scopes.remove(claimed)
        for domain in claimed:
            release_domain(domain)


def environment(domain: int, cache_dir: str, log_dir: str, namespace: str) -> dict:
    """-> {name: value or None (removed)}: the whitelisted ROS environment, the package's and the
    run's namespace."""
    env = {k: None for k in os.environ if k.startswith(ROS_PREFIXES) or k in PACKAGE_VARIABLES}
    env.update({
        'RMW_IMPLEMENTATION': 'rmw_fastrtps_cpp',
        'ROS_DOMAIN_ID': str(domain),
        'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST',
        'RCUTILS_CONSOLE_OUTPUT_FORMAT': '[{severity}] [{time}] [{name}]: {message}',
        'RCUTILS_COLORIZED_OUTPUT': '0',
        'ROS_LOG_DIR': log_dir,
        'FASTMAP_CACHE': cache_dir,  # exports and auto's decisions of this run only
        NAMESPACE_VARIABLE: namespace,
    })
    return env


def apply(env: dict, monkeypatch):
    for k, v in env.items():
        if v is None:
            monkeypatch.delenv(k, raising=False)
        else:
            monkeypatch.setenv(k, v)
