"""`uavfl train`'s local run, start to end: a LocalFederation (server/launcher.py) started,
the run submitted and followed round by round, everything stopped; LaunchError on failure."""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path
from typing import Any

import tomli_w

from uavfl.common.errors import FederationError, LaunchError
from uavfl.common.flower import EXECUTORS, executor_for
from uavfl.common.processes import CAN_DIE_WITH_PARENT
from uavfl.common.runconfig import RunSettings
from uavfl.server.flwrctl import FlwrHome, write_app_dir
from uavfl.server.launcher import ENGINES, LocalFederation, TrainResult
from uavfl.server.output import read_metrics
from uavfl.server.ray_cluster import ray_address_env
from uavfl.server.watch import follow_run


def train_local(
    settings: RunSettings,
    engine: str = "deployment",
    on_round: Callable[[dict[str, Any]], None] | None = None,
    on_event: Callable[[str], None] | None = None,
    keep_updates: bool = False,
    superlink_port: int = 0,
    timeout_s: float | None = None,
    on_started: Callable[[LocalFederation], None] | None = None,
    executor: str = "warm",
    resume: bool = False,
    zygote: bool = True,
) -> TrainResult:
    """Run a whole training locally with real Flower processes; raises LaunchError on failure.

    `executor` (deployment only): "warm" runs each UAV's ClientApp in a long-lived executor
    (client/executor.py), "flower" in Flower's SuperExec (a new process per message). Under a
    Flower release uavfl was not tested on (common/flower_compat.py), the run takes Flower's
    public path: Flower's own SuperLink and "flower", after one warning line.
    `resume`: continue the run in `settings.out_dir` after its last completed round (the
    ServerApp reloads that round's model; each UAV reopens its flight and data log there).
    `zygote` (deployment, Linux; the default): fork the UAV processes from one that imported
    torch once (client/zygote.py) instead of starting a new interpreter for each.

    One function on purpose (~125 lines): it is the run's try/finally, and everything it starts
    (SuperLink, zygote, nodes, the submitted run) is stopped in that finally, whatever failed."""
    if engine not in ENGINES:
        raise LaunchError(f"engine must be one of {ENGINES}, got {engine!r}")
    if executor not in EXECUTORS:
        raise LaunchError(f"executor must be one of {EXECUTORS}, got {executor!r}")
    if engine == "deployment":
        executor = executor_for(executor)  # the warm one needs a tested Flower
    if settings.ray_address and engine != "simulation":
        raise LaunchError(
            f"--ray-address {settings.ray_address}: a Ray cluster runs the simulation engine "
            "only; add --engine simulation (the deployment engine spans hosts with uavfl node)"
        )
    out_dir = Path(settings.out_dir).resolve()
    settings = replace(settings, out_dir=str(out_dir))
    done = len(read_metrics(out_dir))
    if resume:
        if done >= settings.num_server_rounds:
            raise LaunchError(f"{out_dir}: all {done} rounds are done; nothing to resume")
    elif (out_dir / "metrics.jsonl").exists():
        raise LaunchError(
            f"{out_dir} already holds a training run; choose a new --out folder "
            f"(or continue it: uavfl train --resume {out_dir})"
        )
    # Checked before any process starts; the simulation runtime's Ray joins this cluster.
    ray_env = ray_address_env(settings.ray_address) if engine == "simulation" else {}
    out_dir.mkdir(parents=True, exist_ok=True)
    emit = on_event or (lambda _m: None)
    fed = LocalFederation(out_dir, emit)
    t0 = time.monotonic()
    try:
        zygote = zygote and engine == "deployment" and CAN_DIE_WITH_PARENT
        if zygote:
            fed.start_zygote(wait=False)  # it imports torch while the SuperLink starts
        fed.start_superlink(superlink_port, simulation=engine == "simulation", env=ray_env)
        if settings.ray_address:
            emit(f"simulation engine on the Ray cluster at {ray_env['RAY_ADDRESS']}")
        home = FlwrHome(
            fed.flwr_root / "cli",
            fed.address,
            num_supernodes=settings.num_uavs if engine == "simulation" else None,
        )
        home.write()
        app_dir = write_app_dir(out_dir / ".app", settings)
        rc_path = out_dir / ".app" / "run-config.toml"
        rc_path.write_text(tomli_w.dumps(settings.to_run_config()))
        run_id = home.submit(app_dir, rc_path)
        emit(
            f"run {run_id} submitted ({engine} engine, {settings.num_uavs} UAVs, "
            f"{settings.num_server_rounds} rounds)"
        )
        if engine == "deployment":
            # Submitted first, the run's ServerApp waits for the UAVs while they start.
            fed.start_uavs(settings, keep_updates, executor=executor, zygote=zygote)
        if on_started:
            on_started(fed)
        limit = timeout_s or settings.run_limit_s()
        lost: list[int] = []

        def note_lost() -> None:
            for p in fed.uav_procs():
                if not p.alive() and p.uav_id is not None and p.uav_id not in lost:
                    lost.append(p.uav_id)
                    emit(
                        f"UAV {p.uav_id} was lost (process exited with code "
                        f"{p.popen.returncode}); training goes on while >= "
                        f"{settings.min_uavs} UAV(s) answer"
                    )

        def check() -> None:
            fed.remember_tree()
            note_lost()
            assert fed.superlink is not None
            if not fed.superlink.alive():
                raise LaunchError(
                    f"the SuperLink died (exit {fed.superlink.popen.returncode}) after "
                    f"{len(read_metrics(out_dir))} round(s); continue with: uavfl train "
                    f"--resume {out_dir} (log: {fed.superlink.log_path})",
                    detail=fed.superlink.tail(),
                )

        try:
            rows = follow_run(
                home,
                run_id,
                settings.num_server_rounds,
                out_dir,
                t0 + limit,
                on_round,
                check,
                until_last_row=True,
            )
        except FederationError as err:
            if isinstance(err, LaunchError):
                raise
            raise LaunchError(
                f"{err} (logs: {fed.logs}; continue with: uavfl train --resume {out_dir})",
                detail=err.detail,
            ) from None
        note_lost()  # the last rows may have come in before a check saw a UAV go
        return TrainResult(out_dir, rows, run_id, lost, time.monotonic() - t0)
    finally:
        fed.close()
        emit("all federation processes stopped")
