"""Turn user inputs (numpy arrays, torch tensors, nested lists) into checked float32 tensors.

Every public function of the model goes through `as_batch`, so a bad input fails in one place with a message
that names the argument and what was expected, never deep inside a matmul.
"""

from __future__ import annotations

import numpy as np
import torch


def as_batch(value: object, name: str, dim: int | None, device: torch.device, ndim: int = 2) -> torch.Tensor:
    """A float32 tensor of `ndim` dims whose last dim is `dim` (any size if None); 1-D input is a batch of one."""
    tensor = _as_tensor(value, name)
    if ndim == 2 and tensor.ndim == 1:
        tensor = tensor.unsqueeze(0)
    if tensor.ndim != ndim:
        expected = f"(N, {dim})" if ndim == 2 else f"({dim},)"
        raise ValueError(f"{name}: expected shape {expected}, got {tuple(tensor.shape)}")
    if dim is not None and tensor.shape[-1] != dim:
        raise ValueError(f"{name}: expected last dimension {dim}, got shape {tuple(tensor.shape)}")
    if tensor.shape[0] == 0:
        raise ValueError(f"{name}: expected at least one row, got shape {tuple(tensor.shape)}")
    if not all_finite(tensor):
        raise ValueError(f"{name}: contains NaN or infinite values")
    return tensor.to(device)


def as_rewards(value: object, n: int, device: torch.device) -> torch.Tensor:
    """Rewards as an (n,) float32 tensor, accepting (n,) or (n, 1)."""
    tensor = _as_tensor(value, "reward")
    if tensor.ndim == 2 and tensor.shape[1] == 1:
        tensor = tensor[:, 0]
    if tensor.shape != (n,):
        raise ValueError(f"reward: expected shape ({n},) or ({n}, 1) to match next_obs, got {tuple(tensor.shape)}")
    if not all_finite(tensor):
        raise ValueError("reward: contains NaN or infinite values")
    return tensor.to(device)


_ELEMENTWISE_CHECK_MAX = 1 << 16


def all_finite(tensor: torch.Tensor) -> bool:
    """No NaN or infinity in `tensor` (non-empty). `isfinite` allocates a flag per element: on a large buffer's
    embeddings (500k x 256) one `aminmax` pass, where a NaN or infinity shows in the min or max, is about 10x
    faster; on small inputs (an /act observation) `isfinite` has the lower fixed cost."""
    if tensor.numel() <= _ELEMENTWISE_CHECK_MAX:
        return bool(torch.isfinite(tensor).all())
    low, high = torch.aminmax(tensor)
    return bool(torch.isfinite(low) & torch.isfinite(high))


def _as_tensor(value: object, name: str) -> torch.Tensor:
    if isinstance(value, torch.Tensor):
        tensor = value.detach()
    else:
        try:
            array = np.asarray(value)
        except (ValueError, TypeError) as error:  # ragged nested lists
            raise ValueError(f"{name}: expected a numeric array, could not read it ({error})") from None
        if array.dtype.kind not in "biuf":
            raise ValueError(f"{name}: expected a real numeric array, got dtype {array.dtype}")
        tensor = torch.from_numpy(array) if array.flags.writeable else torch.from_numpy(array.copy())
    if tensor.is_complex() or tensor.dtype not in _REAL_DTYPES:
        raise ValueError(f"{name}: expected a real numeric array, got dtype {tensor.dtype}")
    return tensor.to(torch.float32)


_REAL_DTYPES = {
    torch.float16,
    torch.bfloat16,
    torch.float32,
    torch.float64,
    torch.int8,
    torch.int16,
    torch.int32,
    torch.int64,
    torch.uint8,
    torch.bool,
}
