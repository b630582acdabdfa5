# Parameters of the `completer` node with their defaults, generated from fastmap_ros/settings.py
# (python -m fastmap_ros.settings > params/completer.yaml). Everything here is optional:
#   ros2 run fastmap_ros completer --ros-args --params-file params/completer.yaml
completer:
  ros__parameters:
    # FastMap model (.safetensors); empty: the shipped default.
    model_path: ""
    # CPU threads for inference. Range 1..64.
    threads: 2
    # Inference backend: torch, torch-bf16 (the transformer in bfloat16: fast on CPUs with AMX or
    # AVX-512 BF16), onnx (ONNX Runtime fp32), onnx-int8 (dynamic int8), or auto (fastest that passes
    # the accuracy gate). An ONNX export not cached yet is made in a child process (the node runs on
    # torch meanwhile) and cached in the user cache folder. One of: auto, torch, torch-bf16, onnx,
    # onnx-int8.
    backend: "auto"
    # true: decode masked cells with the model file's context decoder, which also sees the observed
    # cells around each patch and their nearest fill (no effect with a model that has none); false:
    # the tokenizer's patch decoder only, as in the paper. Settable at runtime.
    context_decoder: true
    # labels: one label grid (-1 unknown, 0 empty, 1+i layer i) on input_topic; layers: one 0..100
    # percent grid per layer on input_topic/<layer>. One of: labels, layers.
    input_format: "labels"
    # Input map topic (or the layer topics' prefix).
    input_topic: "/fastmap/semantic_map"
    # std_msgs/String goal category names.
    goal_topic: "/fastmap/goal"
    # Prefix of the output topics and the service.
    output_prefix: "/fastmap"
    # Input QoS durability: volatile, or transient_local for latched map publishers. One of: volatile,
    # transient_local.
    input_durability: "volatile"
    # Also publish completed_map/<layer> percent grids.
    publish_layers: false
    # Share of overlap between neighbouring 224 x 224 model windows. Range 0.0..0.75. Settable at
    # runtime.
    window_overlap: 0.25
    # Gaussian sigma (cells) applied to the goal likelihood in unobserved space; 0 = off. Range
    # 0.0..20.0. Settable at runtime.
    likelihood_smoothing: 0.0
    # Goal at start, e.g. "chair" or "bed, toilet"; empty = none. Setting it at runtime changes the
    # goal like a goal_topic message (the latest of the two wins). Settable at runtime.
    goal: ""
    # Keep the previous map's windows and recompute only those whose input cells changed (same
    # geometry, goal and settings); the result equals a full recompute.
    reuse_windows: true
    # Largest input map (width * height cells) accepted, also once resampled to the model's 5 cm cells
    # (about 1 kB of memory per cell was measured). Range 1..2147483647.
    max_cells: 2000000
    # Publish goal_pose (geometry_msgs/PoseStamped: where to drive to find the goal) and frontiers
    # (geometry_msgs/PoseArray, best first) with each completion that has a goal.
    publish_goal_pose: true
    # Optional geometry_msgs/PoseStamped of the robot in the map frame; goal poses are ranked by path
    # length from it (without it: from the most likely goal region).
    robot_pose_topic: "/fastmap/robot_pose"
    # Goal pose score: metres of path that a frontier with a certain goal within goal_gain_radius_m is
    # worth. Range 0.0..100.0. Settable at runtime.
    goal_gain_m: 20.0
    # Goal pose score: a frontier's gain comes from the goal likelihood of the unobserved cells within
    # this distance (goal_gain_stat). Range 0.05..10.0. Settable at runtime.
    goal_gain_radius_m: 2.5
    # Goal pose score: a frontier's gain from the goal likelihood of the unobserved cells within
    # goal_gain_radius_m: max (the highest) or mean (their mean: likelihood mass, less swayed by one
    # likely cell). One of: max, mean. Settable at runtime.
    goal_gain_stat: "mean"
    # Goal pose score: weight of the path length (over known and predicted free cells) from a frontier
    # on to the most likely goal region, against the path from the robot (weight 1). Range 0.0..10.0.
    # Settable at runtime.
    goal_path_weight: 0.0
    # Publish completed_map/image and goal_likelihood/image (sensor_msgs/Image rgb8, north up) for
    # RViz and Foxglove.
    publish_images: true
    # Layer sets (input_format layers) waiting for their remaining layers; older ones are given up.
    # Range 1..1024.
    max_partial_sets: 8
    # layer_names: [floor, chair, ...]   # default: the model's 16 layer names
