"""The served model: loaded from a file or followed in a training output folder, swapped atomically.

A newer file is loaded, verified and turned into a planner off to the side; only then does one
reference assignment make it current, so a request that already holds the old one finishes on
it. A corrupt file, a model of another scenario, or an older round than the one served is refused
(the reason in /healthz `last_error`, and logged), and the old model keeps serving.
"""

from __future__ import annotations

import hashlib
import logging
import threading
import time
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from uavfl.common.errors import ConfigError
from uavfl.common.model import get_weights
from uavfl.common.modelfile import ModelFileError, ModelMeta, function_digest, load_model
from uavfl.planner.bound import bound_fn, bound_map
from uavfl.planner.confidence import BOUND_PLANNERS, DEFAULT_CONFIDENCE, ConfidencePlanners
from uavfl.planner.core import Planner, warm_up
from uavfl.planner.outage_map import OutageMap, build_map, model_outage_fn
from uavfl.planner.rastercache import cached_map, file_sha256
from uavfl.planner.rrt import MODES

log = logging.getLogger("uavfl.planner")

GLOBAL_MODEL = "global_model.safetensors"
# Compiled before the first model goes live: the request default (schemas: mode "fast").
FIRST_MODES = ("fast",)


@dataclass(frozen=True, eq=False)
class Served:
    """Everything one request needs, immutable: model, metadata, raster planners."""

    model: Any
    meta: ModelMeta
    planner: Planner  # the mean map's (confidence None)
    path: Path
    signature: tuple[int, int, int]
    loaded_at: str
    planners: ConfidencePlanners | None = None  # per confidence; None: only `planner`

    def __post_init__(self) -> None:
        if self.planners is None:
            object.__setattr__(
                self,
                "planners",
                ConfidencePlanners(self.planner, self.meta.calibration, self.meta.version),
            )

    @property
    def ref(self) -> dict[str, object]:
        return {"version": self.meta.version, "round": self.meta.round}


def resolve_target(source: str | Path) -> Path:
    """The model file to serve: the file itself, or OUT/global_model.safetensors for a folder."""
    p = Path(source)
    if p.is_dir() or (not p.exists() and p.suffix != ".safetensors"):
        return p / GLOBAL_MODEL
    return p


def _build(fn: Any, meta: ModelMeta, raster_m: float, raster_threads: int) -> Any:
    """The raster. `raster_threads` 0: on as many torch threads as the cores the other processes
    leave idle, re-decided every 0.25 s (planner/idle_cores.py): on an idle 2-core machine a
    10 m raster takes 3.1 s instead of 6.0, while beside a busy one a second thread's spinning
    at every layer's barrier cost 3x the CPU (33 CPU s to ready instead of ~10). N > 0: N
    threads throughout. The service's own thread count (torch_threads, for requests) is put
    back afterwards; requests that arrive during a build share its threads."""
    import torch

    before = torch.get_num_threads()
    try:
        if raster_threads > 0:
            torch.set_num_threads(raster_threads)
            return build_map(fn, meta.spec.width_m, meta.spec.length_m, raster_m)
        from uavfl.planner.idle_cores import WINDOW_S, IdleThreads

        pace = IdleThreads()
        omap = build_map(fn, meta.spec.width_m, meta.spec.length_m, raster_m, pace)
        if pace.used:
            log.info(
                "raster built over %d windows of %.2f s: %s",
                len(pace.used),
                WINDOW_S,
                ", ".join(
                    f"{pace.used.count(n)} on {n} torch thread{'s' * (n > 1)}"
                    for n in sorted(set(pace.used))
                ),
            )
        return omap
    finally:
        torch.set_num_threads(before)


def check_source(source: str | Path) -> str | None:
    """ConfigError when no model can ever appear at `source`; else None when a model file is
    there now, or the line to show while waiting for one."""
    target = resolve_target(source)
    if target.is_file():
        return None
    if target.exists():
        raise ConfigError(f"--model {source}: {target} exists but is not a file")
    for parent in target.parents:
        if parent.exists():
            if not parent.is_dir():
                raise ConfigError(
                    f"--model {source}: {parent} is a file, so {target} can never appear"
                )
            break
    return f"waiting for a model at {target} (the service answers 503 until one appears)"


class ModelStore:
    def __init__(
        self,
        source: str | Path,
        raster_m: float,
        step_m: float,
        scenario_sha256: str | None = None,
        metrics: Any = None,
        cache_dir: Path | None = None,
        bound_planners: int = BOUND_PLANNERS,
        default_confidence: float | None = DEFAULT_CONFIDENCE,
        raster_threads: int = 1,
    ) -> None:
        self.source = Path(source)
        self.raster_threads = raster_threads
        self.bound_planners = bound_planners
        self.default_confidence = default_confidence
        self.cache_dir = cache_dir
        self.raster_m = float(raster_m)
        self.step_m = float(step_m)
        self.scenario_sha256 = scenario_sha256
        self.metrics = metrics
        self.last_error: str | None = None
        self.warming_up = False
        self.compiling: tuple[str, ...] = ()  # kernels still compiling in the background
        self._current: Served | None = None
        self._failed_sig: tuple[int, int, int] | None = None
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._warm = threading.Event()  # set: no warm-up running
        self._warm.set()
        self._thread: threading.Thread | None = None

    @property
    def target(self) -> Path:
        return resolve_target(self.source)

    def current(self) -> Served | None:
        return self._current

    def status_message(self) -> str:
        if self._current is not None:
            msg = f"serving {self._current.meta.version} (round {self._current.meta.round})"
            if self.compiling:  # a first request of these waits for their compilation
                msg += f"; compiling in the background: {', '.join(self.compiling)}"
            return msg
        msg = f"no model loaded yet: waiting for a model at {self.target}"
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
                self._admit(meta, cur)
                fn = model_outage_fn(model)
                t_map = time.perf_counter()
                # keyed by what the model computes: a calibrated file reuses the raster its
                # uncalibrated checkpoint (same weights) already paid for
                omap, conn, hit = cached_map(
                    self.cache_dir,
                    function_digest(get_weights(model), meta.spec),
                    self.raster_m,
                    self.step_m,
                    fn,
                    lambda: _build(fn, meta, self.raster_m, self.raster_threads),
                )
                planner = Planner(omap, self.step_m, conn=conn)
                t_map = time.perf_counter() - t_map
                planners = self._planners(planner, meta, file_sha256(p))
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
            self._warm.wait(600)  # the kernels first (see start)
            self._current = Served(
                model=model,
                meta=meta,
                planner=planner,
                path=p,
                signature=sig,
                loaded_at=datetime.now(UTC).isoformat(),
                planners=planners,
            )
            self.last_error = None
            log.info(
                "serving model %s (round %d) from %s (raster %s in %.1f s)",
                meta.version,
                meta.round,
                p,
                "from the cache" if hit else "computed",
                t_map,
            )
            if self.metrics is not None:
                self.metrics.model_swaps.inc()
                self.metrics.model_round.set(meta.round)
            return True

    def _planners(self, mean: Planner, meta: ModelMeta, sha256: str) -> ConfidencePlanners:
        """The model's ConfidencePlanners, with the default confidence's planner built now (so the
        first request does not wait for it); bound rasters go through the raster cache too."""
        cal = meta.calibration

        def bound_maps(c: float) -> tuple[OutageMap, Any]:
            assert cal is not None
            key = hashlib.sha256(f"{sha256}|bound|{c!r}".encode()).hexdigest()
            omap, conn, _ = cached_map(
                self.cache_dir,
                key,
                self.raster_m,
                self.step_m,
                bound_fn(mean.omap.fn, cal, c),
                lambda: bound_map(mean.omap, cal, c),
            )
            return omap, conn

        ps = ConfidencePlanners(mean, cal, meta.version, self.bound_planners, bound_maps)
        if cal is not None and self.default_confidence is not None:
            t0 = time.perf_counter()
            ps.get(self.default_confidence)
            log.info(
                "bound planner at confidence %g ready in %.2f s",
                self.default_confidence,
                time.perf_counter() - t0,
            )
        return ps

    def _admit(self, meta: ModelMeta, cur: Served | None) -> None:
        """ModelFileError unless this model may replace `cur`: same scenario, not older."""
        if self.scenario_sha256 and meta.scenario_sha256 != self.scenario_sha256:
            raise ModelFileError(
                f"model {meta.version} was trained on scenario {meta.scenario_name} "
                f"({meta.scenario_sha256[:12]}), this service plans over "
                f"{self.scenario_sha256[:12]}: refused (start the service with that scenario)"
            )
        if cur is not None and meta.round < cur.meta.round:
            raise ModelFileError(
                f"model {meta.version} is round {meta.round}, older than the served round "
                f"{cur.meta.round}: refused"
            )

    def start(self, poll_s: float, warm: bool = True) -> None:
        """Follow the target in a daemon thread (a poll every poll_s). The kernels' warm-up runs
        alongside in its own thread: first those of the default mode (FIRST_MODES), while the
        first model's raster is built; the model goes live once they are ready, so no request
        of that mode waits for a compilation. The other modes and the hop-graph fallback are
        compiled after that in the background; a request that needs one of them first waits
        for its compilation (numba compiles a kernel once, under its lock) and is answered."""
        if self._thread is not None:
            return
        self._stop.clear()
        if warm:
            self.warming_up = True
            self._warm.clear()
            rest = tuple(m for m in MODES if m not in FIRST_MODES)
            self.compiling = (*(f"mode {m}" for m in rest), "the hop-graph fallback")
            threading.Thread(
                target=self._warm_run, args=(rest,), name="uavfl-warm-up", daemon=True
            ).start()

        def run() -> None:
            while True:
                try:
                    self.poll()
                except Exception:  # the watcher must survive anything a file can do
                    log.exception("model poll failed")
                if self._stop.wait(poll_s):
                    return

        self._thread = threading.Thread(target=run, name="uavfl-model-watch", daemon=True)
        self._thread.start()

    def _warm_run(self, rest: tuple[str, ...]) -> None:
        t0, c0 = time.perf_counter(), time.thread_time()
        try:
            warm_up(FIRST_MODES, hop_search=False)
            log.info(
                "planner kernels of mode %s ready in %.1f s (%.1f CPU s)",
                "/".join(FIRST_MODES),
                time.perf_counter() - t0,
                time.thread_time() - c0,
            )
        except Exception:  # a failed warm-up only costs the first request time
            log.exception("planner warm-up failed")
        finally:
            self.warming_up = False
            self._warm.set()
        try:
            warm_up(rest, hop_search=True)
            log.info(
                "all planner kernels ready in %.1f s (%.1f CPU s)",
                time.perf_counter() - t0,
                time.thread_time() - c0,
            )
        except Exception:
            log.exception("planner warm-up (%s) failed", ", ".join(self.compiling))
        finally:
            self.compiling = ()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=30)
            self._thread = None
