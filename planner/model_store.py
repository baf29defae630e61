"""The served model: loaded from a file or followed in a training output folder, swapped atomically.

A newer file is loaded, verified and turned into a planner off to the side; only then does one
reference assignment make it current, so a request that already holds the old one finishes on
it. A corrupt or foreign file is refused and logged, and the old model keeps serving.
"""

from __future__ import annotations

import logging
import threading
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from uavfl.common.modelfile import ModelFileError, ModelMeta, load_model
from uavfl.planner.core import Planner, warm_up
from uavfl.planner.outage_map import build_map, model_outage_fn

log = logging.getLogger("uavfl.planner")

GLOBAL_MODEL = "global_model.safetensors"


@dataclass(frozen=True, eq=False)
class Served:
    """Everything one request needs, immutable: model, metadata, raster planner."""

    model: Any
    meta: ModelMeta
    planner: Planner
    path: Path
    signature: tuple[int, int, int]
    loaded_at: str

    @property
    def ref(self) -> dict[str, object]:
        return {"version": self.meta.version, "round": self.meta.round}


def resolve_target(source: str | Path) -> Path:
    """The model file to serve: the file itself, or OUT/global_model.safetensors for a folder."""
    p = Path(source)
    if p.is_dir() or (not p.exists() and p.suffix != ".safetensors"):
        return p / GLOBAL_MODEL
    return p


class ModelStore:
    def __init__(
        self,
        source: str | Path,
        raster_m: float,
        step_m: float,
        scenario_sha256: str | None = None,
        metrics: Any = None,
    ) -> None:
        self.source = Path(source)
        self.raster_m = float(raster_m)
        self.step_m = float(step_m)
        self.scenario_sha256 = scenario_sha256
        self.metrics = metrics
        self.last_error: str | None = None
        self.warming_up = False
        self._current: Served | None = None
        self._failed_sig: tuple[int, int, int] | None = None
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    @property
    def target(self) -> Path:
        return resolve_target(self.source)

    def current(self) -> Served | None:
        return self._current

    def status_message(self) -> str:
        if self._current is not None:
            return f"serving {self._current.meta.version} (round {self._current.meta.round})"
        msg = f"no model loaded yet: waiting for {self.target}"
        if self.warming_up:
            msg = f"no model loaded yet: compiling the planner, then loading {self.target}"
        return msg + (f" (last file refused: {self.last_error})" if self.last_error else "")

    def poll(self) -> bool:
        """Load the target file if it changed since the last look; True when a new model is live."""
        with self._lock:
            p = self.target
            try:
                st = p.stat()
            except OSError:
                return False
            sig = (st.st_ino, st.st_size, st.st_mtime_ns)
            cur = self._current
            if (cur is not None and cur.signature == sig) or self._failed_sig == sig:
                return False
            try:
                model, meta = load_model(p)
                omap = build_map(
                    model_outage_fn(model), meta.spec.width_m, meta.spec.length_m, self.raster_m
                )
                planner = Planner(omap, self.step_m)
            except (ModelFileError, ValueError, OSError) as err:
                self._failed_sig = sig
                self.last_error = str(err)
                log.error(
                    "refusing model file %s: %s (keeping %s)",
                    p,
                    err,
                    cur.meta.version if cur else "no model",
                )
                if self.metrics is not None:
                    self.metrics.model_load_failures.inc()
                return False
            if self.scenario_sha256 and meta.scenario_sha256 != self.scenario_sha256:
                log.warning(
                    "model %s was trained on scenario %s (%s), the service runs %s",
                    meta.version,
                    meta.scenario_name,
                    meta.scenario_sha256[:12],
                    self.scenario_sha256[:12],
                )
            self._current = Served(
                model=model,
                meta=meta,
                planner=planner,
                path=p,
                signature=sig,
                loaded_at=datetime.now(UTC).isoformat(),
            )
            self.last_error = None
            log.info("serving model %s (round %d) from %s", meta.version, meta.round, p)
            if self.metrics is not None:
                self.metrics.model_swaps.inc()
                self.metrics.model_round.set(meta.round)
            return True

    def start(self, poll_s: float, warm: bool = True) -> None:
        """Follow the target in a daemon thread (warm-up first, then a poll every poll_s)."""
        if self._thread is not None:
            return
        self._stop.clear()

        def run() -> None:
            if warm:
                self.warming_up = True
                try:
                    warm_up()
                except Exception:  # a failed warm-up only costs the first request time
                    log.exception("planner warm-up failed")
                finally:
                    self.warming_up = False
            while True:
                try:
                    self.poll()
                except Exception:  # the watcher must survive anything a file can do
                    log.exception("model poll failed")
                if self._stop.wait(poll_s):
                    return

        self._thread = threading.Thread(target=run, name="uavfl-model-watch", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=30)
            self._thread = None
