"""`uavfl train`: train the global outage model with a real local federation."""

from __future__ import annotations

import argparse
import time
from dataclasses import replace
from typing import Any

from uavfl.common.flower import EXECUTORS
from uavfl.common.runconfig import RunSettings, add_training_options, settings_from_args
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
        "--superlink-port",
        type=int,
        default=0,
        help="SuperLink port on 127.0.0.1 (default 0: a free one)",
    )
    p.add_argument(
        "--keep-updates",
        action="store_true",
        help="each UAV saves the weights it sends every round (audit)",
    )
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from uavfl.common.scenario import load_scenario
    from uavfl.server.launcher import train_local
    from uavfl.server.progress import RoundProgress

    rs = settings_from_args(args)
    if args.out_dir is None and rs.out_dir == RunSettings().out_dir:
        rs = replace(rs, out_dir=f"runs/train-{time.strftime('%Y%m%d-%H%M%S')}")
    load_scenario(rs.scenario or None)  # a bad scenario fails here, before any process starts
    with RoundProgress(rs.num_server_rounds, f"training ({args.engine})") as progress:
        res = train_local(
            rs,
            engine=args.engine,
            on_round=progress.round,
            on_event=progress.event,
            keep_updates=args.keep_updates,
            superlink_port=args.superlink_port,
            executor=args.executor,
        )
    last = res.rows[-1]
    progress.console.print(
        f"[bold green]done[/] {len(res.rows)} rounds in {res.elapsed_s:.1f} s; "
        f"MAE {last['mae']:.4f}, max error {last['max_err']:.3f}, MAE within 500 m of a GBS "
        f"{last.get('mae_near_gbs', float('nan')):.4f}; "
        f"model: {res.out_dir / 'global_model.safetensors'}"
    )
    if res.lost_uavs:
        progress.console.print(f"[yellow]lost UAVs during the run: {res.lost_uavs}[/]")
    return 0
