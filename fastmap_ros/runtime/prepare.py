"""`python -m fastmap_ros.runtime.prepare MODEL --backend B --threads N`: make a backend's ONNX
exports (and auto's decision) for a model file and cache them; the child process that
backends.prepare() starts, so that a serving model is never traced."""
import argparse
import logging
import os
import sys
import threading
import time

from fastmap_ros.runtime.backends import BACKENDS
from fastmap_ros.runtime.inference import FastMap


def _exit_with_parent(parent: int):
    """End this process once its parent is gone: a parent stopped between starting this child and
    keeping its handle (so it could not kill it) must not leave an export running."""
    while os.getppid() == parent:
        time.sleep(0.2)
    os._exit(1)


def main(argv=None):
    threading.Thread(target=_exit_with_parent, args=(os.getppid(),), daemon=True).start()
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
