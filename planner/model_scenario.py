"""Which scenario a service plans over when none is given: the one its model file names.

A model file's metadata names the scenario it was trained on (name and sha256). `uavfl serve`
without `--scenario` plans over that scenario when it is an embedded one (common/scenarios),
found by name and checked by sha256; it refuses at start-up a model whose scenario it cannot
resolve, rather than start and refuse the model in /healthz for ever.
"""

from __future__ import annotations

from pathlib import Path

from uavfl.common.errors import ModelFileError, ScenarioError
from uavfl.common.modelfile import MAX_FILE_BYTES, decode_model
from uavfl.common.scenario import EMBEDDED, Scenario, load_scenario
from uavfl.planner.model_store import resolve_target


def model_scenario(source: str | Path) -> tuple[str, str] | None:
    """(name, sha256) of the scenario the model file at `source` was trained on; None when
    there is no readable model file there (the store says why when it polls)."""
    target = resolve_target(source)
    try:
        if target.stat().st_size > MAX_FILE_BYTES:
            return None
        _, meta = decode_model(target.read_bytes(), str(target))
    except (OSError, ModelFileError):
        return None
    return meta.scenario_name, meta.scenario_sha256


def embedded_scenario(name: str, sha256: str) -> Scenario | None:
    """The embedded scenario (common/scenarios) with this sha256: the one named `name` first,
    then the others; None when none is (a user's file, or one changed since)."""
    for n in sorted(EMBEDDED, key=lambda n: n != name):
        try:
            scn = load_scenario(n)
        except ScenarioError:
            continue
        if scn.sha256 == sha256:
            return scn
    return None


def service_scenario(scenario: str, source: str | Path) -> Scenario:
    """The scenario a service plans over: `scenario` when given (a name or a TOML file); ''
    the model's own when the model file at `source` names an embedded one, else the default
    (paper-18). ScenarioError for a bad `scenario`."""
    if scenario:
        return load_scenario(scenario)
    named = model_scenario(source)
    own = embedded_scenario(*named) if named else None
    return own if own is not None else load_scenario(None)
