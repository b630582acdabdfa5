"""The node's guidance outputs of one completion: goal_pose, frontiers and goal_status (JSON), and the
completed map and goal likelihood as images; with the memory of where the robot stood and which
exploring poses it reached, kept per goal."""
import array
import json
import math
import threading
import time

from geometry_msgs.msg import Pose, PoseArray, PoseStamped
from sensor_msgs.msg import Image
from std_msgs.msg import String

from fastmap_ros.completion.colors import labels_to_rgb, percent_to_rgb
from fastmap_ros.completion.goal_pose import cell_to_world, plan_for_result, pose_is_news, ScoreWeights
from fastmap_ros.completion.goals import format_goal
from fastmap_ros.completion.topics import COMPLETED_MAP, GOAL_STATUS

MAX_VISITED = 5000  # robot positions remembered per goal while looking for it (the oldest dropped)
MOVED_M = 0.05  # a robot position is remembered when it is this far from the last one
IMAGES = (COMPLETED_MAP, 'goal_likelihood')


def pose_of(info, candidate) -> Pose:
    """The map pose of a goal_pose candidate (cell and yaw)."""
    x, y, yaw = cell_to_world(info, candidate.row, candidate.col, candidate.yaw)
    pose = Pose()
    pose.position.x, pose.position.y = x, y
    pose.orientation.z, pose.orientation.w = math.sin(yaw / 2), math.cos(yaw / 2)
    return pose


def image_of(rgb, header) -> Image:
    """sensor_msgs/Image rgb8 of an (H, W, 3) uint8 array."""
    return Image(header=header, height=rgb.shape[0], width=rgb.shape[1], encoding='rgb8',
                 step=3 * rgb.shape[1], data=array.array('B', rgb.tobytes()))


class GuidancePublisher:
    """Publishes what is switched on (publish_goal_pose, publish_images) under the node's outputs.

    publisher(msg_type, name): creates a latched output publisher (name relative to output_prefix);
    robot_cell(info, frame_id) -> ((x, y) or None, why): the robot's position on the map."""

    def __init__(self, publisher, params: dict, layer_names, robot_cell):
        self._layer_names, self._robot_cell = layer_names, robot_cell
        self._lock = threading.Lock()
        self.publishers = {}  # relative topic name -> publisher
        if params['publish_goal_pose']:
            self.publishers['goal_pose'] = publisher(PoseStamped, 'goal_pose')
            self.publishers['frontiers'] = publisher(PoseArray, 'frontiers')
            self.publishers[GOAL_STATUS] = publisher(String, GOAL_STATUS)
        if params['publish_images']:
            for name in IMAGES:
                self.publishers[f'{name}/image'] = publisher(Image, f'{name}/image')
        self.weights = ScoreWeights().with_settings(params)
        self.min_change_m = params['goal_pose_min_change_m']
        self.state = 'none'  # goal_status's state at the last completion
        self._sent = None  # (goals, state, x, y) of the last goal_pose published
        # while looking for the goals: (goals, where the robot stood at each completion, the exploring
        # poses it reached, the seen-goal poses it reached without finding the goal), each [(x, y), ...];
        # goal_pose drops the candidates near the first two, and the goal cells near the third
        self._visited = ((), [], [], [])

    def set_weights(self, values: dict):
        """Goal-pose score settings (goal_pose.SETTING_FIELDS) changed at run time."""
        with self._lock:
            self.weights = self.weights.with_settings(values)

    def forget(self):
        """The goal changed: where the robot stood and looked counts for one goal only."""
        with self._lock:
            self._visited = ((), [], [], [])

    def publish(self, result, header):
        """The goal pose, the ranked frontiers and the images of one completion; their cost goes into
        the result's timings (goal_pose_ms, images_ms)."""
        t0 = time.perf_counter()
        if 'goal_pose' in self.publishers:
            self._publish_goal(result, header)
            result.timings['goal_pose_ms'] = (time.perf_counter() - t0) * 1e3
        t0 = time.perf_counter()
        images = False
        for name, grid, colour in ((COMPLETED_MAP, result.labels, labels_to_rgb),
                                   ('goal_likelihood', result.goal_percent, percent_to_rgb)):
            if f'{name}/image' in self.publishers:
                # image row 0 is the top: the map's far edge (north up)
                self.publishers[f'{name}/image'].publish(image_of(colour(grid[::-1]), header))
                images = True
        if images:
            result.timings['images_ms'] = (time.perf_counter() - t0) * 1e3

    def _publish_goal(self, result, header):
        """frontiers with each completion that has a goal; goal_pose when goal_pose.pose_is_news says
        so (moved more than goal_pose_min_change_m, the goal or the state changed, or the robot has
        reached the pose sent last); goal_status (JSON) with each completion."""
        with self._lock:
            weights, min_change = self.weights, self.min_change_m
        status = {'state': 'none', 'goal': format_goal(result.goals, self._layer_names)}
        if result.goals:
            robot, use = self._robot_cell(result.info, header.frame_id)
            sent = self._sent if self._sent is not None and self._sent[0] == result.goals else None
            # commitment to the frontier pose sent last (goal_commit_m), for the same goals
            previous = sent[2:] if sent is not None and sent[1] == 'exploring' else None
            seen = sent[2:] if sent is not None and sent[1] == 'seen' else None
            visited, spent, refuted = self._remember(result.goals, robot, previous, seen, min_change)
            plan = plan_for_result(result, robot, weights, previous, visited, spent, refuted)
            poses = PoseArray(header=header, poses=[pose_of(result.info, c) for c in plan.candidates])
            self.publishers['frontiers'].publish(poses)
            status['robot_pose'] = use
            status.update(track_m=round(plan.track_m, 2), guidance=round(plan.guidance, 3))
            if plan.pose is not None:
                pose = pose_of(result.info, plan.pose)
                x, y = pose.position.x, pose.position.y
                state = 'seen' if plan.goal_seen else 'exploring'
                # strict JSON: a score or distance that is not finite (no robot pose) is null
                status.update(state=state, x=round(x, 3), y=round(y, 3),
                              score=round(plan.pose.score, 3) if math.isfinite(plan.pose.score) else None,
                              gain=round(plan.pose.gain, 3),
                              distance_m=round(plan.pose.distance_m, 3) if math.isfinite(plan.pose.distance_m)
                              else None)
                send = pose_is_news(self._sent, result.goals, state, (x, y), robot, min_change)
                if send:
                    self.publishers['goal_pose'].publish(PoseStamped(header=header, pose=pose))
                    self._sent = (result.goals, state, x, y)
                status['goal_pose_sent'] = send
        if status['state'] == 'none':
            self._sent = None  # whatever comes next is sent
            if result.goals:
                status['reason'] = plan.reason
        status['stamp'] = [header.stamp.sec, header.stamp.nanosec]
        self.publishers[GOAL_STATUS].publish(String(data=json.dumps(status, allow_nan=False)))
        self.state = status['state']

    def _remember(self, goals, robot_xy, previous_xy, seen_xy, arrived_m) -> tuple:
        """(where the robot stood, the exploring poses it reached, the seen-goal poses it reached)
        so far while looking for goals: robot_xy (None: unknown) added when it is more than MOVED_M
        from the last; previous_xy (the exploring pose sent last, or None) and seen_xy (the seen-goal
        pose sent last, or None) when the robot stands within arrived_m of it: a robot that reached a
        seen goal and still looks did not find it there. A goal change (forget()) starts anew."""
        with self._lock:
            if self._visited[0] != tuple(goals):
                self._visited = (tuple(goals), [], [], [])
            _, visited, spent, refuted = self._visited
        if robot_xy is not None:
            if not visited or math.dist(visited[-1], robot_xy) > MOVED_M:
                visited.append(tuple(robot_xy))
                del visited[:-MAX_VISITED]
            for reached, into in ((previous_xy, spent), (seen_xy, refuted)):
                if reached is not None and math.dist(reached, robot_xy) <= arrived_m and tuple(reached) not in into:
                    into.append(tuple(reached))
                    del into[:-MAX_VISITED]
        return visited, spent, refuted
