"""Layer grids gathered into complete sets by header stamp (input_format layers)."""


class LayerSets:
    """Layer grids gathered into complete sets by header stamp (the node and the bag tool): a set
    is complete once every layer arrived; older unfinished sets are then given up, and so is the
    oldest while more than max_partial sets wait. Not thread-safe (the node holds its lock)."""

    def __init__(self, num_layers: int, max_partial: int):
        self.num_layers, self.max_partial = num_layers, max_partial
        self.partial = {}  # stamp -> {layer index: msg}
        self.incomplete = 0  # sets given up so far
        self.dropped = []  # (stamp, layers it had) of the sets given up by the last add()

    def add(self, index: int, msg):
        """-> the set's messages in layer order once complete, else None."""
        stamp = (msg.header.stamp.sec, msg.header.stamp.nanosec)
        parts = self.partial.setdefault(stamp, {})
        parts[index] = msg
        complete = len(parts) == self.num_layers
        if complete:
            del self.partial[stamp]
            stale = [s for s in self.partial if s < stamp]  # older sets will never be used
        else:
            stale = sorted(self.partial)[:max(0, len(self.partial) - self.max_partial)]
        self.dropped = [(s, len(self.partial.pop(s))) for s in stale]
        self.incomplete += len(self.dropped)
        return [parts[i] for i in range(self.num_layers)] if complete else None

    def finish(self):
        """The input ended: every waiting set is given up."""
        self.incomplete += len(self.partial)
        self.partial.clear()
