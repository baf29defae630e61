"""The GBS side as a Flower ServerApp: FedAvg (m_u / M) or FedAdam/FedYogi, a model file a round.

The round loop (server/rounds.py, `RoundLoop`) pushes and pulls messages itself
(server/exchange.py, polled every 50-500 ms) instead of Strategy.start(), whose
Grid.send_and_receive sleeps a fixed 3 s between pulls; aggregation is Flower's own
FedAvg.aggregate_train (weighted by the "num-examples" metric; FedAdam / FedYogi step from that
mean, see `make_strategy`). Weights travel as one flat vector (common/packing.py). After each
aggregation an evaluate step on the UAVs' held-out measurements gives the round's model its
calibrated bound (server/calibrate.py).
"""

from __future__ import annotations

import sys
from pathlib import Path

from flwr.app import Context
from flwr.serverapp import Grid, ServerApp
from flwr.serverapp.strategy import FedAdam, FedAvg, FedYogi

from uavfl.common.processes import die_with_parent
from uavfl.common.runconfig import RunSettings
from uavfl.server.flower_pull import bound_reply_pulls, reply_pull_limit_s
from uavfl.server.rounds import RoundLoop

app = ServerApp()


def make_strategy(rs: RunSettings) -> FedAvg:
    """Flower's FedAvg, or its FedAdam / FedYogi (run-config `strategy`, `server-lr`).

    Each samples the round's UAVs (fraction-train of the connected nodes, at least min-uavs)
    and takes the mean of their updates weighted by m_u over the sampled UAVs; FedAdam and
    FedYogi then step from the round's global model along that mean's difference with Adam /
    Yogi moments (Reddi et al. 2021, Flower's defaults for beta_1, beta_2 and tau). Their
    moments live in this process: a resumed run starts them afresh.
    """
    frac, least = rs.fraction_train, rs.min_uavs
    adaptive = {"fedadam": FedAdam, "fedyogi": FedYogi}.get(rs.strategy)
    if adaptive is not None:
        return adaptive(
            fraction_train=frac,
            min_train_nodes=least,
            min_available_nodes=least,
            eta=rs.server_lr,
            eta_l=rs.learning_rate,
        )
    return FedAvg(fraction_train=frac, min_train_nodes=least, min_available_nodes=least)


@app.main()
def main(grid: Grid, context: Context) -> None:
    """Algorithm 1, GBS side, for num-server-rounds rounds (continuing a resumed run): the
    round loop of server/rounds.py, whose docstring says which file is written when."""
    rs = RunSettings.from_mapping(context.run_config)
    bound_reply_pulls(reply_pull_limit_s(rs.round_timeout))  # a UAV killed mid-upload
    if Path(sys.argv[0]).name == "flwr-serverapp":
        # Its own process, started by the SuperExec: stop with it. Without this it outlived a
        # SIGKILLed launcher by ~5 s, retrying calls to the SuperLink that went down with it.
        die_with_parent()
    RoundLoop(grid, rs, make_strategy(rs)).run()
