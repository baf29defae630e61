"""`uavfl submit`: submit a training run to a running SuperLink and follow it to the end."""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path
from typing import Any

from uavfl.common.train_options import add_training_options, settings_from_args


def add_parser(sub: Any, name: str, help_text: str) -> None:
    p = sub.add_parser(
        name,
        help=help_text,
        description="Submit the uavfl app to a SuperLink that is already running (e.g. the "
        "compose stack), print progress per round, and exit 0 when the run completed. "
        "With --register-key only (no --rounds), register SuperNode public keys and exit.",
    )
    add_training_options(p)
    p.add_argument("--superlink", required=True, help="SuperLink address HOST:PORT")
    p.add_argument(
        "--root-certificates",
        default=None,
        help="CA certificate for TLS (omit for an insecure SuperLink)",
    )
    p.add_argument(
        "--register-key",
        action="append",
        default=[],
        type=Path,
        help="SuperNode public key to register first (repeatable; needs TLS)",
    )
    p.add_argument(
        "--timeout",
        type=float,
        default=0.0,
        help="give up after this many seconds (0: from rounds x round timeout)",
    )
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import tomli_w
    from rich.console import Console

    from uavfl.common.errors import FlowerCommandError
    from uavfl.server.flwrctl import FlwrHome, flwr_said, write_app_dir
    from uavfl.server.watch import follow_run

    console = Console(stderr=True)
    home_dir = Path(tempfile.mkdtemp(prefix="uavfl-flwr-"))
    home = FlwrHome(
        home_dir,
        args.superlink,
        insecure=args.root_certificates is None,
        root_certificates=args.root_certificates,
    )
    home.write()
    for key in args.register_key:
        res = home.cli("supernode", "register", str(key), "uavfl")
        said = (res.stdout + res.stderr).strip()
        if res.returncode != 0 and "already in use" in said:
            # A persistent SuperLink remembers keys across restarts: registering again is fine.
            console.print(f"SuperNode key {key} was already registered")
            continue
        if res.returncode != 0:
            last = flwr_said(said) or f"exit {res.returncode}"
            raise FlowerCommandError(
                f"could not register {key} at {args.superlink} ({last[:200]}); check the "
                "SuperLink runs with TLS and --enable-supernode-auth",
                detail=said,
            )
        console.print(f"registered SuperNode key {key}")
    if args.register_key and args.num_server_rounds is None:
        return 0
    rs = settings_from_args(args)
    if rs.ray_address:
        from uavfl.common.errors import ConfigError

        raise ConfigError(
            "--ray-address is for `uavfl train --engine simulation`; a SuperLink started with "
            "--simulation joins a Ray cluster named by RAY_ADDRESS in its own environment"
        )
    app_dir = write_app_dir(home_dir / "app", rs)
    rc_path = home_dir / "run-config.toml"
    rc_path.write_text(tomli_w.dumps(rs.to_run_config()))
    run_id = home.submit(app_dir, rc_path)
    console.print(f"run {run_id} submitted to {args.superlink} ({rs.num_server_rounds} rounds)")
    limit = args.timeout or rs.run_limit_s()

    def show(row: dict[str, Any]) -> None:
        console.print(
            f"round {row['round']}/{rs.num_server_rounds}  loss {row['train_loss']:.4f}  "
            f"MAE {row['mae']:.4f}  ({row['uavs_answered']} UAVs)"
        )

    follow_run(home, run_id, rs.num_server_rounds, Path(rs.out_dir), time.monotonic() + limit, show)
    console.print(f"run {run_id} completed")
    return 0
