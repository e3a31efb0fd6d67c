"""The paper's experiments, one command each: ``sb3-cher experiment NAME [options]``.

- ``table1``: every Table 1 algorithm trained for S seeds and tested on the same episodes
  (:mod:`sb3_cher.experiments.table1`);
- ``fig3``: their learning curves (:mod:`sb3_cher.experiments.fig3`);
- ``fig4``: robustness of a trained policy to start/target pairs and base mass
  (:mod:`sb3_cher.experiments.fig4`);
- ``penalty_sweep``: CHER-P's cost-accuracy front over lambda_p, from ``table1`` runs' results
  (:mod:`sb3_cher.experiments.penalty_sweep`);
- ``tracking``: the spinning-target tracking experiment (:mod:`sb3_cher.experiments.tracking`).

Each experiment is a module with ``main(argv) -> int``; ``experiment_main`` dispatches by name.
"""

from __future__ import annotations

import importlib
from collections.abc import Sequence

#: Experiment name -> module with ``main(argv: list[str]) -> int``.
EXPERIMENTS: dict[str, str] = {
    "table1": "sb3_cher.experiments.table1",
    "fig3": "sb3_cher.experiments.fig3",
    "fig4": "sb3_cher.experiments.fig4",
    "penalty_sweep": "sb3_cher.experiments.penalty_sweep",
    "tracking": "sb3_cher.experiments.tracking",
}


def experiment_main(argv: Sequence[str]) -> int:
    """Run ``sb3-cher experiment NAME [options]``; ``NAME --help`` lists an experiment's options.

    :raises ValueError: for a missing or unknown experiment name (the message lists the valid ones),
        or an experiment whose module is not part of this build.
    """
    argv = list(argv)
    if not argv or argv[0] in ("-h", "--help"):
        print(__doc__)
        print("usage: sb3-cher experiment {" + ",".join(EXPERIMENTS) + "} [options]")
        return 0 if argv else 2
    name, rest = argv[0], argv[1:]
    if name not in EXPERIMENTS:
        raise ValueError(f"unknown experiment {name!r}; valid experiments: {', '.join(EXPERIMENTS)}")
    try:
        module = importlib.import_module(EXPERIMENTS[name])
    except ModuleNotFoundError as err:
        if err.name != EXPERIMENTS[name]:
            raise
        raise ValueError(
            f"experiment {name!r} is not available in this build ({EXPERIMENTS[name]} is missing)"
        ) from err
    return int(module.main(rest) or 0)


__all__ = ["EXPERIMENTS", "experiment_main"]
