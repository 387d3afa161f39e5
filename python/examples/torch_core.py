"""The policy host's network in PyTorch: the one piece a PyTorch user swaps.

    python -m blindswitch.policy_host --model models/variant-i.safetensors \\
        --core python/examples/torch_core.py:TorchCore

A core has ``reset()`` and ``step(x) -> (y, alpha, h)`` (the scaled input of one tick in; the
prediction two ticks ahead, the modality attention and the new hidden state out); the host
keeps the scaling, the targets and the bus. This one loads the model file's tensors into
torch and steps the same attention-LSTM as ``blindswitch.model.AttnLstm``; a port of one's own
model (trained in PyTorch, with EIPL, ...) goes here the same way. ``make test-interop``
checks it against the NumPy core.
"""

import numpy as np
import torch


class TorchCore:
    def __init__(self, model):
        lstm = model.lstm
        self.hidden, self.attention = lstm.hidden, lstm.attention
        self.floor, self.gain = float(lstm.floor), float(lstm.gain)
        t = lambda a: torch.from_numpy(np.ascontiguousarray(a, dtype=np.float32))  # noqa: E731
        self.w, self.b, self.wy, self.by = t(lstm.w), t(lstm.b), t(lstm.wy), t(lstm.by)
        if self.attention:
            self.w1, self.b1, self.w2, self.b2 = t(lstm.w1), t(lstm.b1), t(lstm.w2), t(lstm.b2)
        self.channel_modality = torch.from_numpy(lstm.channel_modality)
        self.modalities = len(lstm.modalities)
        self.reset()

    def reset(self):
        self.h = torch.zeros(self.hidden)
        self.c = torch.zeros(self.hidden)

    @torch.no_grad()
    def step(self, x):
        x = torch.as_tensor(np.asarray(x, dtype=np.float32))
        xa = torch.cat([self.h, x])
        if self.attention:
            u = torch.tanh(xa @ self.w1 + self.b1)
            alpha = self.floor / self.modalities + (1 - self.floor) * torch.softmax(u @ self.w2 + self.b2, dim=0)
            xl = torch.cat([self.h, x * self.gain * alpha[self.channel_modality]])
        else:
            alpha = torch.ones(self.modalities)
            xl = xa
        i, f, g, o = (xl @ self.w + self.b).split(self.hidden)
        self.c = torch.sigmoid(f) * self.c + torch.sigmoid(i) * torch.tanh(g)
        self.h = torch.sigmoid(o) * torch.tanh(self.c)
        y = self.h @ self.wy + self.by
        return y.numpy(), alpha.numpy(), self.h.numpy().copy()
