"""The served model's raster is keyed by what the model computes: a calibrated model goes live on
the raster its uncalibrated checkpoint (the same weights) already paid for; `wait_model` waits
for a given version and calibration over HTTP."""

from __future__ import annotations

import logging
import shutil
from pathlib import Path

import httpx
import pytest

from tests.planner.plannertest_support import TEST_RASTER_M, TrainedModels, run_server
from uavfl.common.errors import UavflError
from uavfl.common.files import atomic_write_bytes
from uavfl.common.modelfile import load_model
from uavfl.planner.model_store import ModelStore
from uavfl.planner.remote import wait_model


def test_the_calibrated_model_reuses_the_raster_of_its_checkpoint(
    trained: TrainedModels, tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    served = tmp_path / "served.safetensors"
    shutil.copy(trained.uncalibrated, served)
    store = ModelStore(served, TEST_RASTER_M, 25.0, cache_dir=tmp_path / "cache")
    with caplog.at_level(logging.INFO, logger="uavfl.planner"):
        assert store.poll()
        first = store.current()
        assert first is not None and first.meta.calibration is None
        assert "raster computed" in caplog.text
        caplog.clear()
        atomic_write_bytes(served, trained.round1.read_bytes())  # same weights, calibrated
        assert store.poll()
    now = store.current()
    assert now is not None and now.meta.calibration is not None
    assert now.meta.version == first.meta.version
    assert "raster from the cache" in caplog.text
    assert (now.planner.omap.upper == first.planner.omap.upper).all()
    caplog.clear()
    # a different model (other weights) is never served from that entry
    other = tmp_path / "other.safetensors"
    shutil.copy(trained.round2, other)
    store2 = ModelStore(other, TEST_RASTER_M, 25.0, cache_dir=tmp_path / "cache")
    with caplog.at_level(logging.INFO, logger="uavfl.planner"):
        assert store2.poll()
    assert "raster computed" in caplog.text


def test_wait_model_waits_for_the_version_and_its_calibration(
    trained: TrainedModels, tmp_path: Path
) -> None:
    served = tmp_path / "served.safetensors"
    shutil.copy(trained.uncalibrated, served)
    version = load_model(trained.round1)[1].version
    with run_server(served, tmp_path / "serve.log") as srv:
        assert httpx.get(srv.base + "/model").json()["version"] == version
        wait_model(srv.base, version, calibrated=False, timeout_s=30.0)
        with pytest.raises(UavflError, match=r"did not serve model .* \(calibrated\) within 0 s"):
            wait_model(srv.base, version, calibrated=True, timeout_s=0.3, poll_s=0.05)
        atomic_write_bytes(served, trained.round1.read_bytes())
        assert wait_model(srv.base, version, calibrated=True, timeout_s=60.0) < 60.0
        with pytest.raises(UavflError, match=r"it serves r0001-\w+ \(calibrated\)"):
            wait_model(srv.base, "r0009-000000000000", calibrated=True, timeout_s=0.3)
