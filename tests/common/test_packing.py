"""Weights packed into one vector for Flower messages come back exactly, or fail clearly."""

from __future__ import annotations

import numpy as np
import pytest

from uavfl.common.model import ModelSpec, build_model, get_weights
from uavfl.common.packing import PackingError, pack, unpack


def test_roundtrip_of_the_paper_model_is_exact_and_keeps_order() -> None:
    w = get_weights(build_model(ModelSpec(), init_seed=1))
    flat, layout = pack(w)
    assert flat.dtype == np.float32 and flat.size == sum(v.size for v in w.values())
    back = unpack(flat, layout)
    assert list(back) == list(w)
    for k in w:
        assert back[k].shape == w[k].shape and np.array_equal(back[k], w[k])


def test_fedavg_on_flat_vectors_equals_fedavg_per_tensor() -> None:
    rng = np.random.default_rng(0)
    ws = [{"a": rng.normal(size=(3, 4)), "b": rng.normal(size=5)} for _ in range(3)]
    m = np.array([100.0, 300.0, 600.0]) / 1000.0
    per_tensor = {k: sum(f * w[k] for f, w in zip(m, ws, strict=True)) for k in ("a", "b")}
    flats = [pack(w)[0].astype(np.float64) for w in ws]
    _, layout = pack(ws[0])
    avg = unpack(sum(f * x for f, x in zip(m, flats, strict=True)), layout)
    for k in per_tensor:
        np.testing.assert_allclose(avg[k], per_tensor[k], rtol=1e-6)


@pytest.mark.parametrize(
    ("flat", "layout", "match"),
    [
        (np.zeros(5, np.float32), '[["a", [2, 3]]]', "needs 6 values, the vector has 5"),
        (np.zeros(2, np.float32), "not json", "not a list of"),
        (np.zeros(2, np.float32), '[["a", "x"]]', "not a list of"),
        (np.zeros(2, np.float32), '[["a", [1]], ["a", [1]]]', "repeats a name"),
    ],
)
def test_a_vector_that_does_not_fit_its_layout_is_refused(
    flat: np.ndarray, layout: str, match: str
) -> None:
    with pytest.raises(PackingError, match=match):
        unpack(flat, layout)
