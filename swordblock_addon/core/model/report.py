"""The training report beside a model: loss curves (PNG) and the final figures (JSON).

For ``MODEL.onnx`` it writes ``MODEL.report.json`` and ``MODEL.loss.png`` (atomically), so an
animator sees whether training went well without reading a console.
"""

import json
import os

import numpy as np

from ..files import save_figure, write_text


def report_paths(model_path):
    """{'report_json': ..., 'report_png': ...} for a model file."""
    stem = os.path.splitext(os.fspath(model_path))[0]
    return {"report_json": stem + ".report.json", "report_png": stem + ".loss.png"}


def group_errors(errors, y_std, groups):
    """Per output group: normalised MSE and RMS error in the data's units (metres for
    positions) of ``errors`` (N, out) in normalised space."""
    errors = np.asarray(errors, np.float64)
    raw = errors * np.asarray(y_std, np.float64)
    out = {}
    for name, start, stop in groups:
        out[name] = {"mse": float(np.mean(errors[:, start:stop] ** 2)),
                     "rms": float(np.sqrt(np.mean(raw[:, start:stop] ** 2)))}
    return out


def write_report(model_path, history, figures):
    """Write the loss curves and the figures; return ``report_paths(model_path)``."""
    import matplotlib
    matplotlib.use("Agg")
    from matplotlib.figure import Figure

    paths = report_paths(model_path)
    epochs = [h["epoch"] for h in history]
    fig = Figure(figsize=(6.4, 4.0), dpi=100)
    ax = fig.add_subplot()
    marker = "o" if len(epochs) < 3 else None   # a line of one point draws nothing
    ax.plot(epochs, [h["train_loss"] for h in history], marker=marker,
            label="training (with dropout)")
    ax.plot(epochs, [h["val_loss"] for h in history], marker=marker, label="validation")
    mean = figures.get("mean_predictor_val_loss")
    if mean:
        ax.axhline(mean, color="grey", linestyle=":", label="predicting the mean")
    best = figures.get("best_epoch")
    if best:
        ax.axvline(best, color="green", linestyle="--", linewidth=0.8, label=f"best epoch {best}")
    ax.set_yscale("log")
    ax.set_xlabel("epoch")
    ax.set_ylabel("MSE (normalised)")
    title = f"{figures.get('arch', '')} network"
    if figures.get("cancelled"):
        title += " (cancelled)"
    ax.set_title(title)
    ax.legend()
    fig.tight_layout()
    save_figure(fig, paths["report_png"])
    write_text(paths["report_json"], json.dumps({"figures": figures, "history": history},
                                                indent=1, default=str))
    return paths
