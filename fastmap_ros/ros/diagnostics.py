"""The node's /diagnostics: one DiagnosticStatus named after the node's fully qualified name, so that
namespaced nodes report apart, WARN while the input comes faster than the node completes it."""
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue

from fastmap_ros.ros.logs import suppressed

LEVEL_NAMES = {DiagnosticStatus.OK: 'OK', DiagnosticStatus.WARN: 'WARN', DiagnosticStatus.ERROR: 'ERROR'}
HARDWARE_ID = 'fastmap_ros'


def status_name(node) -> str:
    """'fastmap_ros: /r1/completer': the package and the node's fully qualified name."""
    return f'{HARDWARE_ID}: {node.get_fully_qualified_name()}'


class DiagnosticsPublisher:
    """Publishes the node's status on its /diagnostics publisher; throttle: its logs.Throttle."""

    def __init__(self, node, publisher, throttle):
        self._node, self._pub, self._throttle = node, publisher, throttle

    def publish(self, level, message: str, values: dict, behind: bool = False, behind_line: str = ''):
        """behind: the input comes faster than the node completes it; an OK status then turns WARN
        with behind_line (logged, throttled): the input's own problems come first."""
        if behind and level == DiagnosticStatus.OK:
            level, message = DiagnosticStatus.WARN, behind_line
            count = self._throttle.ready('behind')
            if count is not None:
                self._node.get_logger().warning(behind_line + suppressed(count))
        status = DiagnosticStatus(level=level, name=status_name(self._node), message=message,
                                  hardware_id=HARDWARE_ID,
                                  values=[KeyValue(key=k, value=v) for k, v in values.items()])
        array = DiagnosticArray(status=[status])
        array.header.stamp = self._node.get_clock().now().to_msg()
        try:
            self._pub.publish(array)
        except Exception:  # publisher gone during shutdown
            pass
