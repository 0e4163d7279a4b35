"""`model.inputs.all_finite` against numpy's element-wise check, on both sides of its size switch."""

import numpy as np
import pytest
import torch

from model.inputs import _ELEMENTWISE_CHECK_MAX, all_finite, as_batch


@pytest.mark.parametrize("rows", [1, 3, _ELEMENTWISE_CHECK_MAX // 64 + 7])  # the last is past the switch
@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf, None])
def test_all_finite_agrees_with_numpy(rows: int, bad: float | None) -> None:
    rng = np.random.default_rng(rows)
    values = rng.normal(scale=1e30, size=(rows, 64)).astype(np.float32)  # large but finite
    positions = [(0, 0), (rows - 1, 63), (rows // 2, 17)]
    for position in positions if bad is not None else [None]:
        array = values.copy()
        if position is not None:
            array[position] = bad
        assert all_finite(torch.from_numpy(array)) == bool(np.isfinite(array).all())


def test_as_batch_names_the_argument_on_a_large_non_finite_input() -> None:
    array = np.zeros((_ELEMENTWISE_CHECK_MAX // 8 + 1, 8), np.float32)
    array[-1, -1] = np.nan
    with pytest.raises(ValueError, match="embeddings: contains NaN"):
        as_batch(array, "embeddings", 8, torch.device("cpu"))
