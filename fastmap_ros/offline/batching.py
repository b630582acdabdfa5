"""Several maps completed at once through one model call, each with MapCompleter's own code, so
that every result equals a single-map call (the bag tool's --batch)."""
import copy
import threading
from concurrent.futures import ThreadPoolExecutor

import numpy as np

from fastmap_ros.completion.completer import MapCompleter

MAX_WINDOWS = 32  # windows in one model call (tiling.complete_map's max_batch)
DEFAULT_BATCH = 1  # batching gave no measurable gain on a 2-core CPU: see benchmarks/bench_bag.py
# backends whose result for a window does not depend on the other windows of its batch (every one:
# the int8 graph runs one window per call, see runtime/backends.PER_WINDOW)
BATCH_INVARIANT_BACKENDS = ('torch', 'torch-bf16', 'onnx', 'onnx-int8')


class _WindowRequest:
    """One complete_windows() call of a map being completed, waiting for its batch."""

    def __init__(self, layers, observed, goals, conditional):
        self.layers = np.asarray(layers, np.float32)
        self.observed = np.asarray(observed, bool)
        self.goals = np.asarray(goals, np.int64).reshape(-1)
        self.conditional = bool(conditional)
        self.result = self.error = None
        self.done = False


class _GatheringModel:
    """Stands in for the FastMap inside a MapCompleter: complete_windows() hands its windows to
    the BatchCompleter and waits for the batched result; all else is the real model's."""

    def __init__(self, model, batcher):
        self._model = model
        self._batcher = batcher

    def __getattr__(self, name):
        return getattr(self._model, name)

    def complete_windows(self, layers, observed, goals, conditional=True):
        return self._batcher._request(_WindowRequest(layers, observed, goals, conditional))


def _outcome(job, completer):
    try:
        return job(completer)
    except Exception as e:  # the caller decides which failures are the map's fault
        return e


def _chunks(requests, max_windows):
    """Whole requests packed into model calls of at most max_windows windows (or one request)."""
    chunk, size = [], 0
    for req in requests:
        if chunk and size + len(req.goals) > max_windows:
            yield chunk
            chunk, size = [], 0
        chunk.append(req)
        size += len(req.goals)
    if chunk:
        yield chunk


class BatchCompleter:
    """Completes several maps at once with one MapCompleter.

    Each map runs MapCompleter's own code (what the node runs) in a worker thread; once every map
    in flight waits for the model, their model calls run as one batch in the calling thread (the
    model never competes with the workers for the GIL). The model treats every window of a batch
    independently, so each result equals that of a single-map call; for a backend that does not
    (see BATCH_INVARIANT_BACKENDS) maps run one at a time, unbatched.
    """

    def __init__(self, completer: MapCompleter, batch: int = DEFAULT_BATCH,
                 max_windows: int = MAX_WINDOWS):
        self.completer = completer
        self.invariant = getattr(completer.model, 'backend', 'torch') in BATCH_INVARIANT_BACKENDS
        self.batch = max(1, int(batch)) if self.invariant else 1
        self.max_windows = max(1, int(max_windows))
        self._cond = threading.Condition()
        self._running = 0  # jobs computing (neither waiting for the model nor finished)
        self._requests = []
        self._cancelled = False
        self._pool = None

    def __enter__(self):
        return self

    def __exit__(self, exc_type, exc, tb):
        if exc_type is not None:  # e.g. Ctrl-C while jobs wait for the model: let them end
            self._cancel()
        self.close()
        return False

    def close(self):
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None

    def _cancel(self):
        with self._cond:
            self._cancelled = True
            for req in self._requests:
                req.error, req.done = RuntimeError('batch cancelled'), True
            self._requests = []
            self._cond.notify_all()

    def complete_many(self, jobs) -> list:
        """jobs: callables job(completer) -> CompletionResult, such as
        ``lambda c: c.complete_label_msg(msg, goals)``. -> one outcome per job, in order: its
        result, or the exception it raised. Runs `batch` jobs at a time."""
        jobs = list(jobs)
        outcomes = []
        for start in range(0, len(jobs), self.batch):
            outcomes += self._run_batch(jobs[start:start + self.batch])
        return outcomes

    def _run_batch(self, jobs):
        if len(jobs) == 1:
            return [_outcome(jobs[0], self.completer)]
        if self._pool is None:
            self._pool = ThreadPoolExecutor(self.batch, thread_name_prefix='fastmap_batch')
        gathering = copy.copy(self.completer)  # the completer's settings now, the model's stand-in
        gathering.model = _GatheringModel(self.completer.model, self)
        with self._cond:
            self._running = len(jobs)
        futures = [self._pool.submit(self._run_job, job, gathering) for job in jobs]
        while True:
            with self._cond:
                self._cond.wait_for(lambda: self._running == 0)
                requests, self._requests = self._requests, []
            if not requests:  # nobody computing, nobody waiting: all done
                return [future.result() for future in futures]
            self._serve(requests)

    def _run_job(self, job, completer):
        try:
            return _outcome(job, completer)
        finally:
            with self._cond:
                self._running -= 1
                self._cond.notify_all()

    def _request(self, req):  # in a worker thread
        with self._cond:
            if self._cancelled:
                raise RuntimeError('batch cancelled')
            self._requests.append(req)
            self._running -= 1
            self._cond.notify_all()
            self._cond.wait_for(lambda: req.done)
        if req.error is not None:
            raise req.error
        return req.result

    def _serve(self, requests):  # in the calling thread, while every job waits or is done
        model = self.completer.model
        for conditional in sorted({req.conditional for req in requests}):
            group = [req for req in requests if req.conditional == conditional]
            for chunk in _chunks(group, self.max_windows):
                try:
                    probs, likelihood = model.complete_windows(
                        np.concatenate([req.layers for req in chunk]),
                        np.concatenate([req.observed for req in chunk]),
                        np.concatenate([req.goals for req in chunk]), conditional=conditional)
                except Exception as e:
                    for req in chunk:
                        req.error = e
                    continue
                start = 0
                for req in chunk:
                    end = start + len(req.goals)
                    req.result = (probs[start:end], likelihood[start:end])
                    start = end
        with self._cond:
            for req in requests:
                req.done = True
            self._running += len(requests)
            self._cond.notify_all()
