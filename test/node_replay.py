"""The live-node reference of the bag tool: bag rows replayed into an in-process completer node."""
import threading
import time

import rclpy
from rclpy.context import Context
from rclpy.node import Node
from rclpy.parameter import Parameter

import ros_env
from fastmap_ros.ros.completer_node import CompleterNode, make_executor
from fastmap_ros.tools.bag_player import BagPlayer


def replay_through_node(model, rows, prefix: str = '/bag_replay', threads: int = 1,
                        timeout: float = 60.0, warmup: int = 0):
    """The live-node reference (tests, benchmarks/bench_bag.py): bag rows
    [(topic, msgtype, log time, raw)] replayed into an in-process completer node running `model`,
    one map at a time (fastmap_ros.tools.bag_player.BagPlayer), with /fastmap/... moved to <prefix>/...
    and every topic made relative, so that both nodes and all names are in the run's namespace
    (ros_env). The first `warmup` rows are played once before. -> (BagPlayer.play() of the rows,
    seconds)."""
    prefix = prefix.strip('/')
    rows = [(topic.replace('/fastmap/', f'/{prefix}/', 1).lstrip('/'), *rest) for topic, *rest in rows]
    context = Context()
    rclpy.init(context=context)
    try:
        node = CompleterNode('bag_replay_completer', model=model, context=context, **ros_env.node_options(),
                             parameter_overrides=[
                                 Parameter('threads', value=threads),
                                 Parameter('input_topic', value=f'{prefix}/semantic_map'),
                                 Parameter('goal_topic', value=f'{prefix}/goal'),
                                 Parameter('output_prefix', value=prefix)])
        client = Node('bag_replay_client', context=context, **ros_env.node_options())
        executor = make_executor(context)
        executor.add_node(node)
        executor.add_node(client)
        threading.Thread(target=executor.spin, daemon=True).start()
        try:
            player = BagPlayer(client, node, timeout)
            if warmup:
                player.play(rows[:warmup], goal_topic=f'{prefix}/goal')
            t0 = time.perf_counter()
            played = player.play(rows, goal_topic=f'{prefix}/goal')
            return played, time.perf_counter() - t0
        finally:
            executor.shutdown(timeout_sec=2.0)
            node.destroy_node()
            client.destroy_node()
    finally:
        rclpy.try_shutdown(context=context)
