"""UAV id claims: racing claimers (threads, processes) get distinct ids; restarts get theirs."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from uavfl.client.claim import Claim, claim_id, last_owner, substitute
from uavfl.common.errors import ConfigError

ROOT = Path(__file__).resolve().parents[2]
# A command that reports the id it was given (argument and environment), then holds the claim
# until its stdin closes.
HOLDER = [
    sys.executable,
    "-c",
    "import os, sys; print(sys.argv[1], os.environ['UAVFL_UAV_ID'], flush=True); sys.stdin.read()",
    "{uav_id}",
]


def race_threads(folder: Path, owners: list[str], num_uavs: int) -> dict[str, Claim | Exception]:
    """All owners claim at the same instant, each from its own thread."""
    start = threading.Barrier(len(owners))
    got: dict[str, Claim | Exception] = {}

    def one(owner: str) -> None:
        start.wait()
        try:
            got[owner] = claim_id(folder, owner, num_uavs)
        except ConfigError as err:
            got[owner] = err

    threads = [threading.Thread(target=one, args=(o,)) for o in owners]
    for t in threads:
        t.start()
    for t in threads:
        t.join(30)
    return got


def release_all(got: dict[str, Claim | Exception]) -> None:
    for c in got.values():
        if isinstance(c, Claim):
            c.release()


@pytest.mark.parametrize("trial", range(5))
def test_racing_threads_get_distinct_ids_and_the_extra_one_is_refused(
    tmp_path: Path, trial: int
) -> None:
    n = 12
    owners = [f"host-{trial}-{i}" for i in range(n + 1)]  # one more claimer than ids
    got = race_threads(tmp_path, owners, n)
    try:
        claims = [c for c in got.values() if isinstance(c, Claim)]
        errors = [c for c in got.values() if isinstance(c, Exception)]
        assert sorted(c.uav_id for c in claims) == list(range(n))
        (err,) = errors
        assert f"all {n} UAV ids (0..{n - 1})" in str(err)
        for c in claims:  # the record names the holder
            assert last_owner(tmp_path, c.uav_id) == c.owner
    finally:
        release_all(got)


def test_restarted_owners_get_their_ids_back_in_any_order(tmp_path: Path) -> None:
    owners = [f"replica-{i}" for i in range(6)]
    first = race_threads(tmp_path, owners, 6)
    ids = {o: c.uav_id for o, c in first.items() if isinstance(c, Claim)}
    assert sorted(ids.values()) == list(range(6))
    release_all(first)
    again = race_threads(tmp_path, owners[::-1], 6)  # all restart at once, in another order
    try:
        assert {o: c.uav_id for o, c in again.items() if isinstance(c, Claim)} == ids
    finally:
        release_all(again)


def test_a_restart_keeps_its_id_while_a_newcomer_takes_a_fresh_one(tmp_path: Path) -> None:
    a, b, c = (claim_id(tmp_path, o, 4) for o in ("a", "b", "c"))
    b_id = b.uav_id
    b.release()  # b restarts ...
    got = race_threads(tmp_path, ["b", "newcomer"], 4)  # ... while a new replica starts
    try:
        assert isinstance(got["b"], Claim) and got["b"].uav_id == b_id
        assert isinstance(got["newcomer"], Claim)
        assert got["newcomer"].uav_id not in {a.uav_id, b_id, c.uav_id}
    finally:
        release_all(got)
        a.release()
        c.release()


def test_ids_of_gone_holders_are_taken_over_never_those_of_live_ones(tmp_path: Path) -> None:
    # Containers recreated with new hostnames: the old holders are gone, their ids are free.
    old = [claim_id(tmp_path, f"old-{i}", 3) for i in range(3)]
    live = old.pop(1)
    for c in old:
        c.release()
    new = [claim_id(tmp_path, f"new-{i}", 3) for i in range(2)]
    try:
        assert sorted(c.uav_id for c in new) == sorted(c.uav_id for c in old)
        assert all(last_owner(tmp_path, c.uav_id) == c.owner for c in new)
        with pytest.raises(ConfigError, match="held by running claimers"):
            claim_id(tmp_path, live.owner + "-twin", 3)  # a live holder is never displaced
        assert last_owner(tmp_path, live.uav_id) == live.owner
    finally:
        for c in [live, *new]:
            c.release()


def test_a_claimer_waits_for_an_id_to_be_released(tmp_path: Path) -> None:
    held = claim_id(tmp_path, "a", 1)
    timer = threading.Timer(0.5, held.release)
    timer.start()
    t0 = time.monotonic()
    with claim_id(tmp_path, "b", 1, wait_s=20, poll_s=0.05) as got:
        assert got.uav_id == 0 and last_owner(tmp_path, 0) == "b"
    assert 0.4 < time.monotonic() - t0 < 20
    timer.join()


def test_more_ids_than_before_keep_the_old_ones(tmp_path: Path) -> None:
    """Scaling from 2 to 4: the two old owners keep ids 0 and 1, the new ones get 2 and 3."""
    first = [claim_id(tmp_path, o, 2) for o in ("x", "y")]
    before = {c.owner: c.uav_id for c in first}
    for c in first:
        c.release()
    got = race_threads(tmp_path, ["p", "x", "q", "y"], 4)
    try:
        ids = {o: c.uav_id for o, c in got.items() if isinstance(c, Claim)}
        assert {o: ids[o] for o in before} == before
        assert {ids["p"], ids["q"]} == {2, 3}
    finally:
        release_all(got)


def test_bad_input_is_one_clear_error(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match=">= 1"):
        claim_id(tmp_path, "a", 0)
    with pytest.raises(ConfigError, match="owner"):
        claim_id(tmp_path, "two\nlines", 2)
    not_a_folder = tmp_path / "file"
    not_a_folder.write_text("x")
    with pytest.raises(ConfigError, match="cannot claim a UAV id in"):
        claim_id(not_a_folder, "a", 2)


def test_substitute_replaces_every_placeholder() -> None:
    cmd = ["uavfl", "node", "--uav-id", "{uav_id}", "--data-dir", "/fleet/f/uav-{uav_id}", "x"]
    assert substitute(cmd, 7) == [
        "uavfl",
        "node",
        "--uav-id",
        "7",
        "--data-dir",
        "/fleet/f/uav-7",
        "x",
    ]


# ---- the command-line claim, which hands the lock to the command it execs ---------------------


def start_holder(folder: Path, owner: str, num_uavs: int, *extra: str) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [sys.executable, "-m", "uavfl.client.claim", "--dir", str(folder), "--num-uavs",
         str(num_uavs), "--owner", owner, *extra, "--", *HOLDER],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )  # fmt: skip


def held_id(proc: subprocess.Popen[str]) -> int:
    assert proc.stdout is not None
    arg, env = proc.stdout.readline().split()
    assert arg == env, "the argument and UAVFL_UAV_ID disagree"
    return int(arg)


def stop(procs: list[subprocess.Popen[str]]) -> None:
    for p in procs:
        if p.stdin is not None:
            p.stdin.close()
    for p in procs:
        try:
            p.wait(20)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()
        for f in (p.stdout, p.stderr):
            if f is not None:
                f.close()


def test_racing_processes_hold_distinct_ids_through_exec_and_get_them_back(tmp_path: Path) -> None:
    n = 5
    owners = [f"container-{i}" for i in range(n)]
    procs = [start_holder(tmp_path, o, n) for o in owners]  # all at once
    try:
        ids = {o: held_id(p) for o, p in zip(owners, procs, strict=True)}
        assert sorted(ids.values()) == list(range(n))
        # Every id is held by a running command (the exec'd process, not the claimer).
        extra = subprocess.run(
            [sys.executable, "-m", "uavfl.client.claim", "--dir", str(tmp_path), "--num-uavs",
             str(n), "--owner", "one-too-many", "--wait", "0", "--", "true"],
            capture_output=True, text=True, timeout=60,
        )  # fmt: skip
        assert extra.returncode == 2, extra
        lines = extra.stderr.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("claim: all 5 UAV ids"), extra.stderr
    finally:
        stop(procs)
    # All restart (reverse order): each owner gets its id back.
    procs = [start_holder(tmp_path, o, n) for o in owners[::-1]]
    try:
        assert {o: held_id(p) for o, p in zip(owners[::-1], procs, strict=True)} == ids
    finally:
        stop(procs)


def test_a_killed_holder_frees_its_id(tmp_path: Path) -> None:
    proc = start_holder(tmp_path, "doomed", 1)
    try:
        assert held_id(proc) == 0
        with pytest.raises(ConfigError):
            claim_id(tmp_path, "other", 1)
        proc.send_signal(signal.SIGKILL)
        proc.wait(20)
        with claim_id(tmp_path, "other", 1, wait_s=10) as c:
            assert c.uav_id == 0
    finally:
        stop([proc])


def test_container_entrypoint_claims_then_runs_the_command_with_the_id(tmp_path: Path) -> None:
    """docker/entrypoint.sh with UAVFL_CLAIM_DIR: claim, then run itself again with the id."""
    env = {
        **os.environ,
        "PATH": f"{Path(sys.executable).parent}:{os.environ['PATH']}",
        "UAVFL_CLAIM_DIR": str(tmp_path / "claims"),
        "UAVFL_UAVS": "2",
    }
    env.pop("UAVFL_UAV_ID", None)
    cmd = ["sh", str(ROOT / "docker" / "entrypoint.sh"), *HOLDER]
    procs = [
        subprocess.Popen(
            cmd,
            env=env,
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )  # fmt: skip
        for _ in range(2)
    ]
    try:
        assert sorted(held_id(p) for p in procs) == [0, 1]
    finally:
        stop(procs)
    bad = subprocess.run(
        cmd, env={**env, "UAVFL_UAVS": ""}, capture_output=True, text=True, timeout=60,
        stdin=subprocess.DEVNULL,
    )  # fmt: skip
    assert bad.returncode == 2 and "UAVFL_UAVS" in bad.stderr, bad
