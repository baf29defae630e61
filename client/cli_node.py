"""`uavfl node`: one UAV — its worker (flight, data, warm trainer), SuperNode and executor."""

from __future__ import annotations

import argparse
import logging
import os
import shlex
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

from uavfl.client import doorbell
from uavfl.common import env as uavfl_env
from uavfl.common.flower import EXECUTORS
from uavfl.common.processes import die_with_parent, stop


def add_parser(sub: Any, name: str, help_text: str) -> None:
    p = sub.add_parser(
        name,
        help=help_text,
        description="Run one UAV: a long-running worker process that flies the UAV's mission, "
        "keeps its own measurement log and a warm trainer, the Flower SuperNode that "
        "connects it to the SuperLink and (by default) a warm executor that runs the "
        "SuperNode's ClientApp tasks. Stays in the foreground; exits non-zero if any part dies.",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    p.add_argument("--superlink", required=True, help="SuperLink address HOST:PORT")
    p.add_argument("--uav-id", type=int, required=True, help="this UAV's index in [0, num-uavs)")
    p.add_argument("--num-uavs", type=int, required=True, help="number of UAVs sharing the area")
    p.add_argument("--data-dir", type=Path, required=True, help="this UAV's own data folder")
    p.add_argument("--port", type=int, default=9094, help="SuperNode's local Runtime API port")
    p.add_argument("--seed", type=int, default=0, help="seed of the flight and fading draws")
    p.add_argument(
        "--scenario",
        default="",
        help="embedded scenario (paper-18, uma-av-18, city-18) or TOML file (default: paper-18)",
    )
    p.add_argument(
        "--root-certificates",
        default=None,
        help="CA certificate for TLS to the SuperLink (omit for --insecure)",
    )
    p.add_argument(
        "--auth-supernode-private-key",
        default=None,
        help="private key for SuperNode authentication (needs TLS)",
    )
    p.add_argument(
        "--executor",
        choices=EXECUTORS,
        default=EXECUTORS[0],
        help="who runs the ClientApp: 'warm' = one long-lived uavfl executor process next to "
        "the SuperNode (--isolation process; the ClientApp stays loaded between rounds); "
        "'flower' = Flower's SuperExec, a new flwr-clientapp process per message (what "
        "'warm' runs too, after one warning, under a Flower release uavfl was not tested on)",
    )
    p.add_argument(
        "--exec-poll-interval",
        type=float,
        default=0.5,
        help="--executor flower only: seconds between the SuperExec's checks for a new task "
        "(Flower's FLWR_SUPEREXEC_TASK_POLL_INTERVAL, default 1.0; each check is an HTTP "
        "call, so shorter costs idle CPU: ~0.05 cores per UAV at 0.1 s)",
    )
    p.add_argument(
        "--keep-updates",
        action="store_true",
        help="save every weight update this UAV sends (audit/testing)",
    )
    p.add_argument(
        "--worker-only",
        action="store_true",
        help="run only the UAV worker (the SuperNode is started separately)",
    )
    p.set_defaults(func=run)


def supernode_command(args: argparse.Namespace, node_config: Path) -> list[str]:
    from uavfl.common.flower import flower_bin

    cmd = [
        flower_bin("flower-supernode"),
        "--superlink",
        args.superlink,
        "--port",
        str(args.port),
        "--node-config",
        str(node_config),
    ]
    if args.executor == "warm":
        cmd += ["--isolation", "process", "--host", "127.0.0.1"]
    if args.root_certificates:
        cmd += ["--root-certificates", args.root_certificates]
        if args.auth_supernode_private_key:
            cmd += ["--auth-supernode-private-key", args.auth_supernode_private_key]
    else:
        cmd.append("--insecure")
    return cmd


def write_node_config(args: argparse.Namespace, data_dir: Path) -> Path:
    """The SuperNode's node config as a TOML file (any path quotes correctly; Flower reads it)."""
    import tomli_w

    path = data_dir / "node-config.toml"
    doc = {"uav-id": args.uav_id, "num-uavs": args.num_uavs, "data-dir": str(data_dir.resolve())}
    path.write_text(tomli_w.dumps(doc))
    return path


def executor_command(args: argparse.Namespace) -> list[str]:
    """The warm executor for this node's SuperNode (same interpreter, exits with its parent)."""
    return [
        sys.executable,
        "-m",
        "uavfl.client.executor",
        "--runtime-api-address",
        f"127.0.0.1:{args.port}",
        "--parent-pid",
        str(os.getpid()),
    ]


def start_part(name: str, cmd: list[str], env: dict[str, str], executor: str) -> Any:
    """Start the node's SuperNode or executor: forked by the zygote that forked this node, if
    one did (its socket in ZYGOTE_SOCKET_ENV; with the warm executor), else a new interpreter.

    Either way it stops when this node dies, even by SIGKILL: a child of ours gets SIGTERM by
    PR_SET_PDEATHSIG; a forked SuperNode follows this PID (client/zygote.py), and the executor
    watches its --parent-pid.
    """
    from uavfl.common.processes import ZygoteChild

    sock = uavfl_env.zygote_socket()
    if not sock or executor != "warm":
        return subprocess.Popen(cmd, env=env, preexec_fn=die_with_parent)
    # argv after the program: `flower-supernode ARGS`, `python -m uavfl.client.executor ARGS`
    forked = ["supernode", *cmd[1:]] if name == "SuperNode" else ["executor", *cmd[3:]]
    log = Path(os.readlink("/proc/self/fd/1"))  # this node's log, which the zygote opened
    # the executor watches its --parent-pid itself; the SuperNode (Flower's) needs the zygote to
    follow = os.getpid() if name == "SuperNode" else None
    return ZygoteChild(sock, forked, env, log, follow_pid=follow)


def _watch_parent(parent: int) -> None:
    """Stop this node (SIGTERM to itself) once the process that started it is gone."""
    while os.getppid() == parent:
        time.sleep(0.5)
    os.kill(os.getpid(), signal.SIGTERM)


def run(args: argparse.Namespace) -> int:
    """`uavfl node`: check the flags, start the UAV's SuperNode and executor, serve its worker
    until told to stop, then stop them. One function on purpose (~90 lines): the children it
    starts are stopped in its own finally, whatever failed."""
    from uavfl.client.worker import serve
    from uavfl.common.errors import ConfigError
    from uavfl.common.flower import executor_for, flower_env
    from uavfl.common.scenario import load_scenario

    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(message)s")
    args.executor = executor_for(args.executor)  # the warm one needs a tested Flower
    if not 0 <= args.uav_id < args.num_uavs:
        raise ConfigError(f"--uav-id {args.uav_id} must be in [0, {args.num_uavs})")
    if args.auth_supernode_private_key and not args.root_certificates:
        raise ConfigError("--auth-supernode-private-key needs TLS: give --root-certificates too")
    scn = load_scenario(args.scenario or None)
    data_dir = Path(args.data_dir)
    try:
        data_dir.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise ConfigError(f"--data-dir {data_dir}: cannot create it ({err.strerror})") from None
    node_config = write_node_config(args, data_dir)
    ready = data_dir / "worker.ready"
    ready.unlink(missing_ok=True)
    children: list[subprocess.Popen[bytes]] = []
    failure: list[str] = []

    def start_node_when_ready() -> None:
        try:
            run_supernode()
        except Exception as err:  # a crash here must end the node, not leave a lone worker
            failure.append(f"could not run the SuperNode: {type(err).__name__}: {err}")
            os.kill(os.getpid(), signal.SIGTERM)

    def run_supernode() -> None:
        deadline = time.monotonic() + 300
        while not ready.exists():
            if time.monotonic() > deadline:
                failure.append("the UAV worker did not become ready within 300 s")
                os.kill(os.getpid(), signal.SIGTERM)
                return
            time.sleep(0.05)
        env = flower_env(FLWR_SUPEREXEC_TASK_POLL_INTERVAL=str(args.exec_poll_interval))
        env.pop(doorbell.DOORBELL_ENV, None)  # a doorbell is this node's own, never inherited
        if args.executor == "warm" and uavfl_env.zygote_socket() and doorbell.AVAILABLE:
            # both forked: the SuperNode (Flower's loop, paced) rings the executor per task
            env[doorbell.DOORBELL_ENV] = doorbell.new_name()
        named = [("SuperNode", supernode_command(args, node_config))]
        if args.executor == "warm":
            named.append(("ClientApp executor", executor_command(args)))
        for name, cmd in named:
            logging.getLogger("uavfl.node").info("starting: %s", shlex.join(cmd))
            if not stopping.is_set():
                children.append(start_part(name, cmd, env, args.executor))
                logging.getLogger("uavfl.node").info(
                    "%s started: pid %d%s",
                    name,
                    children[-1].pid,
                    "" if isinstance(children[-1], subprocess.Popen) else " (forked by the zygote)",
                )
        while not stopping.wait(0.5):  # the node lives only as long as all its parts
            for (name, _cmd), child in zip(named, children, strict=False):
                if child.poll() is not None:
                    failure.append(f"the {name} exited with code {child.returncode}")
                    os.kill(os.getpid(), signal.SIGTERM)
                    return

    stopping = threading.Event()
    # Belt and braces next to the launcher's PR_SET_PDEATHSIG: a node started by a process
    # (not a login shell or an init) follows it; `uavfl node` run by hand stays up.
    if os.getppid() > 1 and uavfl_env.follows_parent():
        threading.Thread(target=_watch_parent, args=(os.getppid(),), daemon=True).start()
    if not args.worker_only:
        threading.Thread(target=start_node_when_ready, daemon=True).start()
    try:
        serve(
            scn,
            args.uav_id,
            args.num_uavs,
            data_dir,
            seed=args.seed,
            ready_file=ready,
            keep_updates=args.keep_updates,
        )
    finally:
        stopping.set()
        ready.unlink(missing_ok=True)
        # Executor and SuperNode together (the node's work is over), bounded: 2 s, then
        # SIGKILL, so a node told to stop is gone within seconds.
        stop(*reversed(children), grace_s=2.0, kill_wait_s=30.0)
    if failure:
        print(f"uavfl node {args.uav_id}: {failure[0]}", file=sys.stderr)
        return 1
    return 0
