"""Every user-facing default of fastmap_ros, with its range and one line of help: the one home that
the node's parameter declarations, the command lines' options and params/completer.yaml come from
(test/test_settings.py checks the YAML and the node against it).

This module imports nothing of the package, so every layer may read it.
"""
from dataclasses import dataclass

# The node's default names are relative (as nav2's are), so a namespace (`-r __ns:=/robot1`, a launch
# file's) moves every topic and the service; in the root namespace they resolve to /fastmap/...,
# the names that bags and the offline tools use (absolute()).
INPUT_TOPIC_NAME = 'fastmap/semantic_map'
GOAL_TOPIC_NAME = 'fastmap/goal'
OUTPUT_PREFIX_NAME = 'fastmap'
ROBOT_POSE_TOPIC_NAME = 'fastmap/robot_pose'
OCCUPANCY_TOPIC_NAME = 'map'  # slam_toolbox's and map_server's, in the node's namespace


def absolute(name: str) -> str:
    """A node's relative name as it resolves in the root namespace ('fastmap/goal' -> '/fastmap/goal');
    what the offline tools use, since a bag's topics are fully qualified."""
    return name if name.startswith('/') else '/' + name


INPUT_TOPIC = absolute(INPUT_TOPIC_NAME)
GOAL_TOPIC = absolute(GOAL_TOPIC_NAME)
OUTPUT_PREFIX = absolute(OUTPUT_PREFIX_NAME)
BACKENDS = ('auto', 'torch', 'torch-bf16', 'onnx', 'onnx-int8')
INPUT_FORMATS = ('labels', 'layers', 'occupancy')
DURABILITIES = ('volatile', 'transient_local')
GAIN_STATS = ('max', 'mean', 'region')
GOAL_LIKELIHOODS = ('prior', 'fused', 'marginal')
ROBOT_POSE_TYPES = ('auto', 'PoseStamped', 'PoseWithCovarianceStamped', 'Odometry')


@dataclass(frozen=True)
class Setting:
    name: str  # the node's parameter name; command-line options are --name-with-dashes
    default: object
    help: str
    lo: object = None  # numeric range, inclusive (None: unbounded on that side)
    hi: object = None
    choices: tuple = None  # the allowed values of a string setting
    runtime: bool = False  # the node applies a new value while it runs
    node_only: bool = False  # a node parameter only (transport), not an option of the offline tools

    def check(self, value):
        """-> value; ValueError naming the setting and what it allows when it is out of range."""
        if self.choices is not None and value not in self.choices:
            raise ValueError(f'{self.name} must be one of {self.choices}, not {value!r}')
        if self.lo is not None and value < self.lo or self.hi is not None and value > self.hi:
            raise ValueError(f'{self.name} must be in {self.lo}..{self.hi}, got {value!r}')
        return value


SETTINGS = (
    Setting('model_path', '', 'FastMap model (.safetensors); empty: the shipped default.'),
    Setting('threads', 2, 'CPU threads for inference.', lo=1, hi=64),
    Setting('backend', 'auto',
            'Inference backend: torch, torch-bf16 (the transformer in bfloat16: fast on CPUs with AMX '
            'or AVX-512 BF16), onnx (ONNX Runtime fp32), onnx-int8 (dynamic int8), or auto '
            '(fastest that passes the accuracy gate). An ONNX export not cached yet is made in a child '
            'process (the node runs on torch meanwhile) and cached in the user cache folder.', choices=BACKENDS),
    Setting('context_decoder', True,
            "true: decode masked cells with the model file's context decoder, which also sees the "
            'observed cells around each patch and their nearest fill (no effect with a model that has '
            "none); false: the tokenizer's patch decoder only, as in the paper.", runtime=True),
    Setting('house_completion', True,
            "true: unseen cells farther than 1 m from what was seen are decided by the model file's "
            'house-scale completion, which sees the whole map (from nearest fill, with its per-layer '
            "thresholds; no effect with a model that has none); false: FastMap's 224 x 224 windows alone.",
            runtime=True),
    Setting('input_format', 'labels',
            'labels: one label grid (-1 unknown, 0 empty, 1+i layer i) on input_topic; layers: one '
            '0..100 percent grid per layer on input_topic/<layer>, all with one stamp; occupancy: a robot '
            "stack's maps, an occupancy grid (0 free, 100 occupied, -1 unknown; slam_toolbox's /map) on "
            'occupancy_topic for the geometry and 0..100 category grids on input_topic/<layer> for any '
            'subset of the layers, each at its own resolution and origin (the latest of each).',
            choices=INPUT_FORMATS),
    Setting('input_topic', INPUT_TOPIC_NAME,
            "Input map topic (or the layer topics' prefix); relative names resolve in the node's namespace."),
    Setting('occupancy_topic', OCCUPANCY_TOPIC_NAME,
            "input_format occupancy: the occupancy grid (nav_msgs/OccupancyGrid, read with "
            'occupancy_free_thresh and occupancy_occupied_thresh) whose geometry the completion has.',
            node_only=True),
    Setting('occupancy_durability', 'transient_local',
            'QoS durability of occupancy_topic: transient_local (latched, as slam_toolbox and map_server '
            "publish it and nav2's static layer reads it) or volatile.", choices=DURABILITIES, node_only=True),
    Setting('goal_topic', GOAL_TOPIC_NAME, 'std_msgs/String goal category names.'),
    Setting('output_prefix', OUTPUT_PREFIX_NAME,
            "Prefix of the output topics and the service; relative: in the node's namespace."),
    Setting('input_durability', 'volatile',
            'Input QoS durability: volatile, or transient_local for latched map publishers.',
            choices=DURABILITIES, node_only=True),
    Setting('goal_durability', 'volatile',
            'Goal QoS durability: volatile, or transient_local to also take a goal a latched publisher '
            'sent before the node subscribed.', choices=DURABILITIES, node_only=True),
    Setting('publish_layers', False, 'Also publish completed_map/<layer> percent grids.'),
    Setting('window_overlap', 0.25, 'Share of overlap between neighbouring 224 x 224 model windows.',
            lo=0.0, hi=0.75, runtime=True),
    Setting('likelihood_smoothing', 0.0,
            'Gaussian sigma (cells) applied to the goal likelihood in unobserved space; 0 = off.',
            lo=0.0, hi=20.0, runtime=True),
    Setting('goal_likelihood', 'prior',
            "Where the goal likelihood in unobserved space comes from: prior (the model file's house-scale "
            "goal prior, which sees the whole map), marginal (FastMap's per-window token marginal, as in "
            'the paper), or fused (their geometric mean). A model without a prior gives marginal.',
            choices=GOAL_LIKELIHOODS, runtime=True),
    Setting('goal', '',
            'Goal at start, e.g. "chair" or "bed, toilet"; empty = none. Setting it at runtime changes '
            'the goal like a goal_topic message (the latest of the two wins).', runtime=True),
    Setting('reuse_windows', True,
            "Keep the previous map's windows and recompute only those whose input cells changed "
            '(same geometry, goal and settings); the result equals a full recompute.'),
    Setting('max_cells', 2_000_000,
            "Largest input map (width * height cells) accepted, also once resampled to the model's "
            '5 cm cells (about 1 kB of memory per cell was measured).', lo=1, hi=2**31 - 1),
    Setting('publish_goal_pose', True,
            'Publish goal_pose (geometry_msgs/PoseStamped: where to drive to find the goal) and '
            'frontiers (geometry_msgs/PoseArray, best first) with each completion that has a goal.',
            node_only=True),
    Setting('robot_pose_topic', ROBOT_POSE_TOPIC_NAME,
            "Optional pose of the robot in the map frame (robot_pose_type); goal poses are ranked by path "
            'length from it (without it: from the most likely goal region).', node_only=True),
    Setting('robot_pose_type', 'auto',
            "Message type on robot_pose_topic: PoseStamped, PoseWithCovarianceStamped (AMCL's amcl_pose, "
            "slam_toolbox's pose), Odometry (robot_localization), or auto (the type its first publisher "
            'offers).', choices=ROBOT_POSE_TYPES, node_only=True),
    Setting('robot_pose_timeout_s', 5.0,
            'A robot pose whose header stamp is older than this (node clock, so use_sim_time applies) is '
            'not used (an unstamped one: older than this since it arrived); 0 = never stale.',
            lo=0.0, hi=3600.0, runtime=True, node_only=True),
    Setting('robot_base_frame', 'base_link',
            "Where tf2_ros can be imported (a ROS install): with no pose on robot_pose_topic, the robot's "
            'position is this frame looked up in the map frame; a topic pose in another frame is '
            'transformed with tf. Without tf2_ros: unused.', node_only=True),
    Setting('transform_tolerance', 0.5,
            'With tf: a robot_base_frame transform older than this (seconds, node clock) is not used.',
            lo=0.0, hi=60.0, node_only=True),
    Setting('goal_pose_min_change_m', 0.5,
            'goal_pose is published again only when it moves more than this, the goal or the goal '
            'status (seen / exploring / none) changes, or the robot stands within this distance of the '
            'pose sent last (it has arrived), so a navigator is not pre-empted at the map rate.',
            lo=0.0, hi=100.0, runtime=True, node_only=True),
    Setting('occupancy_free_thresh', 0.25,
            'completed_occupancy: an unobserved, completed cell whose occupancy probability (1 - floor '
            'probability) is below this is free (0), as map_server\'s free_thresh; input_format '
            'occupancy: an input cell below this occupancy (value / 100) is floor.',
            lo=0.0, hi=1.0, runtime=True, node_only=True),
    Setting('occupancy_occupied_thresh', 0.65,
            'completed_occupancy: above this occupancy probability a completed cell is occupied (100); '
            'between the two thresholds unknown (-1), as map_server\'s occupied_thresh; input_format '
            'occupancy: an input cell above it has no layer (a wall), between the two it is unknown.',
            lo=0.0, hi=1.0, runtime=True, node_only=True),
    Setting('goal_gain_m', 15.0,
            'Goal pose score: metres of path that a frontier with a certain goal within '
            'goal_gain_radius_m is worth.', lo=0.0, hi=100.0, runtime=True),
    Setting('goal_gain_radius_m', 10.0,
            "Goal pose score: a frontier's gain comes from the goal likelihood of the unobserved cells "
            'within this distance (goal_gain_stat).', lo=0.05, hi=30.0, runtime=True),
    Setting('goal_gain_stat', 'region',
            "Goal pose score: a frontier's gain from the goal likelihood of the unobserved cells within "
            'goal_gain_radius_m: max (the highest), mean (their mean, less swayed by one likely cell) '
            'or region (the chance that the goal lies in the unobserved space behind the frontier: the '
            'likelihood summed over the cells nearer to it than to any other frontier).',
            choices=GAIN_STATS, runtime=True),
    Setting('goal_commit_m', 4.0,
            'Goal pose score: metres of path added to a frontier within 3 m of the goal pose the robot was '
            'sent to last, so that a re-plan which ranks another frontier a little higher does not turn it '
            'back (with a short sensor the guided robot turned back and forth); 0: no commitment.',
            lo=0.0, hi=100.0, runtime=True),
    Setting('goal_guided_track_m', 40.0,
            "Goal pose score: metres of the robot's track while looking for one goal (through the "
            'positions it stood at) over which the weight of the goal likelihood (goal_gain_m) falls '
            'linearly to 0, leaving the nearest frontier, as nearest-frontier exploration takes: a '
            'likelihood that has not led to the goal after a long search is wrong about this home, and '
            'a sweep of what is left finds it sooner; 0: the nearest frontier from the start.',
            lo=0.0, hi=10000.0, runtime=True),
    Setting('goal_path_weight', 0.0,
            'Goal pose score: weight of the path length (over known and predicted free cells) from a '
            'frontier on to the most likely goal region, against the path from the robot (weight 1).',
            lo=0.0, hi=10.0, runtime=True),
    Setting('publish_images', True,
            'Publish completed_map/image and goal_likelihood/image (sensor_msgs/Image rgb8, north up) '
            'for RViz and Foxglove.', node_only=True),
    Setting('managed', False,
            'true: a lifecycle (managed) node that waits unconfigured for a lifecycle manager such as '
            "nav2's lifecycle_manager (configure loads the model, activate subscribes, deactivate stops "
            'publishing, cleanup frees the model); false: it configures and activates itself.',
            node_only=True),
    Setting('max_partial_sets', 8,
            'Layer sets (input_format layers) waiting for their remaining layers; older ones are '
            'given up.', lo=1, hi=1024),
)
BY_NAME = {s.name: s for s in SETTINGS}


def default(name: str):
    return BY_NAME[name].default


def option(name: str) -> str:
    """The command-line option of a setting: 'window_overlap' -> '--window-overlap'."""
    return '--' + name.replace('_', '-')


def add_options(ap, names, **overrides):
    """argparse options for the named settings, with their defaults, ranges and help; overrides:
    name -> dict of add_argument keywords to use instead."""
    for name in names:
        s = BY_NAME[name]
        flag = option(name)
        kwargs = {'default': s.default, 'help': f'{s.help} (default: %(default)s)'}
        if isinstance(s.default, bool):  # --name switches an off setting on, --no-name an on one off
            kwargs.update(action='store_false' if s.default else 'store_true', help=s.help)
            flag = '--no-' + flag[2:] if s.default else flag
        else:
            kwargs['type'] = type(s.default)
            if s.choices:
                kwargs['choices'] = s.choices
        kwargs.update(overrides.get(name, {}))
        ap.add_argument(flag, dest=name, **kwargs)


def check_args(ap, args, names):
    """ap.error() for a parsed option out of its setting's range."""
    for name in names:
        try:
            BY_NAME[name].check(getattr(args, name))
        except ValueError as e:
            ap.error(str(e).replace(name, option(name), 1))


def params_yaml(node_name: str = '/**') -> str:
    """params/completer.yaml as generated from SETTINGS (`python -m fastmap_ros.settings`)."""
    import json
    import textwrap
    lines = ['# Parameters of the `completer` node with their defaults, generated from fastmap_ros/settings.py',
             '# (python -m fastmap_ros.settings > params/completer.yaml). Everything here is optional:',
             '#   ros2 run fastmap_ros completer --ros-args --params-file params/completer.yaml',
             '# Keyed /** as nav2\'s files are: it applies under any namespace and node name.',
             f'{node_name}:', '  ros__parameters:']
    for s in SETTINGS:
        bounds = f' Range {s.lo}..{s.hi}.' if s.lo is not None else ''
        choices = f' One of: {", ".join(s.choices)}.' if s.choices else ''
        runtime = ' Settable at runtime.' if s.runtime else ''
        for line in textwrap.wrap(s.help + choices + bounds + runtime, 96):
            lines.append(f'    # {line}')
        lines.append(f'    {s.name}: {json.dumps(s.default)}')
    lines.append("    # layer_names: [floor, chair, ...]   # default: the model's 16 layer names")
    return '\n'.join(lines) + '\n'


if __name__ == '__main__':
    print(params_yaml(), end='')
