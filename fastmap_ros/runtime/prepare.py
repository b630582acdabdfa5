"""`python -m fastmap_ros.runtime.prepare MODEL --backend B --threads N`: make a backend's ONNX
exports (and auto's decision) for a model file and cache them; the child process that
backends.prepare() starts, so that a serving model is never traced."""
import argparse
import logging
import sys

from fastmap_ros.runtime.backends import BACKENDS
from fastmap_ros.runtime.inference import FastMap


def main(argv=None):
    ap = argparse.ArgumentParser(prog='python -m fastmap_ros.runtime.prepare',
                                 description='Export and cache a model\'s ONNX Runtime backend(s).')
    ap.add_argument('model')
    ap.add_argument('--backend', choices=BACKENDS, default='auto')
    ap.add_argument('--threads', type=int, default=None)
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format='%(message)s')
    model = FastMap(args.model, threads=args.threads, backend=args.backend)
    print(f'{args.model}: backend {model.backend}')
    return 0 if model.backend != 'torch' or args.backend in ('torch', 'auto') else 1


if __name__ == '__main__':
    sys.exit(main())
