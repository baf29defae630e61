"""The `uavfl train` / `submit` / `demo` flags: one per run-config key, and how they merge.

Defaults come from the run config's one table (common/runconfig.py `RunSettings`); a flag
overrides `--config FILE`, which overrides the table (common/options.py does the merging).
"""

from __future__ import annotations

import argparse

from uavfl.common.options import Option, add_config_flag, add_options, build, merged
from uavfl.common.runconfig import RunSettings

# The run-config keys `uavfl train`, `submit` and `demo` expose as flags (defaults: the table).
TRAIN_OPTIONS: tuple[Option, ...] = (
    Option("num-uavs", "--uavs", "number of UAVs U (one process each)", "U"),
    Option("num-server-rounds", "--rounds", "federated rounds R", "R"),
    Option("local-steps", "--local-steps", "local SGD steps H per round", "H"),
    Option("min-uavs", "--min-uavs", "rounds go on while at least this many UAVs answer", "N"),
    Option(
        "fraction-train",
        "--fraction-train",
        "fraction of the connected UAVs sampled each round (at least min-uavs)",
        "F",
    ),
    Option("batch-size", "--batch-size", "mini-batch size", "N"),
    Option("learning-rate", "--lr", "learning rate (first round)", "LR"),
    Option("lr-schedule", "--lr-schedule", "constant | cosine (down to --lr-final)", "NAME"),
    Option("lr-final", "--lr-final", "last-round learning rate of the cosine schedule", "LR"),
    Option("optimizer", "--optimizer", "sgd (the paper's) | momentum | adam", "NAME"),
    Option("momentum", "--momentum", "momentum of the momentum optimizer", "BETA"),
    Option(
        "strategy",
        "--strategy",
        "server aggregation: fedavg (the paper's) | fedadam | fedyogi (Flower's, on FedAvg's "
        "m_u-weighted mean)",
        "NAME",
    ),
    Option("server-lr", "--server-lr", "server learning rate of fedadam / fedyogi", "ETA"),
    Option("encoding", "--encoding", "input encoding: none (the paper's) | fourier", "NAME"),
    Option("fourier-features", "--fourier-features", "number of Fourier frequencies", "N"),
    Option("fourier-scale", "--fourier-scale", "std of the Fourier frequencies (per area/2)", "S"),
    Option("measurements-per-round", "--measurements", "new measurements per UAV per round", "N"),
    Option(
        "measurement",
        "--measurement",
        "what a UAV learns from: link (the paper's link bit, one fading draw) | rsrp (its "
        "modem's RSRP report of the strongest cells, TS 36.133 accuracy; common/rsrp.py)",
        "MODE",
    ),
    Option("rsrp-cells", "--rsrp-cells", "rsrp mode: cells per report K (LTE: 8)", "K"),
    Option(
        "rsrp-error-db",
        "--rsrp-error-db",
        "rsrp mode: per-measurement RSRP error sigma, dB (relative accuracy +/-2 dB as 2 sigma)",
        "DB",
    ),
    Option(
        "rsrp-bias-db",
        "--rsrp-bias-db",
        "rsrp mode: per-UAV RSRP offset sigma, dB (absolute accuracy +/-6 dB as 2 sigma)",
        "DB",
    ),
    Option(
        "holdout-report",
        "--holdout-report",
        "link mode: what the held-out log reports beside its second link bit: rsrp (the "
        "modem's report: a conformal bound that holds point by point) | link (bits only: the "
        "kernel bound); the rsrp mode's held-out log always reports RSRP",
        "MODE",
    ),
    Option(
        "rsrp-fourier-features",
        "--rsrp-fourier-features",
        "rsrp mode: Fourier frequencies of its encoding (its targets carry ~10x less noise than "
        "a link bit, so a finer map pays; the link mode uses --fourier-features)",
        "N",
    ),
    Option(
        "rsrp-fourier-scale",
        "--rsrp-fourier-scale",
        "rsrp mode: std of its Fourier frequencies (per area/2)",
        "S",
    ),
    Option(
        "rsrp-floor-dbm",
        "--rsrp-floor-dbm",
        "rsrp mode: lowest reported RSRP, dBm (cells below are not reported; LTE: -140)",
        "DBM",
    ),
    Option("seed", "--seed", "seed of model init, flights and fading", "N"),
    Option(
        "scenario",
        "--scenario",
        "embedded scenario (paper-18, uma-av-18, city-18) or TOML file ('' = paper-18)",
        "NAME|FILE",
    ),
    Option("out-dir", "--out", "output folder (must not hold a run yet)", "DIR"),
    Option("save-every", "--save-every", "keep a model file every k rounds (latest always)", "K"),
    Option("eval-grid", "--eval-grid", "ground-truth grid n (n x n points) for the MAE", "N"),
    Option("eval-draws", "--eval-draws", "Monte Carlo draws per ground-truth point", "N"),
    Option(
        "round-timeout",
        "--round-timeout",
        "seconds to wait for the UAVs per round (the first round also waits node-wait-timeout "
        "more, while the UAVs' apps load)",
        "S",
    ),
    Option("node-wait-timeout", "--node-wait-timeout", "seconds to wait for the UAVs to join", "S"),
    Option(
        "holdout-every",
        "--holdout-every",
        "every k-th measurement position is also reported a second time, held out for the "
        "calibrated bound (0: none, the paper)",
        "K",
    ),
    Option(
        "calibrate-every",
        "--calibrate-every",
        "with held-out data: calibrate every k-th round's model and the last one's (0: the "
        "last round's only; the other model files carry no calibration)",
        "K",
    ),
    Option("calibration-cell", "--calibration-cell", "calibration anchor grid cell (m)", "M"),
    Option(
        "calibration-bandwidth",
        "--calibration-bandwidth",
        "kernel bandwidth of the calibration sums (m)",
        "M",
    ),
    Option(
        "ray-address",
        "--ray-address",
        "--engine simulation only: run the UAVs' ClientApps on an existing Ray cluster, its "
        "head's GCS address HOST:PORT (`ray start --head --port PORT`) or 'auto' (the cluster "
        "`ray start` last started on this machine, or RAY_ADDRESS); '' = a Ray instance of "
        "the run's own",
        "ADDR",
    ),
)
APP_CONFIG_TABLE = ("tool", "flwr", "app", "config")


def add_training_options(parser: argparse.ArgumentParser) -> None:
    """`--config FILE` plus one flag per run-config key."""
    add_config_flag(parser, "run-config keys (as in [tool.flwr.app.config])")
    add_options(parser, TRAIN_OPTIONS, RunSettings())


def settings_from_args(args: argparse.Namespace, base: RunSettings | None = None) -> RunSettings:
    """defaults (or `base`) < --config file < flags; errors name the key."""
    current = base or RunSettings()
    values = merged(current, TRAIN_OPTIONS, args, APP_CONFIG_TABLE)
    if "num_uavs" in values and "min_uavs" not in values:
        # Fewer UAVs than the default minimum: the minimum follows (asked for, it is checked).
        values["min_uavs"] = min(current.min_uavs, values["num_uavs"])
    return build(current, values)
