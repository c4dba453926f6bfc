"""Where a training run starts: the default for small data is to fine-tune the bundled model.

The bundled model is pretrained on the generated session (15 minutes of strikes from all
around the frontal circle). Minutes of a user's mocap hold a few dozen strikes: trained on
alone they give a model that blocks only those (``train.small_data_message``). So when the
dataset is small and on the canonical skeleton (the bundled model's layout), ``train``
starts from the bundled model with ``FINE_TUNE``'s settings: a lower learning rate, fewer
epochs, more dropout, and as many rows of a generated session as recorded ones each epoch,
so that the user's style comes in without losing the blocking of the directions the user's
data lacks. Dropout is higher than training's default (0.2 against 0.05): small data is
fitted closely, and the dropout keeps the rollouts steadier. The bundled model's input and
output statistics stay (the network keeps the function it was pretrained to). Augmentation
(``train --augment``) is not part of it.
"""

import dataclasses
import os

from .train import TrainConfig, small_data_message

FINE_TUNE = {"lr": 5e-4, "epochs": 12, "patience": 4, "mix_share": 1.0, "dropout": 0.2}
SCRATCH = "none"     # ``train --init none``: start from random weights


def bundled_problem(layout, config):
    """Why a dataset of ``layout`` and a run of ``config`` cannot fine-tune the bundled
    model (str), or None."""
    from .file import Model, bundled_model_path
    model = Model.load(bundled_model_path())
    problem = model.layout.mismatch(layout, "the bundled model", "the dataset")
    if problem:
        return f"the dataset is not on the canonical skeleton ({problem})"
    if (config.arch, config.hidden or model.hidden, config.sets or model.sets,
            config.levels or model.levels) != (model.arch, model.hidden, model.sets,
                                               model.levels):
        return (f"the bundled model is a {model.arch} network of sets {model.sets}, levels "
                f"{model.levels}, hidden {model.hidden}, not the one asked for")
    return None


def start(dataset, config, *, auto=True):
    """``(config, note)``: the settings the run uses and a sentence saying what it starts
    from and why. ``auto``: fine-tune the bundled model when the dataset is small and on the
    canonical skeleton and ``config`` names no ``init``; the fine-tuning settings replace the
    ones left at their defaults."""
    from .file import bundled_model_path
    small = small_data_message(len(dataset), float(dataset.layout.fps)) is not None
    if config.init:
        return config, f"fine-tuning {os.path.basename(config.init)}"
    if not (auto and small):
        return config, "training from scratch"
    problem = bundled_problem(dataset.layout, config)
    if problem:
        return config, ("training from scratch: the dataset is small, but the bundled model "
                        f"cannot be fine-tuned: {problem}")
    default = TrainConfig()
    tuned = {k: v for k, v in FINE_TUNE.items() if getattr(config, k) == getattr(default, k)}
    config = dataclasses.replace(config, init=bundled_model_path(), **tuned)
    return config, ("fine-tuning the bundled model (pretrained on the generated session) "
                    "because the dataset is small; train --init none to train from scratch")
