"""One settings home: params/completer.yaml, the node's parameters and the bag tool's options are
fastmap_ros.settings, value for value."""
from pathlib import Path

import pytest
import yaml

from fastmap_ros import settings
from fastmap_ros.offline import bag_complete

ROOT = Path(__file__).resolve().parent.parent


def test_params_file_is_generated_from_the_settings():
    text = (ROOT / 'params' / 'completer.yaml').read_text()
    assert text == settings.params_yaml(), 'regenerate: python -m fastmap_ros.settings > params/completer.yaml'
    params = yaml.safe_load(text)['/**']['ros__parameters']  # any namespace and node name
    assert params == {s.name: s.default for s in settings.SETTINGS}


def test_bag_tool_options_default_to_the_settings():
    args = bag_complete.build_parser().parse_args(['in.mcap', 'out.mcap'])
    for name in bag_complete.SETTINGS:
        assert getattr(args, name) == settings.default(name), name
    assert args.patch_decoder is False  # the context decoder, as the node's context_decoder: true


@pytest.mark.parametrize('argv, text', [
    (['--threads', '0'], '--threads must be in 1..64'),
    (['--window-overlap', '0.9'], '--window-overlap must be in 0.0..0.75'),
    (['--backend', 'gpu'], "invalid choice: 'gpu'"),
    (['--max-partial-sets', '0'], '--max-partial-sets must be in 1..1024'),
])
def test_bag_tool_refuses_options_out_of_range(argv, text, capsys):
    with pytest.raises(SystemExit) as e:
        bag_complete.main(['in.mcap', 'out.mcap', *argv])
    assert e.value.code == 2
    assert text in capsys.readouterr().err


def test_setting_check_names_the_setting():
    with pytest.raises(ValueError, match='likelihood_smoothing must be in 0.0..20.0'):
        settings.BY_NAME['likelihood_smoothing'].check(21.0)
    with pytest.raises(ValueError, match='input_durability must be one of'):
        settings.BY_NAME['input_durability'].check('latched')


def test_the_installed_package_finds_its_params(tmp_path):
    """Outside the source tree (an installed package, run from elsewhere), the params/ files come
    from share/fastmap_ros/params: the dataset tools (navbench, eval, states) read splits.yaml there."""
    import subprocess
    import sys
    env = {k: v for k, v in __import__('os').environ.items() if k != 'PYTHONPATH'}
    code = ('from fastmap_ros.model.config import PARAMS_DIR; import os, fastmap_ros; '
            'print(PARAMS_DIR); print(os.path.dirname(fastmap_ros.__file__)); '
            'print(os.path.isfile(os.path.join(PARAMS_DIR, "splits.yaml")))')
    out = subprocess.run([sys.executable, '-c', code], cwd=tmp_path, env=env, capture_output=True, text=True,
                         timeout=120, check=True).stdout.split('\n')
    params, package, found = out[:3]
    assert package != str(ROOT / 'fastmap_ros'), 'the test needs the installed package, not the source tree'
    assert params.endswith(str(Path('share') / 'fastmap_ros' / 'params')) and found == 'True', out
