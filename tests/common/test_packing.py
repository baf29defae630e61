"""Weights packed into one vector for Flower messages come back exactly, or fail clearly."""

from __future__ import annotations

import numpy as np
import pytest
from flwr.app import Array, ArrayRecord, Message, MessageType, MetricRecord, RecordDict

from uavfl.common.model import ModelSpec, build_model, get_weights
from uavfl.common.packing import FLAT_KEY, PackingError, pack, unpack


def test_roundtrip_of_the_paper_model_is_exact_and_keeps_order() -> None:
    w = get_weights(build_model(ModelSpec(), init_seed=1))
    flat, layout = pack(w)
    assert flat.dtype == np.float32 and flat.size == sum(v.size for v in w.values())
    back = unpack(flat, layout)
    assert list(back) == list(w)
    for k in w:
        assert back[k].shape == w[k].shape and np.array_equal(back[k], w[k])


def _replies(updates: list[tuple[int, ArrayRecord]]) -> list[Message]:
    """TRAIN replies as the ClientApp sends them: the weights and m_u as num-examples."""
    return [
        Message(
            RecordDict(
                {
                    "arrays": arrays,
                    "metrics": MetricRecord({"num-examples": m_u, "train-loss": 0.5}),
                }
            ),
            dst_node_id=1,
            message_type=MessageType.TRAIN,
        )
        for m_u, arrays in updates
    ]


def test_the_serverapps_fedavg_on_packed_vectors_is_the_weighted_mean_per_tensor(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """The ServerApp's own strategy (server/app.py make_strategy) aggregates the packed vectors
    the UAVs reply with; unpacked, that is sum_u m_u / M w_u per tensor, and the same as that
    strategy gives on the tensors sent one Array each."""
    from flwr.supercore.task_identity import TaskIdentity

    from uavfl.common.runconfig import RunSettings
    from uavfl.server.app import make_strategy

    # a Message needs the process's task identity, which Flower sets in the ServerApp process
    monkeypatch.setattr(TaskIdentity, "_run_id", 1)
    monkeypatch.setattr(TaskIdentity, "_node_id", 0)
    monkeypatch.setattr(TaskIdentity, "_task_id", 1)
    rng = np.random.default_rng(0)
    ws = [
        {
            "a": rng.normal(size=(3, 4)).astype(np.float32),
            "b": rng.normal(size=5).astype(np.float32),
        }
        for _ in range(3)
    ]
    m_u = [100, 300, 600]
    packed = []
    for w in ws:
        flat, layout = pack(w)
        packed.append(ArrayRecord({FLAT_KEY: Array(flat)}))
    strategy = make_strategy(RunSettings(strategy="fedavg"))
    arrays, _ = strategy.aggregate_train(1, _replies(list(zip(m_u, packed, strict=True))))
    assert arrays is not None
    avg = unpack(arrays[FLAT_KEY].numpy(), layout)
    assert list(avg) == ["a", "b"]
    split = [ArrayRecord({k: Array(v) for k, v in w.items()}) for w in ws]
    per_array, _ = strategy.aggregate_train(1, _replies(list(zip(m_u, split, strict=True))))
    assert per_array is not None
    for k in ("a", "b"):
        want = sum(n / sum(m_u) * w[k].astype(np.float64) for n, w in zip(m_u, ws, strict=True))
        plain = sum(w[k].astype(np.float64) for w in ws) / len(ws)
        np.testing.assert_allclose(avg[k], want, rtol=1e-6, atol=1e-7)
        assert np.abs(avg[k] - plain).max() > 1e-2  # so the weighting is what is checked
        np.testing.assert_array_equal(avg[k], per_array[k].numpy())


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
