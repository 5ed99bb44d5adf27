"""Motion predictors (torch lives here): CV, CTRV, the LSTM baseline and PCMP behind one interface.

    import predictors
    p = predictors.make("pcmp")                      # or "cv", "ctrv", "lstm", "pcmp_curriculum", ...
    log = p.fit(train, val, epochs=50, checkpoint_dir="runs/pcmp")   # train, val: predictors.Samples
    future = p.predict(history, context)             # (B, 10, F), (B, C) -> (B, 60, 4), world frame
    poses, controls = p.predict_with_controls(history, context)       # PCMP's intent: steering, accel
    p.save("runs/pcmp/model"); q = predictors.load("runs/pcmp/model")

`predictors.register(name, factory)` adds a predictor the harness can `make` by name.
"""

from predictors.base import (
    DT,
    HISTORY_LEN,
    HORIZON,
    BasePredictor,
    CheckpointExistsError,
    CheckpointFileError,
    CheckpointMismatchError,
    Predictor,
    Samples,
    TrainLog,
)
from predictors.registry import available, load, make, register, unregister

__all__ = [
    "DT",
    "HISTORY_LEN",
    "HORIZON",
    "BasePredictor",
    "CheckpointExistsError",
    "CheckpointFileError",
    "CheckpointMismatchError",
    "Predictor",
    "Samples",
    "TrainLog",
    "available",
    "load",
    "make",
    "register",
    "unregister",
]
