"""Everything the study's report shows, in one record (study/report.py renders it)."""

from __future__ import annotations

from dataclasses import dataclass

from uavfl.common.scenario import Scenario
from uavfl.study.config import StudyConfig
from uavfl.study.safety import Fig5Path, SafetyStudy
from uavfl.study.tradeoff import Tradeoff
from uavfl.study.training import Comparison, Curve


@dataclass
class StudyResults:
    """Everything the report shows, as the study computed it."""

    cfg: StudyConfig
    scn: Scenario
    main_curve: Curve
    sweeps: dict[str, dict[int, Curve]]
    comparison: Comparison
    fig5: list[Fig5Path]
    safety: SafetyStudy
    figs: dict[str, str]
    elapsed_s: float
    n_areas: int
    tradeoff: Tradeoff | None = None
    calibration_source: str = ""
    yardstick_floor: float = float("nan")  # the truth's own cross-entropy
    load: str = ""  # load average when the run ended (the wall times depend on it)
