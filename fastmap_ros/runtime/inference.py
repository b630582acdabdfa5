"""FastMap inference on 224 x 224 windows: encode observed patches, fill masked tokens with the mask
transformer, decode through the tokenizer's exact patch table, paste observed cells back."""
import os
import threading

import numpy as np
import torch

from fastmap_ros.runtime.backends import (ENV_BACKEND, is_prepared, log as backend_log, ORT_BACKENDS, prepare,
                                          select_backend, select_prior)
from fastmap_ros.runtime import fused_residual
from fastmap_ros.runtime.nearest import nearest_fill
from fastmap_ros.model.checkpoint import (DEFAULT_MODEL, load_context_decoder, load_goal_prior, load_house_completion,
                                          load_model)
from fastmap_ros.model.layers import GRID, LAYER_NAMES, NUM_LAYERS, PATCH
from fastmap_ros.model.tokenizer import patches_to_map

DECODE_MODES = ('expected', 'argmax')


class FastMap:
    """A loaded model. complete_windows() is the whole method on a batch of windows.

    decode: 'argmax' decodes each masked patch from its most likely token (default: it measured
    better on every objmask50 metric on the held-out floors); 'expected' decodes the expectation of
    the patch under the token distribution. The goal likelihood is always the expectation.
    min_observed: a patch whose observed share is below this is given to the transformer as the mask
    token; otherwise it is encoded from its observed cells (unobserved ones read as empty).
    backend: where the token step (encode + transformer + softmax) runs, one of backends.BACKENDS
    ('torch', 'torch-bf16', 'onnx', 'onnx-int8', 'auto'; None: $FASTMAP_BACKEND or 'torch'); self.backend
    says which one it got (an ONNX Runtime problem falls back to torch with a warning). The goal
    prior's U-Net runs on ONNX Runtime with the ORT backends, else on torch (self.prior_backend).
    background: when the backend needs an export or auto's measurement first, run on torch now and
    prepare it in a child process, switching once it is ready (then on_backend(name) is called);
    a start that never waits for an export (the node).
    use_context: decode through the model file's context decoder when it has one (context_decoder.py;
    self.use_context can be switched at any time); False: the patch table only, as in the paper."""

    def __init__(self, model_path: str = None, threads: int = None, decode: str = 'argmax',
                 min_observed: float = 0.5, backend: str = None, background: bool = False,
                 on_backend=None, use_context: bool = True):
        if decode not in DECODE_MODES:
            raise ValueError(f'decode must be one of {DECODE_MODES}, not {decode!r}')
        if threads:
            torch.set_num_threads(int(threads))
        self.path = model_path or DEFAULT_MODEL
        self.cfg, self.tokenizer, self.transformer, self.info = load_model(self.path)
        self.decode = decode
        # the model file's context decoder (None without one); use_context can switch it off at any time
        self.context = load_context_decoder(self.path, self.cfg)
        self.use_context = bool(use_context)
        # the model file's house-scale goal prior (None without one): runtime/house_prior.py
        self.prior = load_goal_prior(self.path, self.cfg)
        # the model file's house-scale completion (None without one): runtime/house_map.py
        self.house = load_house_completion(self.path, self.cfg)
        self.min_observed = float(min_observed)
        self.layer_names = tuple(self.cfg.get('layer_names', LAYER_NAMES))
        self.mask_index = self.transformer.mask_index
        # (2^b, C*16*16): decoded probabilities of every token; decoding is a lookup / matmul
        self.table = self.tokenizer.patch_table().reshape(self.tokenizer.vocab_size, -1)
        # the residual decoder's fused path (fused_residual.py): the default decoding's fast form
        self.fused = True  # False: the reference path (the decoder's forward), for comparisons
        self._fused = (fused_residual.FusedResidual(self.context, self.table)
                       if self.context is not None and fused_residual.supports(self.context) else None)
        self._fused_bf16 = None  # the same in bfloat16, made when the backend is torch-bf16
        requested = backend or os.environ.get(ENV_BACKEND) or 'torch'
        self._threads = int(threads or torch.get_num_threads())
        self.preparing = None  # the backend being prepared in the background, if any
        self._child, self._cancelled = None, False
        if background and requested in ('auto',) + ORT_BACKENDS and \
                not is_prepared(self.path, requested, self._threads):
            self.backend, self._runner = 'torch', None
            self.preparing = requested
            threading.Thread(target=self._prepare_backend, args=(requested, on_backend),
                             name='fastmap_backend', daemon=True).start()
        else:
            self.backend, self._runner = select_backend(self, backend, threads)
        self.prior_backend, self._prior_runner = select_prior(self, self.backend, self._threads)
        self.house_backend, self._house_runner = select_prior(self, self.backend, self._threads, part='house')

    def _prepare_backend(self, backend, on_backend):
        try:
            chosen = prepare(self.path, backend, self._threads, started=self._keep_child)
            if chosen:  # auto: the child's choice, so that its measurement is not made again here
                name, runner = select_backend(self, chosen, self._threads)
                self.prior_backend, self._prior_runner = select_prior(self, name, self._threads, export=False)
                self.house_backend, self._house_runner = select_prior(self, name, self._threads, export=False,
                                                                      part='house')
                self._runner, self.backend = runner, name  # the next call uses it
        except Exception as e:  # noqa: BLE001 - stay on torch
            backend_log.warning('fastmap: backend %s not prepared (%s); staying on torch', backend, e)
        self.preparing = None
        if on_backend is not None and not self._cancelled:
            on_backend(self.backend)

    def _keep_child(self, proc):
        self._child = proc
        if self._cancelled:
            proc.kill()

    def cancel_preparation(self):
        """Stop a background preparation (its child process); the model stays on its backend."""
        self._cancelled = True
        child = self._child
        if child is not None and child.poll() is None:
            child.kill()

    def prior_logits(self, x: np.ndarray) -> np.ndarray:
        """The goal prior's logits (1, categories, h, w) for its input x (1, C, h, w) float32, on
        its backend (prior_backend)."""
        runner = self._prior_runner
        if runner is not None:
            return runner(x)
        with torch.no_grad():
            return self.prior(torch.from_numpy(np.ascontiguousarray(x, np.float32))).numpy()

    def house_logits(self, x: np.ndarray) -> np.ndarray:
        """The house completion's logits (1, 16, h, w) for its input x (1, C, h, w) float32, on its
        backend (house_backend)."""
        runner = self._house_runner
        if runner is not None:
            return runner(x)
        with torch.no_grad():
            return self.house(torch.from_numpy(np.ascontiguousarray(x, np.float32))).numpy()

    @property
    def name(self) -> str:
        return self.cfg.get('name', os.path.basename(self.path))

    @property
    def settings_key(self) -> tuple:
        """What a window's result depends on besides its input (tiling.WindowCache's key)."""
        return (id(self), self.backend, self.context_active, self.decode, self.min_observed)

    @property
    def context_active(self) -> bool:
        """Whether completions go through the context decoder (the model has one and it is on)."""
        return self.context is not None and self.use_context

    @property
    def num_params(self) -> int:
        parts = ((self.tokenizer, self.transformer) + ((self.context,) if self.context_active else ())
                 + ((self.prior,) if self.prior is not None else ())
                 + ((self.house,) if self.house is not None else ()))
        return sum(p.numel() for m in parts for p in m.parameters())

    @property
    def size_bytes(self) -> int:
        return os.path.getsize(self.path)

    @torch.no_grad()
    def tokens_in(self, layers: torch.Tensor, observed: torch.Tensor):
        """-> (tokens (B, 196) with masked patches set to the mask index, patch_masked (B, 196))."""
        x = layers * observed.unsqueeze(1)
        tokens = self.tokenizer.encode(x)
        share = observed.float().view(-1, GRID, PATCH, GRID, PATCH).mean((2, 4)).flatten(1)
        masked = share < self.min_observed
        return torch.where(masked, torch.full_like(tokens, self.mask_index), tokens), masked

    @torch.no_grad()
    def token_probs(self, tokens: torch.Tensor, goals: torch.Tensor, conditional: bool = True):
        """Transformer distribution over token indices (B, 196, 2^b); goals -1 = no goal token."""
        logits = self.transformer(tokens, goals if conditional else None)
        return torch.softmax(logits.float(), -1)

    def _token_step(self, layers, observed, goals, conditional):
        """-> (own tokens (B, 196) with masked patches' own token clamped, patch_masked (B, 196),
        probs (B, 196, 2^b)) from the backend of the moment."""
        runner = self._runner  # read once: a background preparation may switch it
        if runner is None:
            tokens, masked = self.tokens_in(layers, observed)
            probs = self.token_probs(tokens, goals, conditional)
        else:
            tokens, masked, probs = runner(layers, observed, goals, conditional, self.min_observed)
        return tokens.clamp_max(self.mask_index - 1), masked, probs

    def _goal_likelihood(self, own, masked, probs, goals):
        """(B, 224, 224) marginal probability of each case's goal layer (always the expectation under
        the token distribution on masked patches; the own token's decode elsewhere); 0 without a goal."""
        B = own.shape[0]
        g = goals.clamp_min(1)
        goal_table = self.table.view(-1, NUM_LAYERS, PATCH * PATCH)  # V, C, 256
        gl = goal_table[own, g.view(B, 1)]  # B, 196, 256
        for goal in g.unique().tolist():
            rows = masked & (g == goal).view(B, 1)
            gl[rows] = probs[rows] @ goal_table[:, goal]
        gl = patches_to_map(gl.view(B, GRID, GRID, 1, PATCH, PATCH))[:, 0]
        return torch.where((goals >= 1).view(B, 1, 1), gl, torch.zeros_like(gl))

    @torch.no_grad()
    def patch_decode(self, layers, observed, goals, conditional: bool = True, return_tokens: bool = False):
        """The tokenizer's decode of the completed token grid, before the context decoder and
        paste-back. Tensors in: layers (B, 16, 224, 224) float, observed (B, 224, 224) bool, goals (B,)
        int64. Returns (decoded (B, 16, 224, 224), goal likelihood (B, 224, 224)) tensors, and with
        return_tokens (argmax decoding only) the completed token grid (B, 196) as a third."""
        B = layers.shape[0]
        own, masked, probs = self._token_step(layers, observed, goals, conditional)
        # observed patches decode their own token by table lookup; only masked patches need the
        # expectation under the transformer's distribution (or its argmax)
        decoded = self.table[own]  # B, 196, C*16*16
        probs_m = probs[masked]
        decoded[masked] = self.table[probs_m.argmax(-1)] if self.decode == 'argmax' else probs_m @ self.table
        out = patches_to_map(decoded.view(B, GRID, GRID, NUM_LAYERS, PATCH, PATCH))
        gl = self._goal_likelihood(own, masked, probs, goals)
        if return_tokens:
            if self.decode != 'argmax':
                raise ValueError('return_tokens needs argmax decoding')
            own = own.clone()
            own[masked] = probs_m.argmax(-1)
            return out, gl, own
        return out, gl

    def _fused_path(self):
        """The fused decoder of the backend of the moment: with torch-bf16 its convolutions are
        bfloat16 too (eval's metrics stayed within 0.5 points of fp32, docs/EVALUATION.md)."""
        if self.backend != 'torch-bf16':
            return self._fused
        if self._fused_bf16 is None:
            self._fused_bf16 = fused_residual.FusedResidual(self.context, self.table, torch.bfloat16)
        return self._fused_bf16

    @torch.no_grad()
    def fused_decode(self, layers, observed, goals, conditional: bool = True):
        """complete_windows' probabilities and goal likelihood (tensors, before the likelihood's
        paste-back) through the residual decoder's fused path; None where it does not apply."""
        if not self.fused or self._fused is None or not self.use_context or self.decode != 'argmax':
            return None
        own, masked, probs = self._token_step(layers, observed, goals, conditional)
        completed = torch.where(masked, probs.argmax(-1), own)
        gl = self._goal_likelihood(own, masked, probs, goals)
        goals = goals if conditional else torch.full_like(goals, -1)
        out = self._fused_path()(layers, observed, goals, completed, gl)
        return out, goal_output(self.context, out, gl, goals)

    @torch.no_grad()
    def context_logits(self, layers, observed, goals, conditional: bool = True):
        """The context decoder's per-layer logits (its offsets included) before paste-back, and the
        goal likelihood; tensors as patch_decode. Needs a context decoder."""
        out, gl = self.patch_decode(layers, observed, goals, conditional)
        goals = goals if conditional else torch.full_like(goals, -1)
        if getattr(self.context, 'needs_distance', False):
            nearest, dist = nearest_fill(layers.numpy(), observed.numpy(), return_distance=True)
            return self.context(out, layers, observed, torch.from_numpy(nearest), gl, goals,
                                torch.from_numpy(dist)), gl
        nearest = torch.from_numpy(nearest_fill(layers.numpy(), observed.numpy()))
        return self.context(out, layers, observed, nearest, gl, goals), gl

    @torch.no_grad()
    def complete_windows(self, layers, observed, goals, conditional: bool = True):
        """layers (B, 16, 224, 224) in [0, 1], observed (B, 224, 224) bool, goals (B,) layer 1..15
        or -1. Returns numpy (probs (B, 16, 224, 224) float32, goal_likelihood (B, 224, 224) float32)."""
        layers = torch.as_tensor(np.asarray(layers), dtype=torch.float32)
        observed = torch.as_tensor(np.asarray(observed, dtype=bool))
        goals = torch.as_tensor(np.asarray(goals, dtype=np.int64)).reshape(-1)
        B = layers.shape[0]
        fused = self.fused_decode(layers, observed, goals, conditional)
        if fused is not None:  # observed cells already pasted back
            out, gl = fused
        else:
            if self.context_active:
                logits, gl = self.context_logits(layers, observed, goals, conditional)
                out = torch.sigmoid(logits)
                gl = goal_output(self.context, out, gl, goals if conditional else torch.full_like(goals, -1))
            else:
                out, gl = self.patch_decode(layers, observed, goals, conditional)
            out = torch.where(observed.unsqueeze(1), layers, out)  # paste-back: observed cells are the input
        g = goals.clamp_min(1)
        goal_layer = layers[torch.arange(B), g]
        gl = torch.where(observed, goal_layer * (goals >= 1).view(B, 1, 1), gl)
        return out.numpy(), gl.numpy()


def goal_output(decoder, probs, likelihood, goals):
    """The goal likelihood a decoder's `goal_output` asks for: the transformer's (as given), the
    decoder's probability of each goal case's goal layer, or the mean of the two."""
    mode = getattr(decoder, 'goal_output', 'transformer')
    if mode == 'transformer':
        return likelihood
    rows = torch.nonzero(goals >= 1).flatten()
    out = likelihood.clone()
    if len(rows):
        own = probs[rows, goals[rows]]
        out[rows] = own if mode == 'decoder' else 0.5 * (own + likelihood[rows])
    return out


def merge_goals(probs: np.ndarray, likelihood: np.ndarray):
    """Results of one window for several goals, (G, 16, H, W) and (G, H, W) -> one (16, H, W), (H, W):
    per cell, the run whose own goal is most likely there gives the layers (per-pixel argmax)."""
    best = likelihood.argmax(0)
    merged = np.take_along_axis(probs, best[None, None], 0)[0]
    return merged, np.take_along_axis(likelihood, best[None], 0)[0]
