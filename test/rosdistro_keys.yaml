# The rosdistro entries the package.xml keys resolve through, copied from ros/rosdistro at commit
# 8468e88ccd523427f9131e39d2af0938f1c298b2 (2026-08-22): rosdep/python.yaml (python_keys) and
# jazzy/distribution.yaml (jazzy_packages: package -> its repository). test/test_package_xml.py
# checks every key of package.xml against this copy or rosdep/fastmap_ros.yaml (keys rosdistro lacks).
jazzy_packages: {ament_index_python: ament_index, builtin_interfaces: rcl_interfaces, diagnostic_msgs: common_interfaces,
  geometry_msgs: common_interfaces, lifecycle_msgs: rcl_interfaces, nav_msgs: common_interfaces, rcl_interfaces: rcl_interfaces,
  rclpy: rclpy, sensor_msgs: common_interfaces, std_msgs: common_interfaces, tf2_ros: geometry2}
python_keys:
  python3-flake8:
    alpine: [py3-flake8]
    arch: [flake8]
    debian: [python3-flake8]
    fedora: [python3-flake8]
    freebsd: [devel/py-flake8]
    gentoo: [dev-python/flake8]
    nixos: [python3Packages.flake8]
    openembedded: [python3-flake8@meta-ros-common]
    opensuse: [python3-flake8]
    osx:
      pip:
        packages: [flake8]
    rhel:
      '*': ['python%{python3_pkgversion}-flake8']
      '7': null
    ubuntu: [python3-flake8]
  python3-hypothesis:
    debian: [python3-hypothesis]
    fedora: [python3-hypothesis]
    gentoo: [dev-python/hypothesis]
    ubuntu: [python3-hypothesis]
  python3-numpy:
    alpine: [py3-numpy]
    arch: [python-numpy]
    debian: [python3-numpy]
    fedora: [python3-numpy]
    freebsd: [math/py-numpy]
    gentoo: [dev-python/numpy]
    nixos: [python3Packages.numpy]
    openembedded: [python3-numpy@openembedded-core]
    opensuse: [python3-numpy]
    rhel: ['python%{python3_pkgversion}-numpy']
    ubuntu: [python3-numpy]
  python3-onnxruntime-pip:
    arch:
      pip:
        packages: [onnxruntime]
    debian:
      pip:
        packages: [onnxruntime]
    fedora:
      pip:
        packages: [onnxruntime]
    osx:
      pip:
        packages: [onnxruntime]
    ubuntu:
      pip:
        packages: [onnxruntime]
  python3-pil:
    alpine: [py3-pillow]
    arch: [python-pillow]
    debian: [python3-pil]
    fedora: [python3-pillow, python3-pillow-qt]
    freebsd: [graphics/py-pillow]
    gentoo: [dev-python/pillow]
    nixos: [python3Packages.pillow]
    openembedded: [python3-pillow@meta-python]
    opensuse: [python3-Pillow]
    osx:
      pip:
        packages: [Pillow]
    rhel: [python3-pillow]
    slackware:
      slackpkg:
        packages: [python3-pillow]
    ubuntu: [python3-pil]
  python3-pytest:
    alpine: [py3-pytest]
    arch: [python-pytest]
    debian: [python3-pytest]
    fedora: [python3-pytest]
    freebsd: [devel/py-pytest]
    gentoo: [dev-python/pytest]
    nixos: [python3Packages.pytest]
    openembedded: [python3-pytest@openembedded-core]
    opensuse: [python3-pytest]
    osx:
      pip:
        packages: [pytest]
    rhel: ['python%{python3_pkgversion}-pytest']
    ubuntu: [python3-pytest]
  python3-pytest-timeout:
    arch: [python-pytest-timeout]
    debian: [python3-pytest-timeout]
    fedora: [python3-pytest-timeout]
    freebsd: [devel/py-pytest-timeout]
    gentoo: [dev-python/pytest-timeout]
    nixos: [python3Packages.pytest-timeout]
    openembedded: [python3-pytest-timeout@meta-python]
    opensuse: [python3-pytest-timeout]
    rhel: ['python%{python3_pkgversion}-pytest-timeout']
    ubuntu: [python3-pytest-timeout]
  python3-rosbags-pip:
    debian:
      pip:
        packages: [rosbags]
    osx:
      pip:
        packages: [rosbags]
    ubuntu:
      pip:
        packages: [rosbags]
  python3-scipy:
    arch: [python-scipy]
    debian: [python3-scipy]
    fedora: [python3-scipy]
    freebsd: [py37-scipy]
    gentoo: [sci-libs/scipy]
    macports: [py37-scipy]
    nixos: [python3Packages.scipy]
    openembedded: [python3-scipy@meta-scipy]
    opensuse: [python3-scipy]
    osx:
      pip:
        depends: [gfortran]
        packages: [scipy]
    rhel: ['python%{python3_pkgversion}-scipy']
    ubuntu: [python3-scipy]
  python3-torch:
    arch: [python-pytorch]
    debian: [python3-torch]
    gentoo: [pytorch]
    nixos: [python3Packages.torch]
    opensuse: [python3-torch]
    osx: [pytorch]
    ubuntu:
      '*': [python3-torch]
      bionic: null
      focal: null
  python3-tqdm:
    alpine: [py3-tqdm]
    debian: [python3-tqdm]
    fedora: [python3-tqdm]
    nixos: [python3Packages.tqdm]
    openembedded: [python3-tqdm@meta-python]
    osx:
      pip:
        packages: [tqdm]
    rhel: [python3-tqdm]
    ubuntu:
      '*': [python3-tqdm]
  python3-yaml:
    alpine: [py3-yaml]
    arch: [python-yaml]
    debian: [python3-yaml]
    fedora: [python3-PyYAML]
    freebsd: [devel/py-pyyaml]
    gentoo: [dev-python/pyyaml]
    nixos: [python3Packages.pyyaml]
    openembedded: [python3-pyyaml@openembedded-core]
    opensuse: [python3-PyYAML]
    osx:
      pip:
        packages: [pyyaml]
    rhel: ['python%{python3_pkgversion}-yaml']
    ubuntu: [python3-yaml]
