"""The semantic layers of a FastMap map: floor first, then the 15 ObjectNav goal categories."""

LAYER_NAMES = (
    'floor', 'chair', 'couch', 'potted plant', 'bed', 'toilet', 'tv', 'dining-table',
    'oven', 'sink', 'refrigerator', 'book', 'clock', 'vase', 'cup', 'bottle',
)
NUM_LAYERS = len(LAYER_NAMES)
GOAL_LAYERS = tuple(range(1, NUM_LAYERS))  # layer indices that can be a goal
RESOLUTION_M = 0.05  # metres per cell the model was trained at
WINDOW = 224  # cells per side of one model window
PATCH = 16  # cells per side of one token's patch
GRID = WINDOW // PATCH  # tokens per side


def normalize_name(name: str) -> str:
    """Case, space, underscore and hyphen insensitive form of a category name."""
    return ''.join(ch for ch in name.lower() if ch not in ' _-')
