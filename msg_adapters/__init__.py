"""Conversion between nav_msgs/OccupancyGrid messages and numpy arrays.

Imports neither rclpy nor nav_msgs: works on rclpy messages and on rosbags typestore
messages alike, so bag tools and tests need no ROS runtime.
"""

from msg_adapters.errors import (
    DataLengthError, GeometryError, LabelRangeError, LayerMismatchError, MapFormatError)
from msg_adapters.grid import fill_grid, grid_info, grid_values, GridInfo
from msg_adapters.labels import EMPTY, labels_to_layers, layers_to_labels, UNKNOWN
from msg_adapters.layer_grids import percent_to_probs, probs_to_percent, stack_layer_grids
from msg_adapters.occupancy import labels_to_occupancy
from msg_adapters.occupancy_input import looks_like_occupancy, occupancy_to_labels, resample

__all__ = [
    'DataLengthError', 'EMPTY', 'fill_grid', 'GeometryError', 'grid_info', 'grid_values',
    'GridInfo', 'LabelRangeError', 'labels_to_layers', 'LayerMismatchError',
    'labels_to_occupancy', 'layers_to_labels', 'looks_like_occupancy', 'MapFormatError', 'occupancy_to_labels',
    'percent_to_probs', 'probs_to_percent', 'resample', 'stack_layer_grids', 'UNKNOWN',
]
