# rosdep keys of fastmap_ros's dependencies that rosdistro has no key for (pip packages). Register them
# once, before `rosdep install` (the README's robot-stack set-up):
#   echo "yaml file://$PWD/src/fastmap_ros/rosdep/fastmap_ros.yaml" | \
#     sudo tee /etc/ros/rosdep/sources.list.d/50-fastmap_ros.list && rosdep update
# test/test_package_xml.py checks that package.xml's keys are these or rosdistro's.
python3-onnx-pip:
  debian: {pip: {packages: [onnx]}}
  fedora: {pip: {packages: [onnx]}}
  osx: {pip: {packages: [onnx]}}
  ubuntu: {pip: {packages: [onnx]}}
python3-onnxscript-pip:
  debian: {pip: {packages: [onnxscript]}}
  fedora: {pip: {packages: [onnxscript]}}
  osx: {pip: {packages: [onnxscript]}}
  ubuntu: {pip: {packages: [onnxscript]}}
python3-safetensors-pip:
  debian: {pip: {packages: [safetensors]}}
  fedora: {pip: {packages: [safetensors]}}
  osx: {pip: {packages: [safetensors]}}
  ubuntu: {pip: {packages: [safetensors]}}
