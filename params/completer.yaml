# Parameters of the `completer` node with their defaults, generated from fastmap_ros/settings.py
# (python -m fastmap_ros.settings > params/completer.yaml). Everything here is optional:
#   ros2 run fastmap_ros completer --ros-args --params-file params/completer.yaml
# Keyed /** as nav2's files are: it applies under any namespace and node name.
/**:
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
    # true: unseen cells farther than 1 m from what was seen are decided by the model file's house-
    # scale completion, which sees the whole map (from nearest fill, with its per-layer thresholds; no
    # effect with a model that has none); false: FastMap's 224 x 224 windows alone. Settable at
    # runtime.
    house_completion: true
    # labels: one label grid (-1 unknown, 0 empty, 1+i layer i) on input_topic; layers: one 0..100
    # percent grid per layer on input_topic/<layer>, all with one stamp; occupancy: a robot stack's
    # maps, an occupancy grid (0 free, 100 occupied, -1 unknown; slam_toolbox's /map) on
    # occupancy_topic for the geometry and 0..100 category grids on input_topic/<layer> for any subset
    # of the layers, each at its own resolution and origin (the latest of each). One of: labels,
    # layers, occupancy.
    input_format: "labels"
    # Input map topic (or the layer topics' prefix); relative names resolve in the node's namespace.
    input_topic: "fastmap/semantic_map"
    # input_format occupancy: the occupancy grid (nav_msgs/OccupancyGrid, read with
    # occupancy_free_thresh and occupancy_occupied_thresh) whose geometry the completion has.
    occupancy_topic: "map"
    # QoS durability of occupancy_topic: transient_local (latched, as slam_toolbox and map_server
    # publish it and nav2's static layer reads it) or volatile. One of: volatile, transient_local.
    occupancy_durability: "transient_local"
    # std_msgs/String goal category names.
    goal_topic: "fastmap/goal"
    # Prefix of the output topics and the service; relative: in the node's namespace.
    output_prefix: "fastmap"
    # Input QoS durability: volatile, or transient_local for latched map publishers. One of: volatile,
    # transient_local.
    input_durability: "volatile"
    # Goal QoS durability: volatile, or transient_local to also take a goal a latched publisher sent
    # before the node subscribed. One of: volatile, transient_local.
    goal_durability: "volatile"
    # Also publish completed_map/<layer> percent grids.
    publish_layers: false
    # Share of overlap between neighbouring 224 x 224 model windows. Range 0.0..0.75. Settable at
    # runtime.
    window_overlap: 0.25
    # Gaussian sigma (cells) applied to the goal likelihood in unobserved space; 0 = off. Range
    # 0.0..20.0. Settable at runtime.
    likelihood_smoothing: 0.0
    # Where the goal likelihood in unobserved space comes from: prior (the model file's house-scale
    # goal prior, which sees the whole map), marginal (FastMap's per-window token marginal, as in the
    # paper), or fused (their geometric mean). A model without a prior gives marginal. One of: prior,
    # fused, marginal. Settable at runtime.
    goal_likelihood: "prior"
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
    # Optional pose of the robot in the map frame (robot_pose_type); goal poses are ranked by path
    # length from it (without it: from the most likely goal region).
    robot_pose_topic: "fastmap/robot_pose"
    # Message type on robot_pose_topic: PoseStamped, PoseWithCovarianceStamped (AMCL's amcl_pose,
    # slam_toolbox's pose), Odometry (robot_localization), or auto (the type its first publisher
    # offers). One of: auto, PoseStamped, PoseWithCovarianceStamped, Odometry.
    robot_pose_type: "auto"
    # A robot pose whose header stamp is older than this (node clock, so use_sim_time applies) is not
    # used (an unstamped one: older than this since it arrived); 0 = never stale. Range 0.0..3600.0.
    # Settable at runtime.
    robot_pose_timeout_s: 5.0
    # Where tf2_ros can be imported (a ROS install): with no pose on robot_pose_topic, the robot's
    # position is this frame looked up in the map frame; a topic pose in another frame is transformed
    # with tf. Without tf2_ros: unused.
    robot_base_frame: "base_link"
    # With tf: a robot_base_frame transform older than this (seconds, node clock) is not used. Range
    # 0.0..60.0.
    transform_tolerance: 0.5
    # goal_pose is published again only when it moves more than this, the goal or the goal status
    # (seen / exploring / none) changes, or the robot stands within this distance of the pose sent
    # last (it has arrived), so a navigator is not pre-empted at the map rate. Range 0.0..100.0.
    # Settable at runtime.
    goal_pose_min_change_m: 0.5
    # completed_occupancy: an unobserved, completed cell whose occupancy probability (1 - floor
    # probability) is below this is free (0), as map_server's free_thresh; input_format occupancy: an
    # input cell below this occupancy (value / 100) is floor. Range 0.0..1.0. Settable at runtime.
    occupancy_free_thresh: 0.25
    # completed_occupancy: above this occupancy probability a completed cell is occupied (100);
    # between the two thresholds unknown (-1), as map_server's occupied_thresh; input_format
    # occupancy: an input cell above it has no layer (a wall), between the two it is unknown. Range
    # 0.0..1.0. Settable at runtime.
    occupancy_occupied_thresh: 0.65
    # Goal pose score: metres of path that a frontier with a certain goal within goal_gain_radius_m is
    # worth. Range 0.0..100.0. Settable at runtime.
    goal_gain_m: 15.0
    # Goal pose score: a frontier's gain comes from the goal likelihood of the unobserved cells within
    # this distance (goal_gain_stat). Range 0.05..30.0. Settable at runtime.
    goal_gain_radius_m: 10.0
    # Goal pose score: a frontier's gain from the goal likelihood of the unobserved cells within
    # goal_gain_radius_m: max (the highest), mean (their mean, less swayed by one likely cell) or
    # region (the chance that the goal lies in the unobserved space behind the frontier: the
    # likelihood summed over the cells nearer to it than to any other frontier). One of: max, mean,
    # region. Settable at runtime.
    goal_gain_stat: "region"
    # Goal pose score: metres of path added to a frontier within 3 m of the goal pose the robot was
    # sent to last, so that a re-plan which ranks another frontier a little higher does not turn it
    # back (with a short sensor the guided robot turned back and forth); 0: no commitment. Range
    # 0.0..100.0. Settable at runtime.
    goal_commit_m: 4.0
    # Goal pose score: metres of the robot's track while looking for one goal (through the positions
    # it stood at) over which the weight of the goal likelihood (goal_gain_m) falls linearly to 0,
    # leaving the nearest frontier, as nearest-frontier exploration takes: a likelihood that has not
    # led to the goal after a long search is wrong about this home, and a sweep of what is left finds
    # it sooner; 0: the nearest frontier from the start. Range 0.0..10000.0. Settable at runtime.
    goal_guided_track_m: 40.0
    # Goal pose score: weight of the path length (over known and predicted free cells) from a frontier
    # on to the most likely goal region, against the path from the robot (weight 1). Range 0.0..10.0.
    # Settable at runtime.
    goal_path_weight: 0.0
    # Publish completed_map/image and goal_likelihood/image (sensor_msgs/Image rgb8, north up) for
    # RViz and Foxglove.
    publish_images: true
    # true: a lifecycle (managed) node that waits unconfigured for a lifecycle manager such as nav2's
    # lifecycle_manager (configure loads the model, activate subscribes, deactivate stops publishing,
    # cleanup frees the model); false: it configures and activates itself.
    managed: false
    # Layer sets (input_format layers) waiting for their remaining layers; older ones are given up.
    # Range 1..1024.
    max_partial_sets: 8
    # layer_names: [floor, chair, ...]   # default: the model's 16 layer names
