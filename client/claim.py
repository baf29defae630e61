"""A UAV id in 0..N-1 for one replica of a scaled service: never shared, the same after a restart.

Replicas of one container service (`docker compose up --scale uav=N`) are identical, so each
claims its id from a folder they share (a volume):

    DIR/uav-K.lock    the claim itself: an flock held by the live process that owns id K
    DIR/uav-K.owner   who held K last (the replica's hostname), written atomically

A lock, not only an exclusively created file, because the kernel releases it when its holder
dies: ids of removed containers (recreated with new hostnames) are taken over, while no two live
processes ever hold the same id. Each claimer tries its own last id first (a restarted replica
keeps its hostname, so it gets its id and its data back), then ids nobody held yet, then ids whose
holder is gone. The lock survives exec, so `python -m uavfl.client.claim ... -- CMD` hands the
claim to CMD for as long as CMD runs.
"""

from __future__ import annotations

import argparse
import fcntl
import os
import socket
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType

from uavfl.common import env
from uavfl.common.errors import ConfigError, UavflError
from uavfl.common.files import atomic_write_bytes

PLACEHOLDER = "{uav_id}"  # replaced by the claimed id in the command's arguments
ENV_VAR = env.UAV_ID  # set to the claimed id in the command's environment


@dataclass
class Claim:
    """UAV id `uav_id`, held by this process while `fd` (its locked lock file) stays open."""

    uav_id: int
    owner: str
    fd: int

    def release(self) -> None:
        if self.fd >= 0:
            os.close(self.fd)
            self.fd = -1

    def __enter__(self) -> Claim:
        return self

    def __exit__(
        self,
        _type: type[BaseException] | None,
        _value: BaseException | None,
        _tb: TracebackType | None,
    ) -> None:
        self.release()


def lock_path(folder: Path, uav_id: int) -> Path:
    return folder / f"uav-{uav_id}.lock"


def owner_path(folder: Path, uav_id: int) -> Path:
    return folder / f"uav-{uav_id}.owner"


def last_owner(folder: Path, uav_id: int) -> str | None:
    """Who held `uav_id` last; None if nobody did (an unreadable record is no preference)."""
    try:
        return owner_path(folder, uav_id).read_text(encoding="utf-8").strip() or None
    except (OSError, UnicodeDecodeError):
        return None


def preference(folder: Path, owner: str, num_uavs: int) -> list[int]:
    """The order to try ids in: this owner's own, then never held, then those held by others."""
    last = [last_owner(folder, k) for k in range(num_uavs)]
    mine = [k for k, o in enumerate(last) if o == owner]
    fresh = [k for k, o in enumerate(last) if o is None]
    others = [k for k, o in enumerate(last) if o is not None and o != owner]
    return mine + fresh + others


def try_claim(folder: Path, owner: str, num_uavs: int) -> Claim | None:
    """One pass over the ids: the first whose lock is free is ours; None if every id is held."""
    for k in preference(folder, owner, num_uavs):
        # Read-only is enough for flock, so claimers need no write access to another's lock file.
        fd = os.open(lock_path(folder, k), os.O_RDONLY | os.O_CREAT | os.O_CLOEXEC, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            continue
        except BaseException:
            os.close(fd)
            raise
        try:
            if last_owner(folder, k) != owner:
                atomic_write_bytes(owner_path(folder, k), f"{owner}\n".encode())
        except BaseException:
            os.close(fd)
            raise
        return Claim(k, owner, fd)
    return None


def claim_id(
    folder: str | Path, owner: str, num_uavs: int, wait_s: float = 0.0, poll_s: float = 0.2
) -> Claim:
    """Claim a free id in [0, num_uavs) for `owner`, waiting up to `wait_s` for one to free up.

    ConfigError if every id stays held (more claimers than UAVs) or the folder is unusable.
    """
    if num_uavs < 1:
        raise ConfigError(f"the number of UAVs must be >= 1, got {num_uavs}")
    if not owner or "\n" in owner:
        raise ConfigError(f"bad claim owner {owner!r}: one non-empty line (e.g. a hostname)")
    root = Path(folder)
    deadline = time.monotonic() + max(0.0, wait_s)
    try:
        root.mkdir(parents=True, exist_ok=True)
        while True:
            claim = try_claim(root, owner, num_uavs)
            if claim is not None:
                return claim
            if time.monotonic() >= deadline:
                raise ConfigError(
                    f"all {num_uavs} UAV ids (0..{num_uavs - 1}) in {root} are held by running "
                    f"claimers (waited {wait_s:g} s): start at most {num_uavs} replicas, or raise "
                    "the number of UAVs for all of them"
                )
            time.sleep(poll_s)
    except OSError as err:
        raise ConfigError(f"cannot claim a UAV id in {root}: {err.strerror or err}") from None


def substitute(command: list[str], uav_id: int) -> list[str]:
    """The command with every `{uav_id}` in its arguments replaced by the id."""
    return [arg.replace(PLACEHOLDER, str(uav_id)) for arg in command]


def main(argv: list[str] | None = None) -> int:
    """`python -m uavfl.client.claim --dir DIR --num-uavs N -- CMD ...`: claim, then exec CMD."""
    ap = argparse.ArgumentParser(
        prog="python -m uavfl.client.claim",
        description="Claim a UAV id in [0, N) in a folder shared by the replicas of a service, "
        f"then run CMD with {PLACEHOLDER} in its arguments replaced by the id and {ENV_VAR} set. "
        "CMD holds the claim until it exits; a restarted replica (same owner) gets the same id.",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    ap.add_argument("--dir", type=Path, required=True, help="claim folder shared by the replicas")
    ap.add_argument("--num-uavs", type=int, required=True, help="number of UAVs (ids 0..N-1)")
    ap.add_argument("--owner", default=None, help="who claims (default: this host's name)")
    ap.add_argument(
        "--wait", type=float, default=60.0, help="seconds to wait for an id held by another"
    )
    ap.add_argument("command", nargs=argparse.REMAINDER, help="-- CMD ARGS... to run")
    args = ap.parse_args(argv)
    command = args.command[1:] if args.command[:1] == ["--"] else args.command
    if not command:
        ap.error("give the command to run after --")
    owner = args.owner or socket.gethostname()
    try:
        claim = claim_id(args.dir, owner, args.num_uavs, wait_s=args.wait)
    except UavflError as err:
        print(f"claim: {err}", file=sys.stderr)
        return err.exit_code
    print(
        f"claim: UAV id {claim.uav_id} of {args.num_uavs} for {owner} ({args.dir})",
        file=sys.stderr,
        flush=True,
    )
    argv_out = substitute(command, claim.uav_id)
    os.environ[ENV_VAR] = str(claim.uav_id)
    os.set_inheritable(claim.fd, True)  # the lock goes with the open file across exec
    try:
        os.execvp(argv_out[0], argv_out)
    except OSError as err:
        print(f"claim: cannot run {argv_out[0]}: {err.strerror}", file=sys.stderr)
        return 2
    return 0  # not reached: execvp replaced this process


if __name__ == "__main__":
    raise SystemExit(main())
