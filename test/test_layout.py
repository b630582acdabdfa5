"""The package's layers: each imports only from layers below it (and its own), so there is no cycle.

settings -> model -> worlds -> runtime -> completion -> ros | offline -> training -> tools -> __main__, where
`a -> b` means b may import a; ros and offline do not import each other."""
import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parent.parent / 'fastmap_ros'
RANK = {'settings': 0, 'model': 1, 'worlds': 1.5, 'runtime': 2, 'completion': 3, 'ros': 4, 'offline': 4,
        'training': 5, 'tools': 6, '__main__': 7}


def layer(module: str) -> str:
    """'fastmap_ros.runtime.inference' -> 'runtime'."""
    return module.split('.')[1]


def imports(path: Path):
    """The fastmap_ros modules a file imports (at any depth: lazy imports count too)."""
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith('fastmap_ros'):
            assert node.level == 0, f'{path}: relative import'
            if node.module == 'fastmap_ros':
                yield from (f'fastmap_ros.{a.name}' for a in node.names)
            else:
                yield node.module
        elif isinstance(node, ast.Import):
            yield from (a.name for a in node.names if a.name.startswith('fastmap_ros.'))


def modules():
    for path in sorted(PACKAGE.rglob('*.py')):
        rel = path.relative_to(PACKAGE.parent).with_suffix('')
        yield path, '.'.join(rel.parts)


def test_every_module_belongs_to_a_layer():
    for path, name in modules():
        if name.endswith('__init__') and name.count('.') == 1:
            continue
        assert layer(name) in RANK, f'{name}: not in a known layer'


def test_layers_import_only_downwards():
    found = []
    for path, name in modules():
        if name == 'fastmap_ros.__init__':
            continue
        own = layer(name)
        for target in imports(path):
            other = layer(target)
            assert other in RANK, f'{name} imports unknown {target}'
            if other == own:
                continue
            if RANK[other] >= RANK[own]:
                found.append(f'{name} ({own}) imports {target} ({other})')
    assert not found, '\n'.join(found)


def test_msg_adapters_import_neither_torch_nor_rclpy():
    root = PACKAGE.parent / 'msg_adapters'
    for path in root.glob('*.py'):
        tree = ast.parse(path.read_text())
        names = [a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names]
        names += [n.module for n in ast.walk(tree) if isinstance(n, ast.ImportFrom) and n.module]
        assert not [n for n in names if n.split('.')[0] in ('torch', 'rclpy', 'fastmap_ros')], path


def test_model_files_describe_the_project_not_rounds_of_work():
    """The metadata of every shipped model file (config and info) names dates and runs, never a
    "session" of work."""
    from fastmap_ros.model.checkpoint import read_metadata
    files = sorted((PACKAGE / 'model' / 'weights').rglob('*.safetensors'))
    assert files
    for path in files:
        for key, value in read_metadata(str(path)).items():
            assert 'session' not in value.lower(), f'{path.name} {key}: {value[:200]}'
