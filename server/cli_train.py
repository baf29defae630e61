"""`uavfl train`: train the global outage model with a real local federation."""

from __future__ import annotations

import argparse
import time
import tomllib
from dataclasses import fields, replace
from pathlib import Path
from typing import Any

from uavfl.client.executor import EXECUTORS
from uavfl.common.runconfig import RunSettings

# flag -> RunSettings field, with the help text (defaults come from RunSettings).
FLAGS: dict[str, tuple[str, str]] = {
    "--uavs": ("num_uavs", "number of UAVs U (one process each)"),
    "--rounds": ("num_server_rounds", "federated rounds R"),
    "--local-steps": ("local_steps", "local SGD steps H per round"),
    "--min-uavs": ("min_uavs", "rounds go on while at least this many UAVs answer"),
    "--batch-size": ("batch_size", "mini-batch size"),
    "--lr": ("learning_rate", "learning rate (first round)"),
    "--lr-schedule": ("lr_schedule", "constant | cosine (down to --lr-final)"),
    "--lr-final": ("lr_final", "last-round learning rate of the cosine schedule"),
    "--optimizer": ("optimizer", "sgd (the paper's) | momentum | adam"),
    "--encoding": ("encoding", "input encoding: none (the paper's) | fourier"),
    "--fourier-features": ("fourier_features", "number of Fourier frequencies"),
    "--fourier-scale": ("fourier_scale", "std of the Fourier frequencies (per unit of area/2)"),
    "--measurements": ("measurements_per_round", "new measurements per UAV per round"),
    "--seed": ("seed", "seed of model init, flights and fading"),
    "--scenario": ("scenario", "scenario TOML file (default: the embedded paper-18 layout)"),
    "--out": ("out_dir", "output folder (must not hold a run yet)"),
    "--save-every": ("save_every", "keep a model file every k rounds (latest always)"),
    "--eval-grid": ("eval_grid", "ground-truth grid size n (n x n points) for the MAE"),
    "--round-timeout": ("round_timeout", "seconds to wait for the UAVs' replies per round"),
}


def add_training_flags(p: argparse.ArgumentParser) -> None:
    defaults = RunSettings()
    p.add_argument(
        "--config",
        type=Path,
        default=None,
        help="TOML file with run-config keys (as in [tool.flwr.app.config]); flags override it",
    )
    for flag, (name, text) in FLAGS.items():
        typ = type(getattr(defaults, name))
        p.add_argument(
            flag,
            dest=name,
            type=typ,
            default=None,
            help=f"{text} (default: {getattr(defaults, name)!r})",
        )


def settings_from_args(args: argparse.Namespace, base: RunSettings | None = None) -> RunSettings:
    """Defaults < --config file < flags; errors name the key."""
    from uavfl.cli import UserError

    merged: dict[str, Any] = {}
    if getattr(args, "config", None):
        path = Path(args.config)
        try:
            data = tomllib.loads(path.read_text())
        except (OSError, tomllib.TOMLDecodeError) as err:
            raise UserError(f"cannot read --config {path}: {err}") from None
        merged.update(data.get("tool", {}).get("flwr", {}).get("app", {}).get("config", data))
    try:
        rs = RunSettings.from_mapping(merged) if merged else (base or RunSettings())
        if base is not None and merged:
            rs = replace(
                base, **{k.replace("-", "_"): getattr(rs, k.replace("-", "_")) for k in merged}
            )
        over = {
            f.name: getattr(args, f.name)
            for f in fields(RunSettings)
            if getattr(args, f.name, None) is not None
        }
        rs = replace(rs, **over)
        if over.get("num_uavs") and "min_uavs" not in over and rs.min_uavs > rs.num_uavs:
            rs = replace(rs, min_uavs=rs.num_uavs)
        return rs
    except (ValueError, TypeError) as err:
        raise UserError(f"bad training settings: {err}") from None


def add_parser(sub: Any, name: str, help_text: str) -> None:
    p = sub.add_parser(
        name,
        help=help_text,
        description="Start a real Flower SuperLink and one process per UAV on 127.0.0.1, run "
        "federated training (Algorithm 1, FedAvg weighted by m_u/M), write the global model "
        "every round, then stop everything.",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    add_training_flags(p)
    p.add_argument(
        "--engine",
        choices=("deployment", "simulation"),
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
    from uavfl.cli import UserError
    from uavfl.common.scenario import ScenarioError, load_scenario
    from uavfl.server.launcher import LaunchError, train_local
    from uavfl.server.progress import RoundProgress

    rs = settings_from_args(args)
    if rs.out_dir == RunSettings().out_dir and args.out_dir is None:
        rs = replace(rs, out_dir=f"runs/train-{time.strftime('%Y%m%d-%H%M%S')}")
    try:
        load_scenario(rs.scenario or None)
    except ScenarioError as err:
        raise UserError(str(err)) from None
    with RoundProgress(rs.num_server_rounds, f"training ({args.engine})") as progress:
        try:
            res = train_local(
                rs,
                engine=args.engine,
                on_round=progress.round,
                on_event=progress.event,
                keep_updates=args.keep_updates,
                superlink_port=args.superlink_port,
                executor=args.executor,
            )
        except LaunchError as err:
            raise UserError(f"{err}\n(logs: {Path(rs.out_dir) / 'logs'})") from None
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
