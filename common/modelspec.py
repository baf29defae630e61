"""What rebuilds the outage model's network (area normalisation, input encoding), without torch.

Kept apart from common/model.py so that what only reads or validates a spec (the run config, the
`uavfl` command line) does not import torch: ~1.4 s before `uavfl demo` or `uavfl train` could
start anything.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

ENCODINGS = ("none", "fourier")
# What a UAV learns from: the paper's link bit (one fading draw), or its modem's RSRP report
# (common/rsrp.py). The network is the same; the mode says what its targets were and which
# confidence bound the model file carries.
MEASUREMENTS = ("link", "rsrp")


RSRP_FIELDS = ("rsrp_cells", "rsrp_error_db", "rsrp_bias_db", "rsrp_floor_dbm")


@dataclass(frozen=True)
class ModelSpec:
    """What is needed to rebuild the network: area normalisation and input encoding."""

    width_m: float = 10_000.0
    length_m: float = 10_000.0
    encoding: str = "fourier"
    fourier_features: int = 64
    fourier_scale: float = 1.5
    encoding_seed: int = 0
    measurement: str = "link"
    # the modem's report (common/rsrp.py RsrpSpec); read only in the rsrp mode
    rsrp_cells: int = 8
    rsrp_error_db: float = 1.0
    rsrp_bias_db: float = 3.0
    rsrp_floor_dbm: float = -140.0
    # what the held-out log reports in the link mode: "rsrp" (the modem's report beside the
    # second link bit: the conformal bound, common/conformal.py) or "link" (bits only: the
    # kernel bound, common/calibration.py); the RSRP mode's held-out log always reports RSRP
    holdout_report: str = "link"

    def __post_init__(self) -> None:
        if self.holdout_report not in MEASUREMENTS:
            raise ValueError(f"holdout_report must be one of {MEASUREMENTS}")
        if self.measurement not in MEASUREMENTS:
            raise ValueError(f"measurement must be one of {MEASUREMENTS}, got {self.measurement!r}")
        if self.encoding not in ENCODINGS:
            raise ValueError(f"encoding must be one of {ENCODINGS}, got {self.encoding!r}")
        if self.encoding == "fourier" and not (1 <= self.fourier_features <= 4096):
            raise ValueError("fourier_features must be in [1, 4096]")

    def to_dict(self) -> dict[str, float | int | str]:
        """The spec's fields; a link-mode spec whose held-out log reports bits leaves out the rsrp
        ones (it never reads them), so its dict, model files and function digest are exactly
        those of before the mode."""
        out = asdict(self)
        if self.measurement == "link":
            out.pop("measurement")
            if self.holdout_report == "link":
                for k in ("holdout_report", *RSRP_FIELDS):
                    out.pop(k)
        else:
            out.pop("holdout_report")
        return out

    @property
    def input_dim(self) -> int:
        return 2 if self.encoding == "none" else 2 * self.fourier_features
