"""The environment every test and child process runs in: ROS domains claimed per host with a lock
each, a whitelisted ROS environment, and the package's own variables cleared.

A domain is claimed with an exclusive flock on a file named after it in LOCK_DIR, held until this
process ends (the kernel drops it then, also after a crash), so two test runs on one host never
share a domain, whatever their process ids."""
import fcntl
import os
import tempfile

LOCK_DIR = os.path.join(tempfile.gettempdir(), 'fastmap_ros_test_domains')
DOMAINS = range(1, 102)  # the documented safe range 0..101 on Linux, 0 (everyone's default) left out
# ROS variables a test run sets; every other ROS_*, RMW_*, RCUTILS_* and DDS variable is removed, so
# a developer's shell (another domain, discovery range, RMW, a Fast DDS profile) does not leak in
ROS_PREFIXES = ('ROS_', 'RMW_', 'RCUTILS_', 'FASTRTPS_', 'FASTDDS_', 'CYCLONEDDS_', 'ZENOH_')
PACKAGE_VARIABLES = ('FASTMAP_BACKEND', 'FASTMAP_CACHE')  # set by environment(), never inherited
_held = {}  # domain -> open lock file


def claim_domain(avoid=()) -> int:
    """-> a ROS domain no other process on this host holds (nor this one), locked until exit."""
    os.makedirs(LOCK_DIR, exist_ok=True)
    start = os.getpid() % len(DOMAINS)  # runs started together try different domains first
    for k in range(len(DOMAINS)):
        domain = DOMAINS[(start + k) % len(DOMAINS)]
        if domain in _held or domain in avoid:
            continue
        f = open(os.path.join(LOCK_DIR, f'{domain}.lock'), 'a')
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            f.close()
            continue
        _held[domain] = f
        return domain
    raise RuntimeError(f'every ROS domain in {DOMAINS.start}..{DOMAINS.stop - 1} is taken on this host')


def environment(domain: int, cache_dir: str, log_dir: str) -> dict:
    """-> {name: value or None (removed)}: the whitelisted ROS environment and the package's."""
    env = {k: None for k in os.environ if k.startswith(ROS_PREFIXES) or k in PACKAGE_VARIABLES}
    env.update({
        'RMW_IMPLEMENTATION': 'rmw_fastrtps_cpp',
        'ROS_DOMAIN_ID': str(domain),
        'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST',
        'RCUTILS_CONSOLE_OUTPUT_FORMAT': '[{severity}] [{time}] [{name}]: {message}',
        'RCUTILS_COLORIZED_OUTPUT': '0',
        'ROS_LOG_DIR': log_dir,
        'FASTMAP_CACHE': cache_dir,  # exports and auto's decisions of this run only
    })
    return env


def apply(env: dict, monkeypatch):
    for k, v in env.items():
        if v is None:
            monkeypatch.delenv(k, raising=False)
        else:
            monkeypatch.setenv(k, v)
