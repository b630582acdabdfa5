"""`python -m fastmap_ros.runtime.prepare MODEL --backend B --threads N`: make a backend's ONNX
exports (and auto's decision) for a model file and cache them; the child process that
backends.prepare() starts, so that a serving model is never traced."""
import argparse
import logging
import os
import sys
import threading
import time

CHILD_NICENESS = 10  # added to the child's niceness (lowest priority is 19)


def _exit_with_parent(parent: int):
    """End this process once its parent is gone: a parent stopped between starting this child and
    keeping its handle (so it could not kill it) must not leave an export running. parent: the pid
    the parent passed (a parent gone before this runs has already left this process to init)."""
    while os.getppid() == parent:
        time.sleep(0.2)
    os._exit(1)


def main(argv=None):
    ap = argparse.ArgumentParser(prog='python -m fastmap_ros.runtime.prepare',
                                 description='Export and cache a model\'s ONNX Runtime backend(s).')
    ap.add_argument('model')
    ap.add_argument('--backend', default='auto')
    ap.add_argument('--threads', type=int, default=None)
    ap.add_argument('--parent', type=int, default=None, help='end when this process (the caller) is gone')
    args = ap.parse_args(argv)
    try:  # the work is in the background of a starting robot stack: give its processes the CPU first
        os.nice(CHILD_NICENESS)
    except OSError:
        pass
    threading.Thread(target=_exit_with_parent, args=(args.parent or os.getppid(),), daemon=True).start()
    # the heavy imports (torch) only once the watch runs: the parent may stop while they load
    from fastmap_ros.runtime.backends import BACKENDS
    from fastmap_ros.runtime.inference import FastMap
    if args.backend not in BACKENDS:
        ap.error(f'--backend must be one of {BACKENDS}')
    logging.basicConfig(level=logging.INFO, format='%(message)s')
    model = FastMap(args.model, threads=args.threads, backend=args.backend)
    print(f'{args.model}: backend {model.backend}')
    return 0 if model.backend != 'torch' or args.backend in ('torch', 'auto') else 1


if __name__ == '__main__':
    sys.exit(main())
