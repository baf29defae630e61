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


def _calibration(model_round: int = 3):  # type: ignore[no-untyped-def]
    from uavfl.common.calibration import AnchorGrid, calibration_from_sums, residual_sums

    rng = np.random.default_rng(1)
    grid = AnchorGrid(10_000.0, 10_000.0, 500.0)
    xy = rng.uniform(0, 10_000, (5000, 2))
    pred = np.full(5000, 0.3)
    y = (rng.random(5000) < 0.33).astype(float)
    return calibration_from_sums(
        residual_sums(xy, y, pred, grid, 1000.0), grid, 1000.0, 5000, model_round
    )


def test_calibration_travels_in_the_file_and_is_verified(tmp_path: Path) -> None:
    from dataclasses import replace

    weights = get_weights(build_model(_meta().spec, init_seed=4))
    cal = _calibration()
    path = tmp_path / "m.safetensors"
    meta = save_model(path, weights, replace(_meta(), calibration=cal))
    _, got = load_model(path)
    assert got.calibration is not None and got.version == meta.version
    np.testing.assert_array_equal(got.calibration.anchor_margin(0.95), cal.anchor_margin(0.95))
    assert got.to_dict()["calibration"]["count"] == 5000
    # the same weights without a calibration: same version (the version names the weights)
    assert save_model(tmp_path / "n.safetensors", weights, _meta()).version == meta.version
    _, plain = load_model(tmp_path / "n.safetensors")
    assert plain.calibration is None and plain.to_dict()["calibration"] is None
    # a changed calibration tensor is caught by its digest, a bad header by its parser
    data = bytearray(path.read_bytes())
    from safetensors.numpy import load as st_load

    tensors = st_load(bytes(data))
    assert any(k.startswith("calibration.") for k in tensors)
    bad = {**tensors, "calibration.residual": tensors["calibration.residual"] + 1.0}
    import json

    from uavfl.common.modelfile import _read_header

    header = _read_header(bytes(data))
    (tmp_path / "bad.safetensors").write_bytes(st_save(bad, metadata=header))
    with pytest.raises(ModelFileError, match="calibration does not match"):
        load_model(tmp_path / "bad.safetensors")
    raw = json.loads(header["meta"])
    raw["calibration"]["cell_m"] = "wide"
    (tmp_path / "hdr.safetensors").write_bytes(
        st_save(tensors, metadata={**header, "meta": json.dumps(raw)})
    )
    with pytest.raises(ModelFileError, match="bad calibration block"):
        load_model(tmp_path / "hdr.safetensors")


def test_version_1_files_still_load(tmp_path: Path) -> None:
    import json

    from uavfl.common.modelfile import _read_header

    weights = get_weights(build_model(_meta().spec, init_seed=4))
    path = tmp_path / "m.safetensors"
    save_model(path, weights, _meta())
    header = _read_header(path.read_bytes())
    raw = json.loads(header["meta"])
    del raw["calibration"]
    old = {**header, "format_version": "1", "meta": json.dumps(raw)}
    tensors = {k: np.ascontiguousarray(v, dtype=np.float32) for k, v in weights.items()}
    (tmp_path / "v1.safetensors").write_bytes(st_save(tensors, metadata=old))
    _, got = load_model(tmp_path / "v1.safetensors")
    assert got.calibration is None and got.round == 3


def test_a_zoned_conformal_bound_is_format_4_and_older_bounds_keep_theirs(tmp_path: Path) -> None:
    """A conformal bound with the edge zone's rows is written as format 4 (a reader of 3 would
    take them for prediction bins, so an older uavfl refuses it); one without zones stays 3."""
    import json
    from dataclasses import replace

    from safetensors import safe_open

    from uavfl.common.conformal import (
        ConformalCalibration,
        conformal_from_parts,
        residual_histogram,
    )
    from uavfl.common.conformal_support import zone_of

    rng = np.random.default_rng(3)
    xy = rng.uniform(0, 10_000, (4000, 2))
    pred = rng.uniform(0, 1, 4000)
    part = residual_histogram(pred, pred + 0.01, zone=zone_of(xy, 10_000.0, 10_000.0))
    zoned = conformal_from_parts([part], 4000, 3, 10_000.0, 10_000.0)
    rows = zoned.counts.reshape(zoned.zones, -1, zoned.steps).sum(axis=0)
    flat = ConformalCalibration(rows, 4000, 3, width_m=10_000.0, length_m=10_000.0)
    weights = get_weights(build_model(_meta().spec))
    for cal, version in ((zoned, "4"), (flat, "3")):
        path = tmp_path / f"m{version}.safetensors"
        save_model(path, weights, replace(_meta(), calibration=cal))
        with safe_open(str(path), "np") as f:
            assert f.metadata()["format_version"] == version
        _, got = load_model(path)
        assert isinstance(got.calibration, ConformalCalibration)
        assert got.calibration.zones == cal.zones
        np.testing.assert_array_equal(
            got.calibration.bound(xy, pred, 0.9), cal.bound(xy, pred, 0.9)
        )
    assert json.loads(json.dumps(zoned.header()))["zones"] == 4
