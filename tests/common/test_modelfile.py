"""Model file: round trip, metadata, atomic writes, refusal of corrupt or foreign files."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from safetensors.numpy import save as st_save

from uavfl.common.model import ModelSpec, build_model, get_weights, predict_outage
from uavfl.common.modelfile import ModelFileError, ModelMeta, load_model, save_model


def _meta(r: int = 3) -> ModelMeta:
    return ModelMeta(
        round=r,
        scenario_name="paper-18",
        scenario_sha256="ab" * 32,
        spec=ModelSpec(encoding="fourier", fourier_features=16),
        metrics={"mae": 0.1},
    )


def test_round_trip(tmp_path: Path) -> None:
    spec = _meta().spec
    model = build_model(spec, init_seed=4)
    path = tmp_path / "m.safetensors"
    meta = save_model(path, get_weights(model), _meta())
    loaded, got = load_model(path)
    assert got == meta and got.version.startswith("r0003-")
    assert got.to_dict()["metrics"] == {"mae": 0.1}
    pts = np.random.default_rng(0).uniform(0, 10_000, (50, 2))
    assert np.allclose(predict_outage(model, pts), predict_outage(loaded, pts))
    assert np.all((predict_outage(loaded, pts) >= 0) & (predict_outage(loaded, pts) <= 1))


@pytest.mark.parametrize("encoding", ["none", "fourier"])
def test_paper_architecture(encoding: str) -> None:
    model = build_model(ModelSpec(encoding=encoding))
    shapes = [tuple(v.shape) for v in get_weights(model).values()]
    first_in = 2 if encoding == "none" else 128
    assert shapes == [
        (256, first_in),
        (256,),
        (256, 256),
        (256,),
        (256, 256),
        (256,),
        (2, 256),
        (2,),
    ]


def test_corrupt_files_are_refused(tmp_path: Path) -> None:
    path = tmp_path / "m.safetensors"
    save_model(path, get_weights(build_model(_meta().spec)), _meta())
    good = path.read_bytes()
    cases = {
        "flipped": good[:-100] + bytes([good[-100] ^ 0xFF]) + good[-99:],
        "truncated": good[: len(good) // 2],
        "junk": b"\x00garbage" * 10,
        "empty": b"",
    }
    for name, data in cases.items():
        bad = tmp_path / f"{name}.safetensors"
        bad.write_bytes(data)
        with pytest.raises(ModelFileError) as err:
            load_model(bad)
        assert str(bad) in str(err.value), name


def test_foreign_safetensors_refused(tmp_path: Path) -> None:
    foreign = tmp_path / "foreign.safetensors"
    foreign.write_bytes(st_save({"w": np.ones(3, dtype=np.float32)}, metadata={"format": "pt"}))
    with pytest.raises(ModelFileError, match="foreign"):
        load_model(foreign)
    with pytest.raises(ModelFileError, match="no such model file"):
        load_model(tmp_path / "missing.safetensors")


def test_non_finite_weights_never_replace_a_good_file(tmp_path: Path) -> None:
    path = tmp_path / "m.safetensors"
    w = get_weights(build_model(_meta().spec))
    save_model(path, w, _meta(1))
    before = path.read_bytes()
    w_bad = {k: v.copy() for k, v in w.items()}
    next(iter(w_bad.values()))[0] = np.nan
    with pytest.raises(ModelFileError, match="non-finite"):
        save_model(path, w_bad, _meta(2))
    assert path.read_bytes() == before
    assert [p.name for p in tmp_path.iterdir()] == ["m.safetensors"]  # no temp file left
