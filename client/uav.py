"""One UAV: its flight over its own mission area, its data log and its local trainer."""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from uavfl.client.dataset import DataLog
from uavfl.client.holdout import HOLDOUT_DIR, Holdout
from uavfl.common import rsrp, tail_match
from uavfl.common.channel import sample_labels
from uavfl.common.errors import DataLogError
from uavfl.common.flight import Flight
from uavfl.common.scenario import Scenario

if TYPE_CHECKING:  # torch is imported on first training, not to open a UAV
    from uavfl.client.trainer import TrainConfig, Trainer
    from uavfl.common.model import ModelSpec


def _has_rows(folder: Path) -> bool:
    try:
        return int(json.loads((folder / "state.json").read_text()).get("count", 0)) > 0
    except (OSError, ValueError, AttributeError):
        return False


def _logged_modem(folder: Path) -> rsrp.RsrpSpec | None:
    """The modem an existing log was written with (None: a link log, or no log yet)."""
    try:
        ident = json.loads((folder / "state.json").read_text()).get("identity", {})
    except (OSError, ValueError, AttributeError):
        return None  # no log yet, or one DataLog itself will report as unreadable
    got = ident.get("modem") if isinstance(ident, dict) else None
    if not isinstance(got, dict):
        return None
    try:
        return rsrp.RsrpSpec(**got)
    except (TypeError, ValueError) as err:
        raise DataLogError(f"{folder}: its log names a modem uavfl cannot read ({err})") from None


@dataclass(frozen=True)
class RoundResult:
    weights: dict[str, np.ndarray]
    num_examples: int
    train_loss: float
    new_measurements: int


class UAV:
    """Flies, measures (one fading draw per point), logs, trains — deterministic per seed."""

    def __init__(
        self,
        scn: Scenario,
        uav_id: int,
        num_uavs: int,
        data_dir: str | Path,
        seed: int = 0,
        trainer: Trainer | None = None,
        modem: rsrp.RsrpSpec | None = None,
    ) -> None:
        """`modem`: the RSRP mode's report (common/rsrp.py); None: the paper's link bit only."""
        self.scn = scn
        self.uav_id = uav_id
        self.seed = seed
        identity: dict[str, Any] = {
            "uav_id": uav_id,
            "num_uavs": num_uavs,
            "seed": seed,
            "scenario_sha256": scn.sha256,
        }
        if modem is None:  # a log written in the RSRP mode says so: reopen it as it is
            modem = _logged_modem(Path(data_dir))
        self._base_identity = identity
        self.modem = modem
        # what the held-out log reports: the modem's report in the RSRP mode, and in the link
        # mode when the run's holdout-report asks for it (an existing held-out log says)
        self.holdout_modem = modem or _logged_modem(Path(data_dir) / HOLDOUT_DIR)
        self.log = self._open_log(data_dir, modem)
        identity = self.log.identity
        self._identity = identity
        self._holdout: Holdout | None = None
        st = self.log.state
        if "flight" in st:
            self.flight = Flight.from_state(scn, st["flight"])
            self.fading = np.random.default_rng()
            self.fading.bit_generator.state = st["fading"]
            self.sampler = np.random.default_rng()
            self.sampler.bit_generator.state = st["sampler"]
        else:
            self.flight = Flight.start(scn, uav_id, num_uavs, seed)
            self.fading = np.random.default_rng([seed, uav_id, 0xFAD])
            self.sampler = np.random.default_rng([seed, uav_id, 0x5A3])
        # The modem's errors have a stream of their own: the link bits stay the paper's draws.
        self.modem_rng = np.random.default_rng([seed, uav_id, rsrp.MODEM_STREAM])
        if "modem" in st:
            self.modem_rng.bit_generator.state = st["modem"]
        self.modem_bias_db = rsrp.uav_bias_db(modem, seed, uav_id) if modem is not None else 0.0
        self._trainer = trainer

    def _open_log(self, data_dir: str | Path, modem: rsrp.RsrpSpec | None) -> DataLog:
        identity = dict(self._base_identity)
        if modem is not None:  # a link log's identity is the paper's, unchanged
            identity["modem"] = asdict(modem)
        return DataLog(data_dir, identity, modem.cells if modem is not None else 0)

    def use_modem(
        self, modem: rsrp.RsrpSpec | None, holdout_modem: rsrp.RsrpSpec | None = None
    ) -> None:
        """Measure in this mode from now on: a UAV learns its mode from its first round's spec.

        A log that already holds rows of another mode is refused (its rows have no reports, or
        reports of another modem): the UAV needs an empty data folder for a run in a new mode.
        The held-out log's report (`holdout_modem`, the modem itself in the RSRP mode) likewise.
        """
        holdout_modem = modem or holdout_modem
        if holdout_modem != self.holdout_modem:
            held = Path(self.log.folder) / HOLDOUT_DIR
            if self._holdout is not None and len(self._holdout.log) or _has_rows(held):
                raise DataLogError(
                    f"{held} holds held-out rows of another report than this run's "
                    f"(holdout-report): give this UAV an empty --data-dir"
                )
            self.holdout_modem = holdout_modem
            self._holdout = None
        if modem == self.modem:
            return
        if len(self.log):
            have = "link" if self.modem is None else f"rsrp {self.modem}"
            want = "link" if modem is None else f"rsrp {modem}"
            raise DataLogError(
                f"{self.log.folder} holds {have} measurements, this run measures {want}: "
                "give this UAV an empty --data-dir (or delete the folder to start over)"
            )
        self.modem = modem
        self.log = self._open_log(self.log.folder, modem)
        self._identity = self.log.identity
        self._holdout = None
        self.modem_bias_db = rsrp.uav_bias_db(modem, self.seed, self.uav_id) if modem else 0.0

    @property
    def trainer(self) -> Trainer:
        """The local trainer, created (torch imported) on first use."""
        if self._trainer is None:
            from uavfl.client.trainer import Trainer

            self._trainer = Trainer()
        return self._trainer

    @property
    def holdout(self) -> Holdout:
        """The held-out log (client/holdout.py), opened on first use."""
        if self._holdout is None:
            self._holdout = Holdout(
                self.scn,
                self.log.folder,
                self._identity,
                self.seed,
                self.uav_id,
                self.holdout_modem,
                between=self.modem is not None,
            )
        return self._holdout

    def measure(self, n: int, server_round: int | None = None, holdout_every: int = 0) -> int:
        """Fly n more measurement steps and append them to the log.

        With `server_round`, measuring is idempotent per round: a round that is sent again
        (the federation resumed after a crash mid-round) reuses the measurements this UAV
        already committed for it, so no row is lost or duplicated.

        With `holdout_every` = k > 0, every k-th position of the flight is also reported a
        second time into the held-out log (client/holdout.py). The training rows and their
        fading stream are the same as with k = 0. The held-out rows are committed first: a
        crash between the two commits replays the round's flight (its state is committed with
        the training rows), and the held-out log skips the round it already holds.
        """
        if n <= 0:
            return 0
        if server_round is not None and self.log.state.get("measured_round") == server_round:
            return 0
        xy = self.flight.fly(n)
        labels = sample_labels(self.scn, xy, self.fading)
        report = None
        if self.modem is not None:
            report = rsrp.log_columns(self.scn, xy, self.modem, self.modem_rng, self.modem_bias_db)
        if holdout_every > 0:
            self.holdout.record(xy, len(self.log), holdout_every, server_round)
        extra = self._rng_state()
        if server_round is not None:
            extra["measured_round"] = server_round
            # the mini-batch stream as this round's training starts (see train_round)
            extra["round_sampler"] = extra["sampler"]
        self.log.append(xy, labels, extra, report)
        return n

    def targets(self) -> np.ndarray | None:
        """The RSRP mode's soft outage targets of every logged row (None in the link mode): each
        report's outage at the tail fraction this UAV's own link bits match locally. O(rows) a
        round (the match pools the whole log: 35 ms at 10^5 rows), beside O(H x batch) steps."""
        if self.modem is None:
            return None
        return tail_match.targets(
            self.scn.width_m,
            self.scn.length_m,
            self.log.xy,
            self.log.labels,
            self.log.report_outage,
        )

    def _rng_state(self) -> dict[str, Any]:
        out = {
            "flight": self.flight.state(),
            "fading": self.fading.bit_generator.state,
            "sampler": self.sampler.bit_generator.state,
        }
        if self.modem is not None:
            out["modem"] = self.modem_rng.bit_generator.state
        return out

    def train_round(
        self,
        spec: ModelSpec,
        weights: dict[str, np.ndarray],
        cfg: TrainConfig,
        new_measurements: int,
        server_round: int | None = None,
        holdout_every: int = 0,
    ) -> RoundResult:
        """Algorithm 1, UAV side: collect new data, set theta, run H steps on F_u.

        The cost is O(new measurements + H x batch): the log is appended in place and the
        trainer draws its mini-batches from views of it.
        """
        held = rsrp.holdout_modem_of(spec)
        if spec.measurement == "link" and held is not None and not rsrp.world_allows(self.scn):
            held = None  # no closed form here (Rician): the held-out log reports bits only
        self.use_modem(rsrp.modem_of(spec), held)
        added = self.measure(new_measurements, server_round, holdout_every)
        start = self.log.state.get("round_sampler")
        if (
            server_round is not None
            and start
            and self.log.state.get("measured_round") == server_round
        ):
            # A round sent again (its reply lost in a crash after this UAV had trained it)
            # trains on the same mini-batches as the first time, not on the stream after them.
            self.sampler.bit_generator.state = start
        if len(self.log) == 0:
            raise RuntimeError("no measurements yet: measurements-per-round must be > 0")
        new_w, loss = self.trainer.train(
            spec, weights, self.log.xy, self.log.labels, cfg, self.sampler, self.targets()
        )
        # Persist the sampler too, so a restarted UAV continues the same random stream.
        self.log.append(np.empty((0, 2)), np.empty(0), self._rng_state())
        return RoundResult(new_w, len(self.log), loss, added)
