"""Where a training run starts: the default for small data is to fine-tune the bundled model.

The bundled model is pretrained on the generated session (15 minutes of strikes from all
around the frontal circle). Minutes of a user's mocap hold a few dozen strikes: trained on
alone they give a model that blocks only those (``train.small_data_message``). So when the
dataset is small and on the canonical skeleton (the bundled model's layout), ``train``
starts from the bundled model with ``FINE_TUNE``'s settings: a lower learning rate, fewer
epochs, and as many rows of a generated session as recorded ones each epoch, so the user's
style comes in without losing the blocking of the directions the user's data lacks (measured
on generated data: without them the fine-tuned model fitted the user's held-out rows worse
and shook more; with twice as many it blocked fewer strikes). Augmentation (``train
--augment``) is not part of it: there it blocked no more strikes and shook more.

The bundled model's input and output statistics are the generated session's; a user's
fighter has others (its own size, guard and speeds), so that its features sit several
standard deviations off the bundled model's means and the MSE in those units weighs its
outputs by the wrong scales. Before fine-tuning, ``rebase`` moves the network onto the
statistics of the rows it is fine-tuned on (``training_stats``: the recorded rows and the
generated ones in their share), changing its first and last layers so that it computes
exactly the same function of the raw features.
"""

import dataclasses
import os

import numpy as np

from .train import TrainConfig, small_data_message

FINE_TUNE = {"lr": 5e-4, "epochs": 12, "patience": 4, "mix_share": 1.0}
SCRATCH = "none"     # ``train --init none``: start from random weights


def bundled_problem(layout, config):
    """Why a dataset of ``layout`` and a run of ``config`` cannot fine-tune the bundled
    model (str), or None."""
    from .file import Model, bundled_model_path
    model = Model.load(bundled_model_path())
    problem = model.layout.mismatch(layout, "the bundled model", "the dataset")
    if problem:
        return f"the dataset is not on the canonical skeleton ({problem})"
    if (config.arch, config.hidden or model.hidden, config.sets or model.sets) != (
            model.arch, model.hidden, model.sets):
        return (f"the bundled model is a {model.arch} network of sets {model.sets}, hidden "
                f"{model.hidden}, not the one asked for")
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


def training_stats(parts, layout):
    """``(x_mean, x_std, y_mean, y_std)`` of rows pooled from ``parts`` [(X (N, Din),
    Y (N, Dout), weight per row)], as ``dataset.group_stats`` computes them (per-feature
    means, one std per feature group of ``layout``, floored) but with each part's rows
    weighted: the rows a fine-tuning epoch draws."""
    from ..motion.dataset import STD_FLOOR

    def pooled(arrays, groups):
        w = np.array([wt * len(a) for a, wt in arrays], np.float64)
        w /= w.sum()
        means = np.array([np.asarray(a, np.float64).mean(axis=0) for a, _ in arrays])
        squares = np.array([(np.asarray(a, np.float64) ** 2).mean(axis=0) for a, _ in arrays])
        mean = w @ means
        std = np.sqrt(np.maximum(w @ squares - mean ** 2, 0.0))
        for _, start, stop in groups:
            std[start:stop] = std[start:stop].mean()
        return mean.astype(np.float32), np.maximum(std, STD_FLOOR).astype(np.float32)

    return (pooled([(x, w) for x, _, w in parts], layout.inputs)
            + pooled([(y, w) for _, y, w in parts], layout.outputs))


def rebase(net, x_mean, x_std, y_mean, y_std):
    """Give ``net`` (a network.Network) new input and output statistics without changing its
    function of the raw features: the first layer's weights take the old z-score from the
    new one (``W' = W * s_new / s_old`` per input, ``b' = b + ((m_new - m_old) / s_old) W``)
    and the last layer's give the new z-score of the same output (``W' = W * s_old /
    s_new`` per output, ``b' = (b s_old + m_old - m_new) / s_new``), in every weight set
    (the direction blend's coefficients sum to 1, so a shifted bias blends to the same
    shift). The MLP's direction inputs (cos, sin) are not z-scored and stay as they are."""
    n = net.in_dim
    old = [np.asarray(a, np.float64) for a in (net.x_mean, net.x_std, net.y_mean, net.y_std)]
    new = [np.asarray(a, np.float64) for a in (x_mean, x_std, y_mean, y_std)]
    W, b = net.sets(0)
    w = W[:, :n, :].astype(np.float64)
    b[...] = b + np.einsum("i,kio->ko", (new[0] - old[0]) / old[1], w)
    W[:, :n, :] = w * (new[1] / old[1])[None, :, None]
    W, b = net.sets(len(net.W) - 1)
    W[...] = W.astype(np.float64) * (old[3] / new[3])[None, None, :]
    b[...] = (b.astype(np.float64) * old[3] + old[2] - new[2]) / new[3]
    net.x_mean, net.x_std, net.y_mean, net.y_std = (np.asarray(a, np.float32) for a in new)
    net.sync()
    return net
