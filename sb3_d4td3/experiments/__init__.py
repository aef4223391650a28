"""The paper's two experiments as commands: ``python -m sb3_d4td3.experiments plot|evaluate ...``.

- Experiment 1: :class:`TestEpisodeCallback` (a test episode every K updates, to a CSV) and :func:`plot_learning_curves`.
- Experiment 2: :func:`evaluate_runs`, saved zoo agents on the same fixed-seed episodes, as the paper's Table 2.

Names load on first use, so that the plot command does not import torch.
"""

from importlib import import_module
from typing import Any

_LAZY = {
    "TestEpisodeCallback": "sb3_d4td3.experiments.callback",
    "plot_learning_curves": "sb3_d4td3.experiments.plot",
    "load_learning_curves": "sb3_d4td3.experiments.plot",
    "evaluate_runs": "sb3_d4td3.experiments.evaluate",
    "find_runs": "sb3_d4td3.experiments.runs",
}

__all__ = list(_LAZY)


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        return getattr(import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'sb3_d4td3.experiments' has no attribute {name!r}")
