"""The long-running UAV worker process: keeps its flight, data log and a warm trainer."""

from __future__ import annotations

import contextlib
import logging
import os
import signal
import threading
import time
from multiprocessing import AuthenticationError
from multiprocessing.connection import Listener
from pathlib import Path
from typing import Any

import numpy as np

from uavfl.client import wire
from uavfl.client.holdout import evaluate_request
from uavfl.client.uav import UAV
from uavfl.common.evalsums import SUMS_KEY
from uavfl.common.scenario import Scenario

log = logging.getLogger("uavfl.worker")
WARM_UP_TIMEOUT_S = 300.0


# The nice value of the thread that trains: a UAV's training is batch work that fills the cores,
# while Flower's message handling (SuperNode, executor, SuperLink, ServerApp) is short and
# latency-bound; on 2 cores shared by 10 UAVs, a round's last train message waited ~6 s for a
# SuperNode to get the CPU. The training's own throughput is the same (it gets every idle cycle).
TRAIN_NICE = 10


def lower_priority() -> None:
    """Give the calling thread (only: on Linux a nice value is per thread) TRAIN_NICE."""
    with contextlib.suppress(OSError, AttributeError):
        os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), TRAIN_NICE)


def handle(
    uav: UAV, header: dict[str, Any], arrays: dict[str, np.ndarray], keep_updates: bool = False
) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """Serve one request: `ping`, `train` or `evaluate` (held-out sums of a global model)."""
    op = header.get("op")
    if op in ("train", "evaluate"):
        lower_priority()
    if op == "ping":
        return {"ok": True, "uav_id": uav.uav_id, "num_examples": len(uav.log)}, {}
    if op == "train":
        from uavfl.common.runconfig import RoundConfig  # imports torch (model specs)

        rc = RoundConfig.from_mapping(header["config"])
        server_round = header["config"].get("server-round")
        res = uav.train_round(
            rc.spec,
            arrays,
            rc.train,
            rc.measurements_per_round,
            None if server_round is None else int(server_round),
            rc.holdout_every,
        )
        reply = {
            "ok": True,
            "uav_id": uav.uav_id,
            "num_examples": res.num_examples,
            "train_loss": res.train_loss,
            "new_measurements": res.new_measurements,
        }
        if keep_updates:  # audit trail: exactly what this UAV sent, with its m_u
            _save_update(uav, int(header["config"].get("server-round", 0)), res.weights, reply)
        return reply, res.weights
    if op == "evaluate":
        header_out, sums = evaluate_request(uav.trainer, uav.log.folder, header["config"], arrays)
        return {"ok": True, "uav_id": uav.uav_id, **header_out}, {SUMS_KEY: sums}
    return {"ok": False, "error": f"unknown op {op!r}"}, {}


def serve(
    scn: Scenario,
    uav_id: int,
    num_uavs: int,
    data_dir: str | Path,
    seed: int = 0,
    ready_file: Path | None = None,
    keep_updates: bool = False,
) -> None:
    """Listen on data_dir/uav.sock until SIGTERM/SIGINT; one request at a time."""
    folder = Path(data_dir)
    folder.mkdir(parents=True, exist_ok=True)
    uav = UAV(scn, uav_id, num_uavs, folder, seed=seed)
    # Up at once (the SuperNode starts now); torch is loaded and warmed in the background,
    # and the first train request waits for that.
    warm = threading.Event()
    warm_error: list[BaseException] = []

    def warm_up() -> None:
        try:
            _warm_up(uav)
        except BaseException as err:  # reported by the first train request
            warm_error.append(err)
        finally:
            warm.set()

    threading.Thread(target=warm_up, name="warm-up", daemon=True).start()
    sock = folder / wire.SOCKET_NAME
    sock.unlink(missing_ok=True)
    key = wire.make_key(folder)
    stopping = False

    def _stop(signum: int, _frame: Any) -> None:
        nonlocal stopping
        if stopping:  # a second SIGTERM (parent death + the node's own watch) must not break
            return  # the node's cleanup, which stops and reaps its SuperNode and executor
        stopping = True
        raise KeyboardInterrupt

    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGTERM, _stop)
    with Listener(str(sock), family="AF_UNIX", authkey=key) as listener:
        log.info("UAV %d/%d ready at %s (%d measurements)", uav_id, num_uavs, sock, len(uav.log))
        if ready_file is not None:
            ready_file.write_text(str(time.time()))
        try:
            while not stopping:
                try:
                    conn = listener.accept()
                except (OSError, EOFError, AuthenticationError) as err:  # e.g. a wrong key
                    log.warning("refused a connection: %s", err)
                    continue
                with conn:
                    try:
                        header, arrays = wire.recv(conn)
                        t0 = time.perf_counter()
                        if header.get("op") != "ping":
                            if not warm.wait(WARM_UP_TIMEOUT_S):
                                raise TimeoutError("torch did not load in time")
                            if warm_error:
                                raise warm_error[0]
                        reply, out = handle(uav, header, arrays, keep_updates)
                        log.info("%s handled in %.3f s", header.get("op"), time.perf_counter() - t0)
                    except Exception as err:  # report to the ClientApp, keep serving
                        log.exception("request failed")
                        reply, out = {"ok": False, "error": f"{type(err).__name__}: {err}"}, {}
                    try:
                        wire.send(conn, reply, out)
                    except OSError as err:
                        log.warning("could not reply: %s", err)
        except KeyboardInterrupt:
            pass
    sock.unlink(missing_ok=True)
    log.info("UAV %d stopped with %d measurements", uav_id, len(uav.log))


def _warm_up(uav: UAV) -> None:
    """Pay torch's first-use cost (kernels, allocator) before the first round arrives."""
    from uavfl.common.model import ModelSpec, build_model, get_weights
    from uavfl.common.runconfig import TrainConfig

    spec = ModelSpec(width_m=uav.scn.width_m, length_m=uav.scn.length_m)
    w = get_weights(build_model(spec))
    xy = np.random.default_rng(0).uniform(0, 1000, size=(64, 2))
    uav.trainer.train(
        spec,
        w,
        xy,
        np.zeros(64, dtype=np.int64),
        TrainConfig(local_steps=1),
        np.random.default_rng(0),
    )


def _save_update(uav: UAV, server_round: int, weights: dict[str, np.ndarray], reply: dict) -> None:
    from safetensors.numpy import save

    from uavfl.common.files import atomic_write_bytes

    meta = {k: str(v) for k, v in reply.items()}
    path = uav.log.folder / "updates" / f"round-{server_round:04d}.safetensors"
    atomic_write_bytes(path, save(weights, metadata=meta))
