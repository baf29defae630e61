"""`uavfl demo`: the main job end to end — train, serve, plan over HTTP, draw, shut down."""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import replace
from pathlib import Path
from typing import Any

from uavfl.common.calibration import DEFAULT_CONFIDENCE
from uavfl.common.runconfig import RunSettings
from uavfl.common.train_options import add_training_options, settings_from_args
from uavfl.planner.cli_plan import confidence_arg

# A pair that is connected at P0 = 0.4 on the default layout: from GBS 9 (1.0, 3.4 km) along
# the southern chain of cells to GBS 14 (7.0, 1.0 km), ~7 km apart.
DEFAULT_START = (1000.0, 3400.0)
DEFAULT_GOAL = (7000.0, 1000.0)
DEFAULT_P0 = 0.4
MAP_CELLS = 200  # the drawn map's cells along the area's longer side

# Few rounds, each worth more: a round's wall time is mostly Flower's waits and messages, so
# H = 20 local steps on 8,000 new measurements per UAV cost little more than H = 10 on 500.
# Flower's FedAdam (server lr 0.04) on FedAvg's m_u-weighted mean. Measured in-process (the
# ServerApp's formulas: m_u-weighted mean, then Flower's FedAdam step; same seeds as the
# federation), MAE vs the 40 x 40 truth after 20 rounds, 2026-12-21 on 2 cores:
#   this default (H = 20, 8,000, server lr 0.04, 4,000 steps in all): seed 0 0.0261,
#     seed 1 0.0284, seed 2 0.0301
#   the former one (H = 60, 8,000, server lr 0.02, 12,000 steps):    seed 0 0.0287, seed 1 0.0366
#   H = 30 at server lr 0.03: seed 0 0.0258, seed 1 0.0329 (R = 18: 0.0355); at 0.02: 0.0374
#   H = 20 at 0.03: 0.0303; at 0.05: 0.0291; H = 15 at 0.04: 0.0311; H = 40 at 0.02: 0.0311;
#   H = 30, FedAvg: 0.0333
#   a server lr decaying with the UAVs' (cosine, to a tenth): H = 30, 0.02: 0.0459; 0.03:
#   0.0352 (FedAdam's late progress comes from its full-size steps)
#   R = 15, H = 60: FedAdam 0.0433, FedAvg 0.0386 (FedAvg at UAV lr 0.006: no better; Fourier
#   scale 3: worse). Progress is per round, not per local step: a third of the steps, a
#   larger server step, the same map
#   earlier (seed 0): H = 100, 4,000 (20,000 steps): 0.0309; H = 50, 10,000: 0.0310; FedAdam,
#   R = 10, H = 120, server lr cosine 0.03 -> 0.003: 0.0721; FedAvg: H = 50, 10,000: 0.0325;
#   H = 100, 4,000, batch 250: 0.0333; R = 10, H = 100: 0.0511; bf16 autocast on the UAVs: 0.111;
#   R = 16, H = 75, 10,000: 0.0434 (server lr 0.03: 0.0272, seed 1 0.0429); R = 14, H = 86,
#   11,500: 0.0395 (0.03: 0.0440; 0.035: 0.0372)
# Those were picked on seed 0 and the 40 x 40 grid the MAE is reported on; `python -m
# bench.demo_defaults` re-checks them on tuning seeds 100-102 and a 37 x 37 grid against H 10 / 30
# and server lr 0.03 / 0.05 (the defaults had the lowest mean) and reports the MAE on held-out
# seeds 0-2 (docs/bench/demo_defaults.txt).
# More measurements per round help more than more steps: a UAV's steps draw from more distinct
# fading draws. Only the served (last) model is calibrated (calibrate-every 0): the held-out
# evaluation of every round's model grew to ~2 CPU-s a round by round 20.
DEMO_SETTINGS = RunSettings(
    num_uavs=10,
    num_server_rounds=20,
    local_steps=20,
    measurements_per_round=8000,
    strategy="fedadam",
    server_lr=0.04,
    calibrate_every=0,
)
PAPER_SETTINGS = RunSettings(
    num_uavs=10,
    num_server_rounds=200,
    local_steps=10,
    measurements_per_round=500,
    strategy="fedavg",
)


def add_parser(sub: Any, name: str, help_text: str) -> None:
    p = sub.add_parser(
        name,
        help=help_text,
        description="Launch a SuperLink and 10 UAV processes locally, train the global model, "
        "start the planning API, POST a start/goal pair over HTTP, print the answer, draw the "
        "learned coverage map with the GBSs and the path, and shut everything down.",
    )
    add_training_options(p)
    p.add_argument(
        "--paper",
        action="store_true",
        help="the paper's full configuration (U=10, R=200, H=10, batch 500, FedAvg)",
    )
    p.add_argument(
        "--engine",
        choices=("deployment", "simulation"),
        default="deployment",
        help="Flower engine for training (default: deployment)",
    )
    p.add_argument(
        "--zygote",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="deployment: fork the UAV processes from one that imported torch once, as "
        "`uavfl train` does; --no-zygote starts each UAV as a new interpreter (default: on)",
    )
    p.add_argument(
        "--start",
        nargs=2,
        type=float,
        default=DEFAULT_START,
        metavar=("X", "Y"),
        help=f"start in metres (default: {DEFAULT_START})",
    )
    p.add_argument(
        "--goal",
        nargs=2,
        type=float,
        default=DEFAULT_GOAL,
        metavar=("X", "Y"),
        help=f"goal in metres (default: {DEFAULT_GOAL})",
    )
    p.add_argument(
        "--p0",
        type=float,
        default=DEFAULT_P0,
        help=f"outage threshold P0 of the path (default: {DEFAULT_P0})",
    )
    p.add_argument(
        "--confidence",
        type=confidence_arg,
        default=DEFAULT_CONFIDENCE,
        metavar="C|off",
        help="plan on the calibrated upper bound of the outage at confidence C in (0.5, 1) "
        f"(default {DEFAULT_CONFIDENCE}); 'off': on the predicted outage alone (the paper). "
        "When the pair fails only on the bound (a short run has too few held-out measurements "
        "to be sure), the demo says so and also plans with 'off'",
    )
    p.set_defaults(func=run)


@contextlib.contextmanager
def planning_service(
    model_dir: Path,
    log_path: Path,
    timeout: float = 300.0,  # the final model's raster: 63 s at load ~20, >120 s once
    meanwhile: Callable[[], None] | None = None,
    serving: Callable[[], tuple[str, bool]] | None = None,
) -> Iterator[str]:
    """Run `uavfl serve` for a model path on a free 127.0.0.1 port; stop it by PID.

    `meanwhile` runs once the service process is started and before it must be healthy (the
    timeout counts from its end): the service compiles its kernels while it waits for a model
    at `model_dir`, so `meanwhile` can be the training that writes it. `serving`, called after
    `meanwhile`, names the (version, calibrated) to wait for: a service following a file may
    be serving an earlier one (the demo hands it the last round's checkpoint first).
    """
    from uavfl.common.processes import CAN_DIE_WITH_PARENT, stop
    from uavfl.planner.remote import wait_healthy, wait_model
    from uavfl.server.launcher import free_port

    port = free_port()
    url = f"http://127.0.0.1:{port}"
    with open(log_path, "ab") as log:
        proc = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "uavfl",
                "serve",
                "--model",
                str(model_dir),
                "--host",
                "127.0.0.1",
                "--port",
                str(port),
                # the raster's torch threads follow the idle cores (--raster-threads 0, the
                # default): one while the UAVs evaluate the last model, two once they stopped
                "--poll",  # the model file appears once: look for it often
                "0.25",
            ],
            stdout=log,
            stderr=subprocess.STDOUT,
            # a demo killed outright (SIGKILL, or SIGTERM, which skips the finally below)
            # must not leave the service running: it gets SIGTERM when the demo dies
            preexec_fn=_service_preexec if CAN_DIE_WITH_PARENT else None,
        )
        try:
            if meanwhile is not None:
                meanwhile()
            wait_healthy(url, proc, timeout, Path(log_path), poll_s=0.2)
            if serving is not None:
                wait_model(url, *serving(), timeout_s=timeout, proc=proc)
            yield url
        finally:
            stop(proc, grace_s=15, kill_wait_s=5)


# The demo's service starts with the training and is needed only after it: its start (imports,
# kernels from the cache: ~3 CPU-s in its first 3 s) runs at nice 10, so the SuperLink, the
# run's submission and the first round's messages go first. A nice value only ranks a process
# within its scheduler autogroup (one per session, with kernel.sched_autogroup_enabled = 1, as
# here), and the launcher's processes each have a session of their own: so the service gets
# its own session too, and its autogroup the same nice value (/proc/self/autogroup).
SERVICE_NICE = 10


def _service_preexec() -> None:
    from uavfl.common.processes import die_with_parent

    die_with_parent()
    os.setsid()
    os.nice(SERVICE_NICE)
    # no autogroups (the kernel option off, or not Linux): the nice value alone
    with contextlib.suppress(OSError), open("/proc/self/autogroup", "w") as fh:
        fh.write(str(SERVICE_NICE))


def serve_last_checkpoint(out: Path, served: Path, last_round: int, stop: threading.Event) -> None:
    """Give the service the last round's model the moment it is aggregated, before the UAVs have
    evaluated it on their held-out rows: the service builds that model's raster (its costliest
    step, ~7 s) while the UAVs evaluate, and the calibrated final model (the same weights, so
    the same raster: planner/rastercache.py) then goes live from the raster cache. The
    ServerApp writes that checkpoint (server/output.py) only for a round it calibrates."""
    from uavfl.common.files import atomic_write_bytes
    from uavfl.common.modelfile import ModelFileError, decode_model
    from uavfl.server.output import PENDING_MODEL

    path = out / PENDING_MODEL
    seen: tuple[int, int, int] | None = None
    while not stop.wait(0.2):
        try:
            st = path.stat()
            if (st.st_ino, st.st_size, st.st_mtime_ns) == seen:
                continue  # the same checkpoint as last time (one per calibrated round)
            seen = (st.st_ino, st.st_size, st.st_mtime_ns)
            data = path.read_bytes()
            meta = decode_model(data, str(path))[1]
        except (OSError, ModelFileError):  # not there (yet), or an earlier round's being replaced
            seen = None
            continue
        if meta.round == last_round:
            atomic_write_bytes(served, data)
            return


def run(args: argparse.Namespace) -> int:
    """`uavfl demo`: train, serve, plan, draw, stop. One function on purpose (~135 lines): the
    planning service it starts dies with it in its finally, and the demo's timeline (what
    runs beside what) reads top to bottom here."""
    import httpx
    import numpy as np

    from uavfl.common.errors import ConfigError, PlanFailure, UavflError
    from uavfl.common.files import atomic_write_bytes
    from uavfl.common.modelfile import ModelMeta, decode_model
    from uavfl.common.scenario import load_scenario
    from uavfl.planner.remote import plan_table, request_map, request_plan
    from uavfl.server.launcher import TrainResult
    from uavfl.server.local_run import train_local
    from uavfl.server.progress import RoundProgress

    base = PAPER_SETTINGS if args.paper else DEMO_SETTINGS
    rs = settings_from_args(args, base=base)
    if args.out_dir is None:
        rs = replace(rs, out_dir=f"runs/demo-{time.strftime('%Y%m%d-%H%M%S')}")
    if not 0.0 < args.p0 < 1.0:
        raise ConfigError(f"--p0 must be in (0, 1), got {args.p0}")
    scn = load_scenario(rs.scenario or None)
    out = Path(rs.out_dir)
    with RoundProgress(rs.num_server_rounds, f"training ({args.engine})") as progress:
        progress.event(
            f"demo: {rs.num_uavs} UAVs, {rs.num_server_rounds} rounds, "
            f"H = {rs.local_steps}, output {out}"
        )
        # The service waits for a file that appears only once training is over (one model,
        # one raster), and meanwhile compiles its kernels alongside the training.
        served = out / "demo_model.safetensors"
        (out / "logs").mkdir(parents=True, exist_ok=True)
        trained: list[TrainResult] = []

        final: list[ModelMeta] = []

        def train() -> None:
            stop = threading.Event()
            early = threading.Thread(
                target=serve_last_checkpoint,
                args=(out, served, rs.num_server_rounds, stop),
                name="demo-checkpoint",
                daemon=True,
            )
            early.start()
            try:
                res = train_local(
                    rs,
                    engine=args.engine,
                    on_round=progress.round,
                    on_event=progress.event,
                    zygote=args.zygote,
                )
            finally:
                stop.set()
                early.join()
            last = res.rows[-1]
            progress.event(
                f"trained: MAE vs ground truth {last['mae']:.4f} after "
                f"{len(res.rows)} rounds ({res.elapsed_s:.0f} s)"
            )
            data = (out / "global_model.safetensors").read_bytes()
            final.append(decode_model(data, str(out / "global_model.safetensors"))[1])
            atomic_write_bytes(served, data)
            trained.append(res)

        body = {
            "start": list(args.start),
            "goal": list(args.goal),
            "p0": args.p0,
            "confidence": args.confidence,
        }
        plan: dict[str, Any] | None = None
        refusal: PlanFailure | None = None
        unsure: PlanFailure | None = None  # refused on the bound only, planned without it
        try:
            with planning_service(
                served,
                out / "logs" / "planner.log",
                meanwhile=train,
                serving=lambda: (final[0].version, final[0].calibration is not None),
            ) as url:
                progress.event(f"planning API up at {url} (docs: {url}/docs)")
                try:
                    plan = request_plan(url, body)
                except PlanFailure as err:
                    refusal = err
                    if err.reason.endswith("_at_confidence") or err.reason == "uncalibrated":
                        try:
                            plan = request_plan(url, {**body, "confidence": None})
                            unsure, refusal = err, None
                        except PlanFailure as again:
                            refusal = again
                # The map drawn is the service's own (GET /map, MAP_CELLS cells a side), so
                # this process never loads torch: ~2 s of one core at its end, or its start.
                grid = request_map(url, max(scn.width_m, scn.length_m) / MAP_CELLS)
        except (RuntimeError, httpx.HTTPError) as err:
            if not trained:  # the training failed (its own error), not the service
                raise
            raise UavflError(f"the planning service failed: {err}") from None
        progress.event("planning API stopped")
    from uavfl.study.figures import save_map_with_path

    console = progress.console
    meta = final[0]
    coverage = 1 - np.asarray(grid["outage"], dtype=float)
    png = out / "demo_map.png"
    if plan is not None:
        title = f"POST /plan  start {tuple(args.start)}  goal {tuple(args.goal)}  P0 = {args.p0}"
        console.print(plan_table(plan, title))
        save_map_with_path(
            png,
            scn,
            coverage,
            np.array(plan["waypoints"]),
            args.p0,
            f"learned coverage (round {meta.round}) and path at P0 = {args.p0}",
        )
        console.print(f"map with the path: {png}")
        if unsure is not None:
            console.print(
                f"[yellow]note:[/] at confidence {args.confidence:g} the service refused "
                f"({unsure.reason}): the model is not yet sure enough there (too few held-out "
                "measurements for this many rounds); the path above is planned on the predicted "
                "outage alone (--confidence off, the paper's planner) and carries no "
                "confidence. Train longer (--rounds) for a path at the bound."
            )
        return 0
    save_map_with_path(png, scn, coverage, None, args.p0, f"learned coverage (round {meta.round})")
    console.print(f"map: {png}")
    assert refusal is not None
    hint = f": try --p0 {refusal.min_feasible_p0}" if refusal.min_feasible_p0 else ""
    if not hint:  # nothing below 1 on the bound (a short run knows little): the mean's least P0
        try:
            mean = json.loads(getattr(refusal, "detail", "{}"))["detail"]["min_feasible_p0_mean"]
        except (ValueError, KeyError, TypeError):
            mean = None
        hint = f": try --p0 {mean} --confidence off" if mean else ""
    raise PlanFailure(refusal.reason, f"no path: {refusal}{hint}", refusal.min_feasible_p0)
