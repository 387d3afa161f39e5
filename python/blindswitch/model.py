"""A model file of the project in NumPy: the attention-LSTM's online step, batch 1.

A model file is safetensors weights with its whole description as JSON in the header's
metadata under ``blindswitch`` (variant, architecture, normalisation bounds, modality layout;
``crates/model/src/file.rs``). The step is the Rust policy's (``crates/model/src/lstm.rs``):

- attention: ``alpha = floor / M + (1 - floor) * softmax(W2 tanh(W1 [h; x] + b1) + b2)``;
  each modality's inputs times ``gain * alpha[m]``;
- LSTM: ``z = [h; x_weighted] W + b``, gates ``i f g o``;
- head: ``y = h Wy + by``, the input two ticks ahead, scaled to [0.1, 0.9].

A PyTorch user replaces :meth:`AttnLstm.step` (or hands :class:`Policy` another object with
``reset()`` and ``step(x) -> (y, alpha, h)``); the scaling and the targets stay as they are.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from safetensors import safe_open

#: The metadata key the description is stored under.
METADATA_KEY = "blindswitch"
#: The file format this reads.
FORMAT = 1
#: The scaled range of every input: [LOW, HIGH].
LOW, HIGH = np.float32(0.1), np.float32(0.9)
#: Joints of the hand.
JOINTS = 16
#: The modalities' slots in ``PolicyOutput.attention``.
ATTENTION_SLOTS = {"tactile_whole": 0, "tactile_thumb": 1, "joints": 2, "torques": 3}


class ModelFileError(ValueError):
    """A model file that cannot be read or does not fit its description; names the file."""


@dataclass
class Bounds:
    """Min-max bounds per channel, as the dataset found them."""

    lo: np.ndarray
    hi: np.ndarray

    def scale(self, v: np.ndarray) -> np.ndarray:
        """Each channel to [0.1, 0.9]; a constant channel to 0.5."""
        v = np.asarray(v, dtype=np.float32)
        span = self.hi - self.lo
        ok = span > 0
        out = np.full(v.shape, np.float32(0.5) * (LOW + HIGH), dtype=np.float32)
        out[ok] = LOW + (HIGH - LOW) * (v[ok] - self.lo[ok]) / span[ok]
        return out

    def unscale(self, s: np.ndarray) -> np.ndarray:
        """Undoes :meth:`scale`; a constant channel is its value."""
        s = np.asarray(s, dtype=np.float32)
        span = self.hi - self.lo
        ok = span > 0
        out = self.lo.copy()
        out[ok] = self.lo[ok] + (s[ok] - LOW) * span[ok] / (HIGH - LOW)
        return out


def _bounds(meta: dict, name: str) -> Bounds:
    b = meta["bounds"][name]
    return Bounds(np.asarray(b["min"], dtype=np.float32), np.asarray(b["max"], dtype=np.float32))


class AttnLstm:
    """The attention-LSTM of a model file, stepped one tick at a time."""

    def __init__(self, arch: dict, tensors: dict[str, np.ndarray], dtype=np.float32):
        self.modalities = [(m, int(n)) for m, n in arch["modalities"]]
        self.hidden = int(arch["hidden"])
        self.attention = bool(arch["attention"])
        self.floor = np.float32(arch.get("attention_floor", 0.0))
        self.gain = np.float32(arch.get("attention_gain", 1.0))
        self.inputs = sum(n for _, n in self.modalities)
        self.dtype = dtype
        t = {k: v.astype(dtype) for k, v in tensors.items()}
        self.w, self.b = t["lstm.w"], t["lstm.b"]
        self.wy, self.by = t["head.w"], t["head.b"]
        if self.attention:
            self.w1, self.b1, self.w2, self.b2 = t["attn.w1.w"], t["attn.w1.b"], t["attn.w2.w"], t["attn.w2.b"]
        self.channel_modality = np.repeat(np.arange(len(self.modalities)), [n for _, n in self.modalities])
        self.reset()

    def reset(self):
        """Forgets the recurrent state (a new trial)."""
        self.h = np.zeros(self.hidden, dtype=self.dtype)
        self.c = np.zeros(self.hidden, dtype=self.dtype)

    def step(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Takes ``x(t)`` (scaled), advances the state; the prediction of ``x(t + 2)``, the
        attention weights (all 1 without attention) and the new hidden state."""
        x = np.asarray(x, dtype=self.dtype)
        xa = np.concatenate([self.h, x])
        m = len(self.modalities)
        if self.attention:
            u = np.tanh(xa @ self.w1 + self.b1)
            s = u @ self.w2 + self.b2
            e = np.exp(s - s.max())
            alpha = (self.floor / np.float32(m) + (1 - self.floor) * (e / e.sum())).astype(self.dtype)
            xl = np.concatenate([self.h, x * self.gain * alpha[self.channel_modality]])
        else:
            alpha = np.ones(m, dtype=self.dtype)
            xl = xa
        z = xl @ self.w + self.b
        n = self.hidden
        sig = lambda v: 1 / (1 + np.exp(-v))  # noqa: E731
        i, f, g, o = sig(z[:n]), sig(z[n : 2 * n]), np.tanh(z[2 * n : 3 * n]), sig(z[3 * n :])
        self.c = f * self.c + i * g
        self.h = o * np.tanh(self.c)
        y = self.h @ self.wy + self.by
        return y, alpha, self.h.copy()


@dataclass
class StepOut:
    """What one tick gives: the command's targets and effort, and the policy's outputs."""

    #: Joint targets, radians.
    target_rad: np.ndarray
    #: Feed-forward torque per joint (the predicted torque; zero with ``targets="position"``).
    effort: np.ndarray
    #: The whole prediction, scaled.
    predicted: np.ndarray
    #: Attention in the order whole, thumb, joints, torques (0 for an absent modality).
    attention: np.ndarray
    #: The new hidden state.
    hidden: np.ndarray


class Model:
    """A model file: its description, bounds and attention-LSTM."""

    def __init__(self, path: str | Path, dtype=np.float32):
        self.path = Path(path)
        try:
            data = self.path.read_bytes()
            with safe_open(str(self.path), framework="numpy") as f:
                raw = (f.metadata() or {}).get(METADATA_KEY)
                names = [k for k in f.keys() if k.startswith(("lstm.", "head.", "attn."))]
                tensors = {k: f.get_tensor(k) for k in names}
        except (OSError, ValueError, RuntimeError) as e:
            raise ModelFileError(f"{self.path}: not a readable model file: {e}") from None
        if raw is None:
            raise ModelFileError(f"{self.path}: no `{METADATA_KEY}` description in the safetensors metadata")
        self.meta = json.loads(raw)
        if self.meta.get("format") != FORMAT:
            raise ModelFileError(f"{self.path}: metadata field `format`: {self.meta.get('format')} is not {FORMAT}")
        #: ``<name>@<first 12 hex digits of the file's SHA-256>``, as the Rust policy names it.
        self.file_id = f"{self.meta['name']}@{hashlib.sha256(data).hexdigest()[:12]}"
        self.name = self.meta["name"]
        self.variant = self.meta["variant"]
        self.joints = _bounds(self.meta, "joints")
        self.torques = _bounds(self.meta, "torques")
        self.lstm = AttnLstm(self.meta["lstm"], tensors, dtype)
        self._offsets = {}
        at = 0
        for m, n in self.lstm.modalities:
            self._offsets[m] = (at, n)
            at += n

    def offset_of(self, modality: str) -> tuple[int, int] | None:
        """Where a modality's channels lie in the input and the prediction."""
        return self._offsets.get(modality)


class Policy:
    """The model in the loop, apart from the bus: a tick's hand state and features in, the
    command and outputs out (the Rust ``Policy`` of ``services/policy``)."""

    def __init__(self, model: Model, targets: str = "force", core=None):
        if targets not in ("force", "position"):
            raise ValueError(f"targets `{targets}` is neither `force` nor `position`")
        self.model = model
        self.targets = targets
        #: What steps the network: anything with ``reset()`` and ``step(x) -> (y, alpha, h)``.
        self.core = core if core is not None else model.lstm

    def reset(self):
        self.core.reset()

    def inputs(self, position_rad, torque, whole, thumb) -> np.ndarray:
        """The scaled input of one tick, in the model's modality order."""
        parts = []
        for m, _ in self.model.lstm.modalities:
            if m == "tactile_whole":
                parts.append(np.asarray(whole, dtype=np.float32))
            elif m == "tactile_thumb":
                parts.append(np.asarray(thumb, dtype=np.float32))
            elif m == "joints":
                parts.append(self.model.joints.scale(np.asarray(position_rad, dtype=np.float64).astype(np.float32)))
            elif m == "torques":
                parts.append(self.model.torques.scale(np.asarray(torque, dtype=np.float64).astype(np.float32)))
            else:
                raise ModelFileError(f"{self.model.path}: modality `{m}` is not one this host knows")
        return np.concatenate(parts)

    def step(self, position_rad, torque, whole, thumb) -> StepOut:
        """One tick."""
        y, alpha, h = self.core.step(self.inputs(position_rad, torque, whole, thumb))
        y = np.asarray(y, dtype=np.float32)
        target = np.asarray(position_rad, dtype=np.float64).copy()
        effort = np.zeros(JOINTS)
        joints = self.model.offset_of("joints")
        if joints is not None:
            at, _ = joints
            target = self.model.joints.unscale(y[at : at + JOINTS]).astype(np.float64)
            torques = self.model.offset_of("torques")
            if self.targets == "force" and torques is not None:
                at, _ = torques
                effort = self.model.torques.unscale(y[at : at + JOINTS]).astype(np.float64)
        attention = np.zeros(4, dtype=np.float32)
        for (m, _), a in zip(self.model.lstm.modalities, np.asarray(alpha, dtype=np.float32)):
            attention[ATTENTION_SLOTS[m]] = a
        return StepOut(target, effort, y, attention, np.asarray(h, dtype=np.float32))
