"""package.xml as rosdep and colcon read it: every third-party module that the package (and its
tests) imports is declared with its rosdep key, every pinned requirement is declared, and the
LICENSE file is the licence package.xml names."""
import ast
import hashlib
import re
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
FIRST_PARTY = {'fastmap_ros', 'msg_adapters'} | {f.stem for f in (ROOT / 'test').glob('*.py')}
# top-level module -> rosdep key: a ROS package's own name, a python3-* system key where rosdep has
# one, else the -pip key
PYTHON_KEYS = {'numpy': 'python3-numpy', 'scipy': 'python3-scipy', 'torch': 'python3-torch',
               'yaml': 'python3-yaml', 'PIL': 'python3-pil', 'tqdm': 'python3-tqdm',
               'safetensors': 'python3-safetensors-pip', 'onnxruntime': 'python3-onnxruntime-pip',
               'onnx': 'python3-onnx-pip', 'onnxscript': 'python3-onnxscript-pip',
               'rosbags': 'python3-rosbags-pip', 'pytest': 'python3-pytest',
               'pytest_timeout': 'python3-pytest-timeout', 'hypothesis': 'python3-hypothesis',
               'flake8': 'python3-flake8'}
ROS_PACKAGES = {'rclpy', 'std_msgs', 'nav_msgs', 'diagnostic_msgs', 'geometry_msgs', 'sensor_msgs',
                'builtin_interfaces', 'rcl_interfaces', 'lifecycle_msgs', 'ament_index_python',
                'tf2_ros'}  # tf2_ros: imported where it can be (a ROS install), the robot pose through tf
PIP_NAMES = {'PyYAML': 'yaml', 'pillow': 'PIL', 'pytest-timeout': 'pytest_timeout'}  # pip name -> module
NOT_DEPENDENCIES = {'rmw_fastrtps_cpp'}  # the RMW implementation: the robot's choice, not a package's
APACHE_2_0_SHA256 = 'cfc7749b96f63bd31c3c42b5c471bf756814053e847c10f3eb003417bc523d30'  # apache.org's text


def depends(tag: str) -> set:
    return {e.text.strip() for e in ET.parse(ROOT / 'package.xml').getroot().iter(tag)}


def third_party_imports(*folders) -> dict:
    """-> top-level module -> a file importing it, over every .py file below the folders."""
    found = {}
    for folder in folders:
        for path in sorted((ROOT / folder).rglob('*.py')):
            for node in ast.walk(ast.parse(path.read_text(), str(path))):
                if isinstance(node, ast.Import):
                    names = [a.name for a in node.names]
                elif isinstance(node, ast.ImportFrom) and node.level == 0:
                    names = [node.module]
                else:
                    continue
                for name in names:
                    top = name.split('.')[0]
                    if top not in sys.stdlib_module_names and top not in FIRST_PARTY:
                        found.setdefault(top, str(path.relative_to(ROOT)))
    return found


def key_of(module: str) -> str:
    if module in ROS_PACKAGES:
        return module
    assert module in PYTHON_KEYS, f'{module}: a new dependency; give it a rosdep key here and in package.xml'
    return PYTHON_KEYS[module]


def test_every_import_of_the_package_is_an_exec_depend():
    found = third_party_imports('fastmap_ros', 'msg_adapters')
    assert {'torch', 'safetensors', 'rclpy', 'numpy'} <= set(found)  # the scan sees the imports
    missing = {f'{key_of(m)} (imported in {where})' for m, where in found.items()
               if key_of(m) not in depends('exec_depend')}
    assert not missing, f'package.xml lacks exec_depend: {sorted(missing)}'


def test_every_import_of_the_tests_is_declared():
    declared = depends('exec_depend') | depends('test_depend')
    found = third_party_imports('test')
    assert {'pytest', 'hypothesis'} <= set(found)
    missing = {f'{key_of(m)} (imported in {where})' for m, where in found.items() if key_of(m) not in declared}
    assert not missing, f'package.xml lacks test_depend: {sorted(missing)}'


def test_every_pinned_requirement_is_declared():
    """requirements.txt (the venv path) and package.xml (the rosdep path) name the same packages."""
    declared = depends('exec_depend') | depends('test_depend')
    names = [re.split(r'[=<>~ #]', line.strip(), maxsplit=1)[0]
             for line in (ROOT / 'requirements.txt').read_text().splitlines()
             if line.strip() and not line.startswith('#')]
    assert 'onnxscript' in names and 'ros-jazzy-rclpy' in names
    for name in names:
        if name.startswith('ros-jazzy-'):
            key = name[len('ros-jazzy-'):].replace('-', '_')
            if key in NOT_DEPENDENCIES:
                continue
        else:
            key = key_of(PIP_NAMES.get(name, name))
        assert key in declared, f'requirements.txt pins {name}; package.xml lacks {key}'


def test_keys_are_rosdep_keys():
    """Every declared key is one this test maps a module to (a typo would not install anything)."""
    for key in depends('exec_depend') | depends('test_depend'):
        assert key in ROS_PACKAGES or key in PYTHON_KEYS.values(), f'{key}: not a key this test knows'


def test_every_key_resolves_in_rosdistro_or_in_the_shipped_rosdep_file():
    """rosdep install stops on a key it cannot resolve: each key is a Jazzy package or a rosdep/python.yaml
    key of rosdistro (test/rosdistro_keys.yaml, a copy of the entries used), or a key of the package's
    own rosdep file (rosdep/fastmap_ros.yaml, registered as the README says), which names the pip
    package that requirements.txt pins and shadows no rosdistro key."""
    import yaml
    rosdistro = yaml.safe_load((ROOT / 'test' / 'rosdistro_keys.yaml').read_text())
    shipped = yaml.safe_load((ROOT / 'rosdep' / 'fastmap_ros.yaml').read_text())
    pinned = {re.split(r'[=<>~ #]', line.strip(), maxsplit=1)[0]
              for line in (ROOT / 'requirements.txt').read_text().splitlines() if line.strip()}
    assert not set(shipped) & set(rosdistro['python_keys']), 'the shipped file shadows a rosdistro key'
    for key, entry in shipped.items():
        assert set(entry) >= {'debian', 'ubuntu'}, f'{key}: no entry for ubuntu and debian'
        packages = {p for platform in entry.values() for p in platform['pip']['packages']}
        assert packages <= pinned, f'{key} installs {packages}, not pinned in requirements.txt'
    for key in depends('exec_depend') | depends('test_depend') | depends('build_depend'):
        known = key in rosdistro['jazzy_packages'] or key in rosdistro['python_keys'] or key in shipped
        assert known, f'{key}: neither a Jazzy package nor a rosdistro key nor in rosdep/fastmap_ros.yaml'


def test_license_file_is_the_licence_package_xml_names():
    assert depends('license') == {'Apache-2.0'}
    text = (ROOT / 'LICENSE').read_bytes()
    assert hashlib.sha256(text).hexdigest() == APACHE_2_0_SHA256, 'LICENSE is not the Apache-2.0 text'
    assert "license='Apache-2.0'" in (ROOT / 'setup.py').read_text()
