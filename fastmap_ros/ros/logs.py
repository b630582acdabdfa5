"""Log lines of the node: throttled per kind of problem, and the package's Python logging on /rosout."""
import logging
import threading
import time
import traceback

WARN_THROTTLE_S = 2.0  # one log line per kind of bad input (or repeated error) in this time
ERROR_REPEAT_S = 10.0  # a repeated worker error (traceback logged once) is logged again after this
MAX_KNOWN_ERRORS = 64  # worker errors whose traceback has been logged, remembered


class Throttle:
    """Log lines per key (a kind of problem): the first one at once, then at most one per period;
    thread-safe. Keys are remembered in insertion order, at most MAX_KNOWN_ERRORS of them."""

    def __init__(self, clock=time.monotonic):
        self._clock = clock  # seconds, monotonic (tests give a clock of their own)
        self._lock = threading.Lock()
        self._last = {}  # key -> [monotonic time of the last line, occurrences not logged since]
        self._tracebacks = {}  # keys whose traceback was logged (an ordered set)

    def ready(self, key, period=WARN_THROTTLE_S):
        """-> None: stay quiet; else the number of occurrences not logged since the last line."""
        now = self._clock()
        with self._lock:
            entry = self._last.get(key)
            if entry is not None and now - entry[0] < period:
                entry[1] += 1
                return None
            self._last.pop(key, None)
            self._last[key] = [now, 0]
            while len(self._last) > MAX_KNOWN_ERRORS:
                del self._last[next(iter(self._last))]
            return entry[1] if entry is not None else 0

    def first(self, key) -> bool:
        """True the first time a key is seen (its traceback is to be logged)."""
        with self._lock:
            if key in self._tracebacks:
                return False
            self._tracebacks[key] = None
            while len(self._tracebacks) > MAX_KNOWN_ERRORS:
                del self._tracebacks[next(iter(self._tracebacks))]
            return True


def suppressed(count) -> str:
    return f' ({count} more since the last such line)' if count else ''


def error_key(e: BaseException) -> tuple:
    """What makes two worker errors 'the same': exception type and where it was raised."""
    frames = traceback.extract_tb(e.__traceback__)
    where = (frames[-1].filename, frames[-1].lineno) if frames else ('', 0)
    return (type(e).__name__,) + where


class RosLogHandler(logging.Handler):
    """Python logging records (the package's loggers: backends, ONNX Runtime preparation) to a node's
    logger, so they reach /rosout and rqt_console as well as the console."""

    def __init__(self, node_logger):
        super().__init__()
        self.node_logger = node_logger

    def emit(self, record):
        # one call line per severity: rclpy's logger refuses another severity from the same line
        try:
            text, level, log = self.format(record), record.levelno, self.node_logger
            if level >= logging.CRITICAL:
                log.fatal(text)
            elif level >= logging.ERROR:
                log.error(text)
            elif level >= logging.WARNING:
                log.warning(text)
            elif level >= logging.INFO:
                log.info(text)
            else:
                log.debug(text)
        except Exception:  # e.g. the context is shut down: /rosout is gone, say it on stderr
            self.handleError(record)


PACKAGE_LOGGER = 'fastmap_ros'  # the Python logger the package's modules log to
