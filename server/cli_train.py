"""`uavfl train`: train the global outage model with a real local federation."""

from __future__ import annotations

import argparse
import time
from dataclasses import replace
from typing import Any

from uavfl.common.flower import EXECUTORS
from uavfl.common.runconfig import RunSettings
from uavfl.common.train_options import add_training_options, settings_from_args
from uavfl.server.launcher import ENGINES


def add_parser(sub: Any, name: str, help_text: str) -> None:
    p = sub.add_parser(
        name,
        help=help_text,
        description="Start a real Flower SuperLink and one process per UAV on 127.0.0.1, run "
        "federated training (Algorithm 1, FedAvg weighted by m_u/M), write the global model "
        "every round, then stop everything.",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    add_training_options(p)
    p.add_argument(
        "--engine",
        choices=ENGINES,
        default="deployment",
        help="deployment: real SuperNode processes; simulation: Flower's simulation "
        "runtime, same ServerApp/ClientApp (default: deployment)",
    )
    p.add_argument(
        "--executor",
        choices=EXECUTORS,
        default=EXECUTORS[0],
        help="deployment only: who runs each UAV's ClientApp. warm: one long-lived executor "
        "process per UAV next to its SuperNode (--isolation process), ~3x faster rounds; "
        "flower: Flower's SuperExec, a new flwr-clientapp process per message (default: warm)",
    )
    p.add_argument(
        "--zygote",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="deployment only (Linux): fork every UAV process from one process that imported "
        "torch once (~250 MiB per UAV instead of ~470; 50 UAVs fit in 24 GiB) and start the "
        "10 UAVs in ~1 s instead of ~8; --no-zygote starts each UAV as a new interpreter "
        "(default: on)",
    )
    p.add_argument(
        "--superlink-port",
        type=int,
        default=0,
        help="SuperLink port on 127.0.0.1 (default 0: a free one)",
    )
    p.add_argument(
        "--resume",
        metavar="OUT",
        default=None,
        help="continue the run in folder OUT after its last completed round, with the run "
        "config it was started with (its model, learning-rate schedule, and every UAV's "
        "flight and data log); run-config flags are not allowed with it, except where it "
        "runs: --engine, --executor, --zygote, --superlink-port, --ray-address",
    )
    p.add_argument(
        "--keep-updates",
        action="store_true",
        help="each UAV saves the weights it sends every round (audit)",
    )
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from uavfl.common.scenario import load_scenario
    from uavfl.server.local_run import train_local
    from uavfl.server.progress import RoundProgress

    rs = _resume_settings(args) if args.resume is not None else settings_from_args(args)
    if args.resume is None and args.out_dir is None and rs.out_dir == RunSettings().out_dir:
        rs = replace(rs, out_dir=f"runs/train-{time.strftime('%Y%m%d-%H%M%S')}")
    scn = load_scenario(rs.scenario or None)  # a bad scenario fails here, before any process
    if rs.measurement == "rsrp":  # and one the RSRP mode cannot compute outage on
        from uavfl.common.rsrp import check_world

        check_world(scn)
    with RoundProgress(rs.num_server_rounds, f"training ({args.engine})") as progress:
        res = train_local(
            rs,
            engine=args.engine,
            on_round=progress.round,
            on_event=progress.event,
            keep_updates=args.keep_updates,
            superlink_port=args.superlink_port,
            executor=args.executor,
            zygote=args.zygote,
            resume=args.resume is not None,
        )
    last = res.rows[-1]
    progress.console.print(
        f"[bold green]done[/] {len(res.rows)} rounds in {res.elapsed_s:.1f} s; "
        f"MAE {last['mae']:.4f}, max error {last['max_err']:.3f}, MAE within 500 m of a GBS "
        f"{last.get('mae_near_gbs', float('nan')):.4f}; "
        f"model: {res.out_dir / 'global_model.safetensors'}"
    )
    from uavfl.server.reliability import plot_reliability

    diagram = plot_reliability(res.out_dir)  # held-out reliability of the last round's model
    if diagram is not None:
        brier, ece = (last.get(k) for k in ("holdout_brier", "holdout_ece"))
        stats = f"Brier {brier:.4f}, ECE {ece:.4f}" if brier is not None else "no rows yet"
        progress.console.print(
            f"held-out check ({last.get('holdout_count', 0)} measurements, not trained on): "
            f"{stats}; reliability diagram: {diagram}"
        )
    if res.lost_uavs:
        progress.console.print(f"[yellow]lost UAVs during the run: {res.lost_uavs}[/]")
    return 0


def _resume_settings(args: argparse.Namespace) -> RunSettings:
    """The settings saved in the folder to resume; a run-config flag next to --resume is refused."""
    from pathlib import Path

    from uavfl.common.errors import ConfigError
    from uavfl.common.train_options import TRAIN_OPTIONS
    from uavfl.server.output import read_run_config

    # Where the run computes is given again, like --engine; what it computes comes from OUT.
    given = [
        o.flag
        for o in TRAIN_OPTIONS
        if o.key != "ray-address" and getattr(args, o.field, None) is not None
    ]
    if getattr(args, "config", None) or given:
        raise ConfigError(
            f"--resume continues a run with its own settings; drop {', '.join(given) or '--config'}"
        )
    out = Path(args.resume)
    if not (out / "run.json").is_file():
        raise ConfigError(f"--resume {out}: no training run there (no run.json)")
    saved = read_run_config(out)
    saved["out-dir"] = str(out)
    saved["ray-address"] = getattr(args, "ray_address", None) or ""
    return RunSettings.from_mapping(saved)
