"""python -m fastmap_ros {train,predict,eval,demo,bag,bench,navbench,states} ..."""
import importlib
import sys

COMMANDS = {
    'train': 'fastmap_ros.training.train',
    'predict': 'fastmap_ros.tools.predict',
    'eval': 'fastmap_ros.training.evaluate',
    'demo': 'fastmap_ros.tools.demo',
    'bag': 'fastmap_ros.offline.bag_complete',
    'bench': 'fastmap_ros.tools.bench',
    'navbench': 'fastmap_ros.tools.navbench',
    'states': 'fastmap_ros.training.explore_states',
}


def main(argv=None):
    argv = sys.argv[1:] if argv is None else argv
    if not argv or argv[0] not in COMMANDS:
        print(__doc__.strip(), file=sys.stderr)
        return 2
    return importlib.import_module(COMMANDS[argv[0]]).main(argv[1:]) or 0


if __name__ == '__main__':
    sys.exit(main())
