"""Inference buffers as arrays of next states: our safetensors file and Meta Motivo's published HDF5 file.

A buffer row is a transition; reward inference scores its *next* state and embeds its next observation.
- Ours (`inference_buffer.safetensors`, `model.save_inference_buffer`): `qpos`, `qvel` are next states, with
  `ctrl` (the control a reward's control term sees), `action` and `observation` (next) optional.
- Meta Motivo's (`buffer_inference_500000.hdf5`, read with h5py: the optional extra `humenv`): the next
  state either as flat `next_qpos`, `next_qvel`, `next_observation` datasets or in a `next` group
  (`next/qpos`, ...), plus `action`, as the reference's `RewardWrapper` finds them. Only those are read.
`read_buffer` returns our keys for either file; `next_states` checks them against a backend's sizes.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

HDF5_SUFFIXES = (".hdf5", ".h5")
NEXT_FIELDS = ("qpos", "qvel", "observation")  # read as the next state's, under either spelling


def read_buffer(path: str | Path) -> dict[str, np.ndarray]:
    """The arrays of a buffer file (by suffix: HDF5 or safetensors) under our keys; ValueError names the fault."""
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"{path}: no such file (an inference buffer is a .safetensors or .hdf5 file)")
    if path.suffix in HDF5_SUFFIXES:
        return _read_hdf5(path)
    from safetensors import SafetensorError
    from safetensors.numpy import load_file

    try:
        return load_file(str(path))
    except (SafetensorError, OSError) as error:
        raise ValueError(f"{path}: not a readable safetensors file ({error})") from None


def _read_hdf5(path: Path) -> dict[str, np.ndarray]:
    try:
        import h5py
    except ImportError:
        raise ImportError(f"{path}: reading HDF5 buffers needs h5py: pip install 'bfm-service[humenv]'") from None
    try:
        handle = h5py.File(path, "r")
    except OSError as error:
        raise ValueError(f"{path}: not a readable HDF5 file ({error})") from None
    with handle:
        found = {}
        for field in NEXT_FIELDS:
            for key in (f"next_{field}", f"next/{field}"):
                if key in handle and isinstance(handle[key], h5py.Dataset):
                    found[field] = handle[key][()]
                    break
        if "action" in handle and isinstance(handle["action"], h5py.Dataset):
            found["action"] = handle["action"][()]
        available = sorted(handle.keys())
    missing = [f for f in ("qpos", "qvel") if f not in found]
    if missing:
        raise ValueError(
            f"{path}: no next-state {missing} (looked for next_<name> datasets and a 'next' group); it has {available}"
        )
    return found


def next_states(
    arrays: dict[str, np.ndarray], nq: int, nv: int, nu: int, obs_dim: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray | None, np.ndarray | None]:
    """(qpos, qvel, ctrl or None, observation or None) of a buffer's next states, checked, in their stored
    dtypes (a float32 buffer of 500k rows stays half the size; consumers widen exactly where they need to)."""
    qpos, qvel = arrays.get("qpos"), arrays.get("qvel")
    ctrl = arrays.get("ctrl", arrays.get("action"))  # HumEnv's ctrl is the action, as the reference scores it
    obs = arrays.get("observation")
    for name, array, width in (
        ("qpos", qpos, nq),
        ("qvel", qvel, nv),
        ("ctrl/action", ctrl, nu),
        ("observation", obs, obs_dim),
    ):
        if array is None and name in ("ctrl/action", "observation"):
            continue
        if array is None or array.ndim != 2 or array.shape[1] != width:
            got = None if array is None else list(array.shape)
            raise ValueError(f"'{name}' must be (N, {width}), got {got}")
        if len(array) != len(qpos):
            raise ValueError(f"'{name}' has {len(array)} rows but qpos has {len(qpos)}")
    return qpos, qvel, ctrl, None if obs is None else np.ascontiguousarray(obs, dtype=np.float32)
