"""The PyTorch core of python/examples/torch_core.py against the NumPy core (which
tests/python.rs holds to the Rust policy), over a trial's worth of ticks.

    python python/interop/check_torch_core.py MODEL
"""

import sys

import numpy as np

from blindswitch.model import Model
from blindswitch.policy_host import load_core

model = Model(sys.argv[1])
torch_core = load_core("python/examples/torch_core.py:TorchCore", model)
numpy_core = model.lstm
rng = np.random.default_rng(0)
worst = 0.0
numpy_core.reset()
torch_core.reset()
# A smooth random walk inside the scaled range, 900 ticks (a 90 s trial).
x = np.full(numpy_core.inputs, 0.5, dtype=np.float32)
for _ in range(900):
    x = np.clip(x + rng.normal(0, 0.02, x.shape).astype(np.float32), 0.1, 0.9)
    for a, b in zip(numpy_core.step(x), torch_core.step(x)):
        worst = max(worst, float(np.max(np.abs(np.asarray(a, np.float64) - np.asarray(b, np.float64)))))
print(f"torch core against the NumPy core, 900 ticks: largest difference {worst:.2e}")
assert worst < 1e-5, worst
