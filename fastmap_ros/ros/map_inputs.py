"""The node's map input (input_format), assembled into jobs for the worker:

- labels: one label grid on input_topic;
- layers: one percent grid per layer on input_topic/<layer>, a set complete once all layers with one
  header stamp arrived (completion.layer_sets);
- occupancy: a robot stack's maps, the geometry from an occupancy grid on occupancy_topic (slam_toolbox's
  or map_server's /map, transient local by default as nav2's static layer reads it) and category grids
  on input_topic/<layer> for any subset of the layers, each at its own resolution, origin and size
  (msg_adapters.occupancy_input). Stamps: the latest of each; every new occupancy or category grid
  starts a completion of the latest occupancy grid with each layer's latest grid.

Every input error names the topic and the field at fault."""
import dataclasses
import time

from nav_msgs.msg import OccupancyGrid
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from msg_adapters import grid_info, grid_values, LabelRangeError, looks_like_occupancy, MapFormatError

from fastmap_ros.completion.layer_sets import LayerSets
from fastmap_ros.completion.topics import layer_topics

DURABILITIES = {'volatile': DurabilityPolicy.VOLATILE,
                'transient_local': DurabilityPolicy.TRANSIENT_LOCAL}


def input_qos(durability: str) -> QoSProfile:
    return QoSProfile(depth=5, history=HistoryPolicy.KEEP_LAST, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DURABILITIES[durability])


@dataclasses.dataclass
class Job:
    kind: str  # 'labels': payload is one OccupancyGrid; 'layers': a list, one per layer;
    #            'occupancy': (the occupancy grid, {layer index: its latest category grid})
    payload: object
    stamp: tuple
    received: float  # time.monotonic() of arrival (or of the re-completion request)
    fresh: bool = True  # a newly received map (replacing it before completion drops a map)

    def updates(self, other) -> bool:
        """True where this job is the same map as other with newer category grids (occupancy): it
        replaces other without dropping a map."""
        return self.kind == other.kind == 'occupancy' and self.payload[0] is other.payload[0]


class MapInputs:
    """Subscribes the map input of one input_format and hands each map to submit(Job).

    params: the node's checked settings; warn(key, status, line): the node's report of a bad input;
    count_incomplete(n): layer sets given up."""

    def __init__(self, node, params: dict, layer_names, submit, warn, count_incomplete):
        self._node, self._submit, self._warn, self._count = node, submit, warn, count_incomplete
        self.format = params['input_format']
        self._layer_names = tuple(layer_names)
        self._durability = params['input_durability']
        self._occupancy_durability = params['occupancy_durability']
        resolve = node.resolve_topic_name
        self.input_topic = resolve(params['input_topic'])
        self.occupancy_topic = resolve(params['occupancy_topic'])
        self.layer_topics = layer_topics(self.input_topic, self._layer_names)
        self._layer_sets = LayerSets(len(self._layer_names), params['max_partial_sets'])
        self._grid, self._latest_layers = None, {}  # occupancy: the latest of each
        self._names = {'map': self.occupancy_topic, **dict(enumerate(self.layer_topics))}
        self._subs = []

    @property
    def topics(self) -> list:
        """The topics the map comes on, the geometry's first."""
        if self.format == 'labels':
            return [self.input_topic]
        return ([self.occupancy_topic] if self.format == 'occupancy' else []) + self.layer_topics

    def describe(self) -> str:
        """The input for the start-up line."""
        if self.format == 'labels':
            return f'labels on {self.input_topic} ({self._durability})'
        layers = f'{self.input_topic}/<layer> ({self._durability})'
        if self.format == 'layers':
            return f'layers on {layers}, all {len(self.layer_topics)} with one stamp'
        return (f'occupancy on {self.occupancy_topic} ({self._occupancy_durability}) with category grids '
                f'on {layers}, any subset, the latest of each')

    def start(self):
        node, qos = self._node, input_qos(self._durability)
        if self.format == 'labels':
            self._subs.append(node.create_subscription(OccupancyGrid, self.input_topic, self._on_labels, qos))
            return
        on_layer = self._on_layer if self.format == 'layers' else self._on_category
        for index, topic in enumerate(self.layer_topics):
            self._subs.append(node.create_subscription(
                OccupancyGrid, topic, lambda msg, i=index: on_layer(i, msg), qos))
        if self.format == 'occupancy':
            self._subs.append(node.create_subscription(OccupancyGrid, self.occupancy_topic, self._on_grid,
                                                       input_qos(self._occupancy_durability)))

    def stop(self):
        for sub in self._subs:
            self._node.destroy_subscription(sub)
        self._subs = []

    # --- callbacks (the executor's thread) ---------------------------------------------------------
    @staticmethod
    def _stamp(msg) -> tuple:
        return (msg.header.stamp.sec, msg.header.stamp.nanosec)

    def _on_labels(self, msg):
        self._submit(Job('labels', msg, self._stamp(msg), time.monotonic()))

    def _on_layer(self, index, msg):
        n = len(self._layer_names)
        complete = self._layer_sets.add(index, msg)
        dropped = self._layer_sets.dropped
        self._count(len(dropped))
        if complete:
            self._submit(Job('layers', complete, self._stamp(msg), time.monotonic()))
        elif dropped:  # a publisher that stamps the layer grids of one map alike never gets here
            old, have = dropped[-1]
            problem = (f'layer grids with different stamps on {self.input_topic}/<layer>: dropped an '
                       f'incomplete layer set (stamp {old}, {have} of {n} layers); all {n} layer grids of '
                       'one map must carry the same header.stamp (a segmenter with fewer layers: '
                       'input_format:=occupancy)')
            self._warn('layer_stamps', f'bad input: {problem}', problem)

    def _on_grid(self, msg):
        self._grid = msg
        self._submit_occupancy()

    def _on_category(self, index, msg):
        self._latest_layers[index] = msg
        if self._grid is not None:  # the geometry comes with the first occupancy grid
            self._submit_occupancy()

    def _submit_occupancy(self):
        grid = self._grid
        self._submit(Job('occupancy', (grid, dict(self._latest_layers)), self._stamp(grid), time.monotonic()))

    # --- the worker's side ----------------------------------------------------------------------
    def complete(self, completer, job, goals, free_thresh: float, occupied_thresh: float):
        """-> the CompletionResult of a job; MapFormatError naming the topic and the field."""
        if job.kind == 'layers':
            return completer.complete_layer_msgs(job.payload, goals, names=self.layer_topics)
        if job.kind == 'occupancy':
            grid, layers = job.payload
            return completer.complete_occupancy_msgs(grid, layers, goals, free_thresh=free_thresh,
                                                     occupied_thresh=occupied_thresh, names=self._names)
        try:
            return completer.complete_label_msg(job.payload, goals)
        except MapFormatError as e:
            raise self._label_error(job.payload, e) from None

    def _label_error(self, msg, e):
        """A label grid's error with its topic and field, and a hint where it is an occupancy grid."""
        text = f'{self.input_topic}: {"data: " if isinstance(e, LabelRangeError) else ""}{e}'
        if isinstance(e, LabelRangeError):
            try:
                values = grid_values(msg, grid_info(msg))
            except MapFormatError:
                values = None
            if values is not None and looks_like_occupancy(values):
                text += (f'. This is an occupancy grid (0 free, 100 occupied): set input_format:=occupancy '
                         f'and publish it on occupancy_topic (now {self.occupancy_topic}), with a segmenter\'s '
                         f'category grids on {self.input_topic}/<layer>')
        return type(e)(text)
