"""Zero-shot reward inference on an inference buffer: the backend scores its states, B(s') turns scores into z.

One object, `RelabelBuffer`, serves the service (named and composed rewards) and the evaluation (its zero-shot
columns). It needs both the model (B, the inference) and the simulator (reward features, scoring), and `model`
and `sim` never import each other, so it lives in its own package above them: `relabel -> model, sim`, imported
by `service` and `training`.
"""

from relabel.buffer import CHUNK, Method, RelabelBuffer

__all__ = ["CHUNK", "Method", "RelabelBuffer"]
