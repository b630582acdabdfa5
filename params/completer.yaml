# Parameters of the `completer` node (fastmap_ros.completer_node), with their defaults.
#   $VIRTUAL_ENV/lib/fastmap_ros/completer --ros-args --params-file params/completer.yaml
# (ros2 run fastmap_ros completer --ros-args --params-file ...). Everything here is optional.
completer:
  ros__parameters:
    model_path: ''                 # FastMap .safetensors; '' = the shipped default model
    threads: 2                     # CPU threads for inference (1..64)
    backend: auto                  # torch | onnx | onnx-int8 | auto (fastest passing the accuracy gate;
                                   # an export not cached yet is made in the background, on torch meanwhile)
    input_format: labels           # labels: one label grid on input_topic
                                   # layers: one 0..100 grid per layer on input_topic/<layer>
    input_topic: /fastmap/semantic_map
    goal_topic: /fastmap/goal      # std_msgs/String: "chair", "bed, toilet", "" = no goal
    output_prefix: /fastmap        # completed_map, goal_likelihood, layers, complete (service)
    input_durability: volatile     # or transient_local for latched map publishers
    context_decoder: false         # true: masked cells through the model's context decoder (about 2x the
                                   # masked-cell IoU, ~27 ms more per window); false: the paper's patch
                                   # decoder, the real-time default (settable at runtime)
    publish_layers: false          # also publish completed_map/<layer> (0..100 percent)
    window_overlap: 0.25           # overlap share of neighbouring 224 x 224 windows (0..0.75)
    likelihood_smoothing: 0.0      # Gaussian sigma in cells on unobserved likelihood (0..20)
    goal: ''                       # initial goal
    max_cells: 2000000             # largest accepted map, width * height, also after resampling to 5 cm (~1 kB memory per cell)
    # layer_names: [floor, chair, ...]   # default: the model's 16 layer names
