"""The robot's pose as localizers publish it, for the node's goal pose: subscribed with the type and
the QoS its publishers offer, and judged stale as fits its source. Where tf2_ros can be imported (a
ROS install; there are no tf2 wheels for a venv), tf too: a pose in another frame is transformed into
the map's, and with no pose on the topic the robot is robot_base_frame looked up in the map frame."""
import threading

from geometry_msgs.msg import PoseStamped, PoseWithCovarianceStamped
from nav_msgs.msg import Odometry
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.time import Time

from fastmap_ros.completion.goal_pose import world_to_cell

# robot_pose_type -> (message class, the pose in it)
POSE_TYPES = {'PoseStamped': (PoseStamped, lambda m: m.pose),
              'PoseWithCovarianceStamped': (PoseWithCovarianceStamped, lambda m: m.pose.pose),
              'Odometry': (Odometry, lambda m: m.pose.pose)}
POSE_TYPE_NAMES = {f'{cls.__module__.split(".")[0]}/msg/{name}': name for name, (cls, _) in POSE_TYPES.items()}
# best effort takes reliable and best-effort publishers alike (odometry is often best effort) ...
POSE_QOS = QoSProfile(depth=5, history=HistoryPolicy.KEEP_LAST, reliability=ReliabilityPolicy.BEST_EFFORT,
                      durability=DurabilityPolicy.VOLATILE)
# ... but a latched publisher (AMCL's amcl_pose: reliable, transient local, published on change) gives
# its last pose to a late subscriber only when that one asks for transient local too
LATCHED_POSE_QOS = QoSProfile(depth=1, history=HistoryPolicy.KEEP_LAST, reliability=ReliabilityPolicy.RELIABLE,
                              durability=DurabilityPolicy.TRANSIENT_LOCAL)
PROBE_PERIOD_S = 1.0  # how often the publishers' types and QoS are looked at again


def load_tf(node):
    """-> (tf2_ros module, a Buffer fed by a TransformListener on node), or None without tf2_ros."""
    try:
        import tf2_ros
    except ImportError:
        return None
    buffer = tf2_ros.Buffer()
    return tf2_ros, buffer, tf2_ros.TransformListener(buffer, node)


def apply_transform(transform, x: float, y: float) -> tuple:
    """(x, y, 0) carried through a geometry_msgs/Transform: its rotation, then its translation."""
    q, t = transform.rotation, transform.translation
    # v' = v + 2 w (u x v) + 2 u x (u x v), u = (qx, qy, qz), v = (x, y, 0)
    cx, cy, cz = q.y * 0.0 - q.z * y, q.z * x - q.x * 0.0, q.x * y - q.y * x
    dx, dy = q.y * cz - q.z * cy, q.z * cx - q.x * cz
    return x + 2.0 * (q.w * cx + dx) + t.x, y + 2.0 * (q.w * cy + dy) + t.y


class RobotPoseSource:
    """The latest robot pose on one topic. start() subscribes (and probes the publishers every
    PROBE_PERIOD_S), stop() unsubscribes; cell() says where the robot stands on a map, or why not.

    warn(key, status, line): the node's report of a problem with the input; throttle: its
    logs.Throttle; timeout_s: robot_pose_timeout_s (a latched source is never stale)."""

    def __init__(self, node, topic: str, wanted: str, timeout_s: float, warn, throttle,
                 base_frame: str = 'base_link', transform_tolerance_s: float = 0.5):
        """base_frame, transform_tolerance_s: robot_base_frame and transform_tolerance, for tf."""
        self._node, self.topic, self._wanted = node, node.resolve_topic_name(topic), wanted
        self.timeout_s = timeout_s
        self.base_frame, self.transform_tolerance_s = base_frame, transform_tolerance_s
        self._tf = None  # (tf2_ros, Buffer, TransformListener) once started, where tf2_ros imports
        self._warn, self._throttle = warn, throttle
        self._lock = threading.Lock()
        self._pose = None  # (frame_id, x, y, stamp in ns, from a latched on-change source)
        self.type_name = None  # the robot_pose_type subscribed (auto: once a publisher shows its type)
        self._latched = False  # subscribed with LATCHED_POSE_QOS
        self._sub = self._timer = None

    @property
    def has_tf(self) -> bool:
        return self._tf is not None

    def start(self):
        if self._tf is None:
            self._tf = load_tf(self._node)
        self.probe()
        self._timer = self._node.create_timer(PROBE_PERIOD_S, self.probe)

    def stop(self):
        if self._timer is not None:
            self._node.destroy_timer(self._timer)
        if self._sub is not None:
            self._node.destroy_subscription(self._sub)
        self._sub = self._timer = None

    @property
    def latest(self):
        """(frame_id, x, y, stamp in ns, latched) of the latest pose received, or None."""
        with self._lock:
            return self._pose

    def _subscribe(self, type_name: str, latched: bool):
        """latched: the publisher sends on change and keeps its last pose (transient local), so a
        pose from it never goes stale while the robot stands; otherwise timeout_s applies.
        Replaces the subscription there was."""
        cls, pose_of = POSE_TYPES[type_name]
        if self._sub is not None:
            self._node.destroy_subscription(self._sub)
        self.type_name, self._latched = type_name, latched
        clock = self._node.get_clock()

        def on_pose(msg):
            position = pose_of(msg).position
            stamp = msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec
            if stamp == 0:  # unstamped: its age counts from its arrival
                stamp = clock.now().nanoseconds
            with self._lock:
                self._pose = (msg.header.frame_id, position.x, position.y, stamp, latched)

        self._sub = self._node.create_subscription(cls, self.topic, on_pose,
                                                   LATCHED_POSE_QOS if latched else POSE_QOS)

    def probe(self):
        """Subscribe to the robot pose as its publishers offer it: with the type they carry (wanted
        'auto', else the one set, at once, best effort) and latched (LATCHED_POSE_QOS) where every
        publisher of that type offers reliable, transient local delivery (AMCL), else best effort,
        volatile; again when that changes."""
        infos = self._node.get_publishers_info_by_topic(self.topic)
        types = {info.topic_type for info in infos}
        known = sorted(POSE_TYPE_NAMES[t] for t in types if t in POSE_TYPE_NAMES)
        name = self._wanted if self._wanted != 'auto' else (known[0] if known else None)
        if name is None:
            if types:
                count = self._throttle.ready('robot_pose_type', 30.0)
                if count is not None:
                    self._node.get_logger().warning(
                        f'{self.topic} carries {", ".join(sorted(types))}: not a robot pose type '
                        f'({", ".join(POSE_TYPES)}); not subscribed')
            return
        offered = [i.qos_profile for i in infos if POSE_TYPE_NAMES.get(i.topic_type) == name]
        latched = bool(offered) and all(q.durability == DurabilityPolicy.TRANSIENT_LOCAL and
                                        q.reliability == ReliabilityPolicy.RELIABLE for q in offered)
        if self._sub is not None and (self.type_name, self._latched) == (name, latched):
            return
        self._subscribe(name, latched)
        self._node.get_logger().info(f'robot pose: {name} on {self.topic} '
                                     f'({"latched, on change: never stale" if latched else "best effort"})')

    def age_s(self):
        """Seconds since the latest pose's stamp (node clock), or None without one."""
        pose = self.latest
        return None if pose is None else (self._node.get_clock().now().nanoseconds - pose[3]) / 1e9

    def describe(self) -> str:
        """The latest pose for diagnostics: 'x, y in frame', 'tf <base frame>', or 'none'."""
        pose = self.latest
        if pose:
            return f'{pose[1]:.2f}, {pose[2]:.2f} in {pose[0]!r}'
        return f'tf {self.base_frame}' if self._tf is not None else 'none'

    def _lookup(self, target: str, source: str):
        """-> tf's latest transform target <- source, or the reason there is none."""
        tf2_ros, buffer, _ = self._tf
        try:
            return buffer.lookup_transform(target, source, Time()), ''
        except tf2_ros.TransformException as e:
            return None, f'{type(e).__name__}: {e}'

    def _from_tf(self, frame_id):
        """The robot as tf has it (robot_base_frame in the map frame), or (None, why not)."""
        found, problem = self._lookup(frame_id, self.base_frame)
        if found is None:
            self._warn('robot_tf', 'no robot pose from tf',
                       f'no pose on {self.topic} and no tf {frame_id!r} <- {self.base_frame!r} ({problem}): '
                       'ranking without it')
            return None, 'none'
        age = (self._node.get_clock().now().nanoseconds
               - (found.header.stamp.sec * 10**9 + found.header.stamp.nanosec)) / 1e9
        if age > self.transform_tolerance_s:
            self._warn('robot_tf_stale', 'robot pose from tf too old',
                       f'tf {frame_id!r} <- {self.base_frame!r} is {age:.2f} s old (transform_tolerance '
                       f'{self.transform_tolerance_s:g}): ranking without it')
            return None, 'stale'
        return apply_transform(found.transform, 0.0, 0.0), 'used'

    def cell(self, info, frame_id):
        """-> ((x, y) of the robot in the map's frame or None, why: used / none / stale / off_map / frame)."""
        pose = self.latest
        if pose is None:
            if self._tf is not None and frame_id:
                return self._on_map(info, *self._from_tf(frame_id))
            return None, 'none'
        frame, x, y, stamp, latched = pose
        if self.timeout_s > 0 and not latched:  # a latched source sends on change only
            age = (self._node.get_clock().now().nanoseconds - stamp) / 1e9
            if age > self.timeout_s:
                self._warn('robot_stale', 'robot pose too old',
                           f'robot pose on {self.topic} is {age:.1f} s old (robot_pose_timeout_s '
                           f'{self.timeout_s:g}): ranking without it')
                return None, 'stale'
        if frame and frame_id and frame != frame_id:
            found, problem = self._lookup(frame_id, frame) if self._tf is not None else (None, 'no tf2_ros')
            if found is None:
                self._warn('robot_frame', 'robot pose frame differs from the map frame',
                           f'robot pose in frame {frame!r}, the map is in {frame_id!r}: '
                           f'ranking without it ({problem})')
                return None, 'frame'
            x, y = apply_transform(found.transform, x, y)
        return self._on_map(info, (x, y), 'used')

    def _on_map(self, info, xy, use):
        """(xy, use) where xy lies on the map, else (None, 'off_map') with a warning."""
        if xy is None:
            return None, use
        x, y = xy
        row, col = world_to_cell(info, x, y)
        if not (-0.5 <= row < info.height - 0.5 and -0.5 <= col < info.width - 0.5):
            self._warn('robot_off_map', 'robot pose off the map',
                       f'robot pose ({x:.2f}, {y:.2f}) lies off the map ({info.width} x {info.height} '
                       f'cells of {info.resolution:g} m): ranking without it')
            return None, 'off_map'
        return (x, y), 'used'
