"""Topic names of the completion outputs and the layer naming convention (the node and the bag
tool write the same topics)."""
import re

from msg_adapters import EMPTY, UNKNOWN

COMPLETED_MAP = 'completed_map'
GOAL_LIKELIHOOD = 'goal_likelihood'
COMPLETED_OCCUPANCY = 'completed_occupancy'  # the node only: 0 free, 100 occupied, -1 unknown
GOAL_STATUS = 'goal_status'  # the node only: JSON, seen / exploring / none


def layer_topic_name(name: str) -> str:
    """A layer name as one topic name token: 'potted plant' -> 'potted_plant',
    'dining-table' -> 'dining_table' (ROS names allow only letters, digits and underscores)."""
    return re.sub(r'[^0-9A-Za-z_]', '_', name.strip())


def layer_topics(base: str, layer_names) -> list:
    """'<base>/<layer>' for every layer, in layer order."""
    return [f'{base.rstrip("/")}/{layer_topic_name(name)}' for name in layer_names]


def layers_description(layer_names) -> dict:
    """The label convention as published on /fastmap/layers (JSON)."""
    return {'layers': list(layer_names),
            'labels': {name: i + 1 for i, name in enumerate(layer_names)},
            'unknown': UNKNOWN, 'empty': EMPTY}
