from . import sim as sim
from ._delan import __version__ as __version__
from ._delan import (
    Dataset as Dataset,
    Model as Model,
    Predictor as Predictor,
    load as load,
    model_kinds as model_kinds,
    online as online,
    online_options as online_options,
    priors as priors,
    train as train,
    train_options as train_options,
)
