from . import sim as sim
from ._delan import __version__ as __version__
from ._delan import (
    Dataset as Dataset,
    Model as Model,
    Predictor as Predictor,
    load as load,
    model_kinds as model_kinds,
    online_options as online_options,
    priors as priors,
    train_options as train_options,
)

from typing import Any, Callable, Optional

def train(
    dataset: Dataset,
    callback: Optional[Callable[[int, dict[str, Any]], Optional[bool]]] = None,
    callback_every: int = 1,
    **options: Any,
) -> Model:
    """Trains as `delan train`, its options as keyword arguments (`train_options()`)."""

def online(**options: Any) -> dict[str, Any]:
    """Runs `delan online`, its options as keyword arguments; the `--json` report."""
