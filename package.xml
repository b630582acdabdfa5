<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>fastmap_ros</name>
  <version>0.1.0</version>
  <description>Real-time semantic map completion (FastMap: BitVAE tokenizer + mask transformer) for object-goal navigation.</description>
  <maintainer email="maintainers@fastmap-ros.org">fastmap_ros maintainers</maintainer>
  <license>Apache-2.0</license>

  <!-- every runtime and test dependency with its rosdep key, so that
       rosdep install (from-paths src) installs them (test/test_package_xml.py checks that every
       third-party module the package imports is here); python3-* system keys where rosdep has one,
       else the -pip keys; versions are pinned in requirements.txt -->
  <exec_depend>rclpy</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>lifecycle_msgs</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <!-- optional on the venv path (no wheel): the robot pose through tf where it imports -->
  <exec_depend>tf2_ros</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-torch</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-pil</exec_depend>
  <exec_depend>python3-tqdm</exec_depend>
  <!-- the model file -->
  <exec_depend>python3-safetensors-pip</exec_depend>
  <!-- the ONNX Runtime backends and their export (torch.onnx.export needs onnxscript) -->
  <exec_depend>python3-onnxruntime-pip</exec_depend>
  <exec_depend>python3-onnx-pip</exec_depend>
  <exec_depend>python3-onnxscript-pip</exec_depend>
  <!-- the bag tool and the demo's bags -->
  <exec_depend>python3-rosbags-pip</exec_depend>

  <test_depend>python3-pytest</test_depend>
  <test_depend>python3-hypothesis</test_depend>
  <test_depend>python3-flake8</test_depend>
  <test_depend>python3-pytest-timeout</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
