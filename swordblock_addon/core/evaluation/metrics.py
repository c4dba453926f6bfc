"""Evaluation figures on plain arrays: how close a model's motion is to the mocap, and how
often the character blocks. No bpy.

Units: positions in metres in, errors out in cm (joints, sword tip) or mm (sword in hand);
angles out in degrees; accelerations in m/s^2. Every figure is a plain float (or a list of
floats, None where a bin is empty), so the dicts are JSON-serialisable.
"""

import dataclasses
import math

import numpy as np

from ..motion.features import (
    decode_output,
    root_frames,
    strike_direction,
    take_features,
    to_root_dirs,
)
from ..motion.skeleton import orthonormal_frame
from .body import CONTACT, Body, strike_outcomes, strike_windows

DIRECTION_BINS = 8  # strike direction bins of 45 degrees, bin k centred at k * 45 degrees


def _mean(values):
    values = np.asarray(values, dtype=np.float64)
    return float(values.mean()) if values.size else None


def distances(pred, true):
    """(...,) Euclidean distances between points (..., 3)."""
    return np.linalg.norm(np.asarray(pred, np.float64) - np.asarray(true, np.float64), axis=-1)


def rotation_angles(pred_rot, true_rot):
    """(...,) angle in radians of the rotation taking ``true_rot`` to ``pred_rot`` (..., 3, 3).

    atan2 of the sine (from the skew part) and cosine (from the trace) of R = P^T T, which
    stays accurate near zero and near pi where arccos of the trace alone does not.
    """
    p = np.asarray(pred_rot, np.float64)[..., :3, :3]
    t = np.asarray(true_rot, np.float64)[..., :3, :3]
    r = np.swapaxes(p, -1, -2) @ t
    cos = (np.trace(r, axis1=-2, axis2=-1) - 1.0) / 2.0
    skew = np.stack([r[..., 2, 1] - r[..., 1, 2], r[..., 0, 2] - r[..., 2, 0],
                     r[..., 1, 0] - r[..., 0, 1]], -1)
    sin = np.linalg.norm(skew, axis=-1) / 2.0
    return np.arctan2(sin, cos)


def axes_angles(pred_x, pred_y, true_x, true_y):
    """(...,) angle in radians between two orientations given as X and Y bone axes (..., 3)."""
    return rotation_angles(orthonormal_frame(pred_x, pred_y), orthonormal_frame(true_x, true_y))


def accelerations(positions, fps):
    """(T-2, ..., 3) second differences of ``positions`` (T, ..., 3) in m/s^2."""
    p = np.asarray(positions, np.float64)
    return (p[2:] - 2.0 * p[1:-1] + p[:-2]) * float(fps) ** 2


def jitter(positions, fps, *, skip=None):
    """Mean joint acceleration magnitude (m/s^2) of a (T, J, 3) motion, over the rows whose
    acceleration (rows t-1, t, t+1) touches no row of ``skip`` ((T,) bool, default none);
    None when no row is left."""
    if len(positions) < 3:
        return None
    acc = np.linalg.norm(accelerations(positions, fps), axis=-1)
    if skip is not None:
        skip = np.asarray(skip, bool)
        acc = acc[~(skip[:-2] | skip[1:-1] | skip[2:])]
    return _mean(acc) if len(acc) else None


def held_rows(positions):
    """(T,) bool: rows of a (T, ...) motion equal, bit for bit, to the row before or after:
    a pose held by repeating it (as Blender holds a clip's last key past its end), not
    recorded motion, whose poses never repeat exactly."""
    p = np.asarray(positions).reshape(len(positions), -1)
    same = np.all(p[1:] == p[:-1], axis=1)
    out = np.zeros(len(p), bool)
    out[1:] |= same
    out[:-1] |= same
    return out


def direction_bins(theta, bins=DIRECTION_BINS):
    """(N,) int bin of each strike direction theta (radians); bin k is centred on k*2pi/bins."""
    width = 2.0 * math.pi / bins
    return (np.floor(np.mod(np.asarray(theta, np.float64) + width / 2, 2 * math.pi) / width)
            .astype(int) % bins)


def block_rates(theta, blocked, stab=None, bins=DIRECTION_BINS):
    """Block rate overall, of the stabs, and of the cuts per direction bin.

    ``stab``: (N,) bool, strikes that are stabs (not binned by direction; default none).
    Returns {"block_rate", "strikes", "block_rate_stab", "stabs", "block_rate_by_direction"
    (list, None for empty bins), "strikes_by_direction", "direction_bin_degrees" (centres)}.
    """
    blocked = np.asarray(blocked, dtype=bool)
    stab = np.zeros(blocked.shape, bool) if stab is None else np.asarray(stab, dtype=bool)
    cut = ~stab
    which = direction_bins(np.asarray(theta)[cut], bins) if blocked.size else np.zeros(0, int)
    counts = np.bincount(which, minlength=bins)
    hits = np.bincount(which, weights=blocked[cut].astype(np.float64), minlength=bins)
    return {
        "block_rate": _mean(blocked),
        "strikes": int(blocked.size),
        "block_rate_stab": _mean(blocked[stab]),
        "stabs": int(stab.sum()),
        "block_rate_by_direction": [float(h / c) if c else None for h, c in zip(hits, counts)],
        "strikes_by_direction": [int(c) for c in counts],
        "direction_bin_degrees": [360.0 * k / bins for k in range(bins)],
    }


def detect_strikes(take, *, near=0.9, stab_offset=0.3):
    """Strikes of a take that carries no strike events, from its attacker tip's motion:
    core/body's ``strike_windows``, each with its direction.

    Returns a list of dicts {"start", "stop" (rows, stop exclusive), "theta" (strike
    direction, radians, where the tip first comes nearer than ``near`` metres to the centre
    joint, or nearest), "stab" (the tip then less than ``stab_offset`` off the forward axis:
    coming straight at the centre)}.
    """
    root = root_frames(take)
    centre = take.joints[:, take.roles["centre"], :3, 3]
    local = to_root_dirs(root, (np.asarray(take.attacker[:, 1], np.float64) - centre)[:, None])[:, 0]
    d = np.linalg.norm(local, axis=-1)
    out = []
    for start, stop in strike_windows(take):
        close = np.flatnonzero(d[start:stop] < near)
        k = start + (close[0] if close.size else int(np.argmin(d[start:stop])))
        out.append({"start": int(start), "stop": int(stop),
                    "theta": float(strike_direction(local[k])),
                    "stab": bool(np.hypot(local[k, 0], local[k, 2]) < stab_offset)})
    return out


def recorded_strikes(take):
    """``detect_strikes``-style dicts of the strikes keyed on a take's attacker, from the
    record its scene or the session generator kept (``take.source["strikes"]``: scene
    frames from each wind-up to the end of its recovery, direction, stab), for the strikes
    that lie inside the take's rows (a recovery may end up to a row past the last:
    resampling can end the rows a fraction of a frame before the scene does): start is the
    last row at or before the wind-up, stop (exclusive) one past the first row at or after
    the recovery's end. None when the take has no record."""
    record = (take.source or {}).get("strikes")
    if record is None:
        return None
    frames = np.asarray(take.frames, np.float64)
    step = float(frames[1] - frames[0]) if len(frames) > 1 else 0.0
    out = []
    for s in record:
        if s["start"] < frames[0] - 1e-6 or s["stop"] > frames[-1] + step + 1e-6:
            continue
        start = int(np.searchsorted(frames, s["start"] + 1e-6, side="right")) - 1
        stop = int(np.searchsorted(frames, s["stop"] - 1e-6, side="left")) + 1
        out.append({"start": max(start, 0), "stop": min(stop, len(frames)),
                    "theta": float(s["theta"]), "stab": bool(s["stab"])})
    return out


def take_strikes(take):
    """The strikes of a take: its keyed record (``recorded_strikes``) where its scene kept
    one, else those found in its attacker's motion (``detect_strikes``)."""
    recorded = recorded_strikes(take)
    return detect_strikes(take) if recorded is None else recorded


def sequence_strikes(sequence, fps, *, row=0):
    """``detect_strikes``-style dicts of a keyed strike sequence [(start s, StrikeSpec)] whose
    time 0 is ``row``: each strike's rows from its wind-up to the end of its recovery, its
    direction and kind from its spec."""
    return [{"start": row + int(math.floor(t * fps)),
             "stop": row + int(math.ceil((t + spec.total) * fps)) + 1,
             "theta": float(spec.theta), "stab": spec.kind == "stab"} for t, spec in sequence]


SUBSTEPS = 10  # strike outcomes are judged at this many samples a frame (fast blades)


def upsample(take, substeps=SUBSTEPS):
    """``take`` with ``substeps`` rows per row, linearly interpolated (joint matrices, both
    sword segments), so that contact and hit tests see blades that cross between frames."""
    T = take.num_frames
    u = np.arange((T - 1) * substeps + 1) / substeps
    i = np.minimum(u.astype(int), T - 2) if T > 1 else np.zeros(len(u), int)
    f = (u - i)

    def lerp(a):
        a = np.asarray(a, np.float64)
        w = f.reshape((-1,) + (1,) * (a.ndim - 1))
        return a[i] * (1.0 - w) + a[np.minimum(i + 1, T - 1)] * w

    return dataclasses.replace(
        take, joints=lerp(take.joints), armature=lerp(take.armature), sword=lerp(take.sword),
        sword_normal=lerp(take.sword_normal), attacker=lerp(take.attacker),
        frames=lerp(take.frames), fps=take.fps * substeps)


def strike_results(take, windows, *, contact=CONTACT, substeps=SUBSTEPS):
    """core/body's ``strike_outcomes`` judged ``substeps`` times a frame: [(blocked,
    contact_row, hit_row)] per window (start, stop) of rows; the rows (floats) are where the
    blades first touch and the tip first enters the body (None when never)."""
    body = Body.for_take(take)
    out = []
    for start, stop in windows:
        start, stop = max(int(start), 0), min(int(stop), take.num_frames)
        fine = upsample(take.slice(start, stop), substeps)
        (blocked, c, h), = strike_outcomes(fine, [(0, fine.num_frames)], contact=contact,
                                           body=body)
        out.append((blocked, None if c is None else start + c / substeps,
                    None if h is None else start + h / substeps))
    return out


def strike_outcomes_for(take, joints, sword, strikes=None, *, contact=CONTACT):
    """Blocked (S,) bool of each strike of a recorded take when the character moves as
    ``joints`` (T, J, 4, 4) / ``sword`` (T, 2, 3) instead (a rollout; same rows): the
    blades met before the attacker tip entered the body volume (``strike_results``).
    ``strikes``: ``detect_strikes`` dicts (default: the take's, ``take_strikes``)."""
    strikes = take_strikes(take) if strikes is None else strikes
    moved = dataclasses.replace(take, joints=np.asarray(joints), sword=np.asarray(sword))
    outcomes = strike_results(moved, [(s["start"], s["stop"]) for s in strikes],
                              contact=contact)
    return np.array([o[0] for o in outcomes], dtype=bool)


def whips(tips, limit):
    """How many frames of a sword tip track (T, 3) move it farther than ``limit`` metres
    (a whip: faster than the recorded motion ever moves it)."""
    step = np.linalg.norm(np.diff(np.asarray(tips, np.float64), axis=0), axis=-1)
    return int(np.sum(step > float(limit)))


def whipped(tips, limit, windows):
    """(S,) bool: whether the sword tip track (T, 3) whips (``whips``) inside each window
    (start, stop) of rows: a failure of that strike, blocked or not."""
    step = np.linalg.norm(np.diff(np.asarray(tips, np.float64), axis=0), axis=-1) > limit
    return np.array([bool(step[max(int(a) - 1, 0):max(int(b) - 1, 0)].any())
                     for a, b in windows], dtype=bool)


# Names of the 8 direction bins (theta = 0: the character's right, counter-clockwise as the
# character sees it, so that 90 degrees is overhead).
DIRECTION_NAMES = ("character's\nright", "up-right", "overhead", "up-left", "character's\nleft",
                   "low left", "low", "low right")
NO_STRIKES = "no strikes"
_COUNT_RING = 1.16   # radius of the count labels: outside the bars (rates are at most 1)


def polar_figure(rates, *, counts=None, title="Block rate by strike direction", labels=None):
    """A matplotlib Figure (no pyplot) of block rates per direction bin as polar bars.

    ``rates``: {label: list of per-bin rates (None = no strikes)}, one bar set per label, or a
    single list (named ``labels``). ``counts``: the strikes per bin, in the same shape (a
    ``block_rates`` dict's ``strikes_by_direction``); each bar is then labelled "blocked/
    strikes", else with its rate. A bin with no strikes is a grey wedge hatched in the set's
    colour, labelled "none" (its legend entry: "no strikes"); a bin with strikes is a pale wedge of the bar's
    colour, so that one with none blocked is an empty pale wedge labelled "0/n". The plot is
    the character's frontal plane seen from behind it: 0 degrees is the character's right,
    90 overhead. Bars reach 1 at the outer ring; the labels lie outside it, the legend below.
    """
    from matplotlib.figure import Figure
    from matplotlib.patches import Patch

    if not isinstance(rates, dict):
        rates = {labels or "block rate": rates}
    if counts is not None and not isinstance(counts, dict):
        if len(rates) != 1:
            raise ValueError("counts must be a dict like rates when it holds several sets")
        counts = {next(iter(rates)): counts}
    counts = counts or {}
    bins = len(next(iter(rates.values())))
    n_sets = len(rates)
    width = 2 * math.pi / bins
    slot = width * 0.86 / n_sets
    any_empty = any(v is None or (counts.get(label) is not None and counts[label][k] == 0)
                    for label, values in rates.items() for k, v in enumerate(values))
    entries = n_sets + any_empty
    columns = min(entries, 3) if n_sets <= 2 else 2
    # inches: the title and subtitle, the disc, the direction names under it, the legend
    top, disc, below = 1.2, 4.6, 0.5 + 0.22 * math.ceil(entries / columns)
    size = (6.4, top + disc + below)
    fig = Figure(figsize=size, dpi=100)
    ax = fig.add_axes(((size[0] - disc) / 2 / size[0], below / size[1], disc / size[0],
                       disc / size[1]), projection="polar")
    fig.suptitle(title, y=1 - 0.12 / size[1], va="top")
    shown = "blocked/strikes" if counts else "the share blocked"
    fig.text(0.5, 1 - 0.55 / size[1], "seen from behind the character; bar: share of its "
             "strikes blocked (rings at 25, 50, 75, 100%);\n"
             f"label: {shown} in each {360 / bins:g}\u00b0 bin (stabs are not binned)",
             ha="center", va="center", fontsize=8.5, color="0.3")
    handles = []
    for i, (label, values) in enumerate(rates.items()):
        colour = f"C{i}"
        n = counts.get(label)
        centres = np.arange(bins) * width + (i - (n_sets - 1) / 2) * slot
        for k, value in enumerate(values):
            empty = value is None or (n is not None and n[k] == 0)
            if empty:
                # grey, hatched in the set's colour; the legend's NO_STRIKES entry is grey
                ax.bar(centres[k], 1.0, width=slot * 0.92, facecolor="0.94", edgecolor=colour,
                       hatch="///", linewidth=0.0, alpha=0.7, gid="no-strikes")
                text, text_colour = "none", colour
            else:   # a pale wedge to 1 (all strikes) under the bar (the blocked share)
                ax.bar(centres[k], 1.0, width=slot * 0.92, color=colour, alpha=0.13,
                       linewidth=0.0, gid="strikes")
                ax.bar(centres[k], value, width=slot * 0.92, color=colour, alpha=0.85,
                       edgecolor=colour, linewidth=1.0, gid="blocked")
                text = (f"{int(round(value * n[k]))}/{n[k]}" if n is not None
                        else f"{value:.0%}")
                text_colour = colour
            ax.text(centres[k], _COUNT_RING, text, ha="center", va="center",
                    fontsize=9 if n_sets == 1 else 7.5, color=text_colour, gid="count")
        handles.append(Patch(facecolor=colour, alpha=0.85, label=label))
    if any_empty:
        handles.append(Patch(facecolor="0.93", edgecolor="0.6", hatch="///", linewidth=0.0,
                             label=NO_STRIKES))
    ax.set_ylim(0, 1.3)
    ax.set_rorigin(-0.12)             # a hole in the middle: short bars stay visible
    ax.set_yticks([0.25, 0.5, 0.75, 1.0])
    ax.set_yticklabels([])            # the rings' values are in the subtitle, off the bars
    ax.yaxis.grid(True, color="0.8", linewidth=0.7)
    ax.set_xticks(np.arange(bins) * width)
    ax.set_xticklabels(DIRECTION_NAMES if bins == len(DIRECTION_NAMES)
                       else [f"{360 * k / bins:g}\u00b0" for k in range(bins)], fontsize=9)
    ax.tick_params(axis="x", pad=7)
    ax.xaxis.grid(False)
    for edge in (np.arange(bins) + 0.5) * width:   # bin boundaries, between the bars
        ax.plot([edge, edge], [0, 1.0], color="0.85", linewidth=0.7, zorder=0)
    ax.spines["polar"].set_color("0.75")
    ax.spines["inner"].set_color("0.6")
    fig.legend(handles=handles, loc="lower center", bbox_to_anchor=(0.5, 0.04 / size[1]),
               ncol=columns, fontsize=8.5, frameon=False)
    return fig


def polar_plot(rates, path, *, counts=None, title="Block rate by strike direction",
               labels=None):
    """Write ``polar_figure(rates, counts=..., ...)`` to ``path`` (PNG, atomically)."""
    from ..files import save_figure

    save_figure(polar_figure(rates, counts=counts, title=title, labels=labels), path)


def summary(values, scale=1.0):
    """{"mean", "p95", "max"} of an array of errors times ``scale`` (None when empty)."""
    v = np.asarray(values, dtype=np.float64).ravel() * scale
    if not v.size:
        return {"mean": None, "p95": None, "max": None}
    return {"mean": float(v.mean()), "p95": float(np.percentile(v, 95)), "max": float(v.max())}


def predict(predictor, X, direction, thrust, batch=4096):
    """``predictor.predict`` over (N, Din) in batches; (N, Dout) float64."""
    out = [np.asarray(predictor.predict(X[i:i + batch], direction[i:i + batch],
                                        thrust[i:i + batch]), np.float64)
           for i in range(0, len(X), batch)]
    return np.concatenate(out) if out else np.zeros((0, predictor.layout.out_dim))


def output_errors(layout, pred, true):
    """Per-example errors between output vectors (N, Dout): joint_pos_m (N, J), joint_angle_rad
    (N, J), sword_tip_m (N,)."""
    p, t = decode_output(layout, pred), decode_output(layout, true)
    return {"joint_pos_m": distances(p["pos"], t["pos"]),
            "joint_angle_rad": axes_angles(p["x_axis"], p["y_axis"], t["x_axis"], t["y_axis"]),
            "sword_tip_m": distances(p["sword_tip"], t["sword_tip"])}


def one_step_errors(predictor, take):
    """Errors of predicting row t+1 from the true row t over every example of ``take``
    (see ``output_errors``), and ``raw_sword_in_hand_m`` (N,): how far the network's own
    sword hilt (predicted tip minus the blade along the predicted direction) is from its
    predicted hand's grip point, before the controller puts the hilt back in the hand."""
    X, Y, direction, thrust, rows = take_features(take)
    pred = predict(predictor, X, direction, thrust)
    out = output_errors(predictor.layout, pred, Y)
    hand = take.roles["hand"]
    offset = grip_offset(take.joints[rows[0]], take.sword[rows[0]], hand, rigid=True)
    length = float(np.linalg.norm(take.sword[rows[0], 1] - take.sword[rows[0], 0]))
    d = decode_output(predictor.layout, pred)
    hilt = d["sword_tip"] - length * d["sword_dir"] / np.maximum(
        np.linalg.norm(d["sword_dir"], axis=-1, keepdims=True), 1e-12)
    grip = d["pos"][:, hand] + orthonormal_frame(d["x_axis"][:, hand], d["y_axis"][:, hand]) @ offset
    out["raw_sword_in_hand_m"] = distances(hilt, grip)
    return out


def pose_errors(joints, sword, true_joints, true_sword):
    """Per-frame errors of world poses against the recorded ones: joint_pos_m (T, J) between
    joint heads, joint_angle_rad (T, J) between bone orientations (scale removed),
    sword_tip_m (T,)."""
    joints = np.asarray(joints, np.float64)
    true_joints = np.asarray(true_joints, np.float64)
    return {"joint_pos_m": distances(joints[..., :3, 3], true_joints[..., :3, 3]),
            "joint_angle_rad": axes_angles(joints[..., :3, 0], joints[..., :3, 1],
                                           true_joints[..., :3, 0], true_joints[..., :3, 1]),
            "sword_tip_m": distances(np.asarray(sword)[..., 1, :], np.asarray(true_sword)[..., 1, :])}


def error_figures(errors, prefix):
    """Flat figures {prefix_joint_pos_cm, prefix_joint_angle_deg, prefix_sword_tip_cm} (means)
    and their p95 from a list of error dicts (``output_errors`` / ``pose_errors``)."""
    def cat(key):
        parts = [np.ravel(e[key]) for e in errors]
        return np.concatenate(parts) if parts else np.zeros(0)

    out = {}
    for key, name, scale in (("joint_pos_m", "joint_pos_cm", 100.0),
                             ("joint_angle_rad", "joint_angle_deg", 180.0 / math.pi),
                             ("sword_tip_m", "sword_tip_cm", 100.0)):
        s = summary(cat(key), scale)
        out[f"{prefix}_{name}"] = s["mean"]
        out[f"{prefix}_{name}_p95"] = s["p95"]
    return out


def grip_offset(joints, sword, hand, *, rigid=False):
    """The sword hilt in the hand joint's local frame (3,), from one frame's world matrices
    (J, 4, 4) and sword segment (2, 3). ``rigid``: in the hand's orthonormal frame (from its
    X and Y axes, scale removed), as a prediction's decoded axes give it; else in the full
    matrix's (what ``sword_in_hand`` applies)."""
    m = np.asarray(joints, np.float64)[hand]
    hilt = np.asarray(sword, np.float64)[0]
    if rigid:
        return orthonormal_frame(m[:3, 0], m[:3, 1]).T @ (hilt - m[:3, 3])
    return (np.linalg.inv(m) @ np.append(hilt, 1.0))[:3]


def sword_in_hand(joints, sword, hand, offset):
    """(T,) distance in metres of each frame's sword hilt from the hand's grip point (the hand
    joint's world matrix applied to the local ``offset``)."""
    m = np.asarray(joints, np.float64)[:, hand]
    grip = m[:, :3, :3] @ np.asarray(offset, np.float64) + m[:, :3, 3]
    return distances(np.asarray(sword)[:, 0], grip)
