"""Evaluate a model on a dataset's held-out takes: the figures of core/metrics, the MLP
comparison, the robustness run and ``python -m swordblock_addon evaluate``. No bpy.

A dataset's held-out part is the examples the trainer kept for validation (core/train's
split by time blocks); each contiguous run of them becomes a segment, a Take slice with its
6 rows of history, that is replayed against the model: one step from the recorded pose,
autoregressive windows restarted from the recorded pose every few seconds, and one free
rollout through the whole segment for the block rate, jitter and sword-in-hand figures.
Keyed strikes (unblocked paths through the body) meet the character's blade with the
contact response (core/runtime/contact), as in the bake; ``speed_bands`` drives them at 0.7
to 1.4 times the generated session's swing speed. A strike fails when the sword tip whips
(moves farther in one frame than the training data ever moves it, ``whip_limit``).

A take keyed by ``strikes`` is judged on the strikes its scene recorded, a generated
session on the strikes it made (``metrics.take_strikes``), driven along their unstopped
swings (``strike_paths``). Jitter is the mean joint acceleration, the same formula, rate and
joints on the model's free rollout and on the mocap; the mocap's is taken over the rows it
recorded, not over a pose held past the clip's end (``metrics.held_rows``: a keyed scene runs
on after a short parry clip, and a held pose's zero acceleration would make any motion look
tens of times as jittery).
"""

import dataclasses
import functools
import json
import math
import os

import numpy as np

from .. import console
from ..errors import SwordBlockError
from ..files import write_text
from ..generate import strikes
from ..generate.sparring import median_swing
from ..motion.features import HISTORY, Layout, root_frames
from ..runtime.controller import Controller, model_speeds
from . import metrics

FORMAT = "swordblock-evaluation"
VERSION = 1
WINDOW_S = 3.0          # autoregressive error windows, restarted from the recorded pose
MIN_SEGMENT_ROWS = 16   # shorter held-out runs are not replayed
FEW_STRIKES = 20        # an evaluation of fewer strikes says its block rate is uncertain


def trained_on(model, dataset):
    """Whether ``model`` records ``dataset``'s fingerprint as its training data's."""
    from ..motion.dataset import fingerprint
    recorded = ((getattr(model, "meta", None) or {}).get("training") or {}).get(
        "dataset_fingerprint")
    return recorded is not None and recorded == fingerprint(dataset)


def whole_takes(dataset):
    """Every take of ``dataset`` whole, as the segments to replay."""
    return [t for t in dataset.takes if t.num_frames >= MIN_SEGMENT_ROWS]


def few_strikes_note(fig):
    """A sentence when ``fig`` (an ``evaluate`` dict) counts fewer than ``FEW_STRIKES``
    strikes, else None."""
    n = fig.get("strikes") or 0
    if n >= FEW_STRIKES:
        return None
    return (f"only {n} strike(s) evaluated: the block rate needs at least {FEW_STRIKES} to "
            "mean much (key more strikes, or evaluate a longer dataset)")

WHIP_MARGIN = 1.2       # a sword tip moving this many times its fastest in the data whips
SPEED_FACTORS = (0.7, 0.85, 1.0, 1.17, 1.4)   # test strike speeds, times the session median
BAND_STAB_HEIGHTS = (0.1, 0.08, 0.04, 0.0, -0.03, -0.06, -0.09, -0.12)   # a band's stabs


def validation_mask(dataset, model=None):
    """(N,) bool: the dataset's examples in the trainer's validation split (core/train's time
    blocks, with the block settings the model was trained with when its metadata says)."""
    from ..model.train import TrainConfig, time_block_split

    cfg = dict(vars(TrainConfig()))
    cfg.update((getattr(model, "meta", None) or {}).get("training", {}).get("config", {}))
    _, val = time_block_split(dataset.take, dataset.row, cfg["block"], cfg["val_every"],
                              cfg["gap"])
    mask = np.zeros(len(dataset.row), bool)
    mask[val] = True
    return mask


def held_out_segments(dataset, mask):
    """The held-out parts of ``dataset`` as Take slices (with 6 rows of history before the
    first held-out example and the row after the last); ``mask``: (N,) bool over the
    dataset's examples (``validation_mask``)."""
    mask = np.asarray(mask, dtype=bool)
    segments = []
    for i, take in enumerate(dataset.takes):
        rows = np.sort(dataset.row[mask & (dataset.take == i)].astype(int))
        if not rows.size:
            continue
        breaks = np.flatnonzero(np.diff(rows) != 1)
        for first, last in zip(np.r_[rows[0], rows[breaks + 1]], np.r_[rows[breaks], rows[-1]]):
            start, stop = first - HISTORY[-1], min(last + 2, take.num_frames)
            if stop - start >= MIN_SEGMENT_ROWS:
                segments.append(take.slice(start, stop))
    return segments


def rollout(model, take, row, steps, attacker=None, *, contact=False):
    """Drive the controller from the recorded pose at ``row`` of ``take`` for ``steps``
    frames with the recorded attacker sword (or ``attacker`` (steps, 2, 3) world hilt and
    tip, one per step), with the blades' contact response when ``contact``; returns
    Controller.run's dict for rows row+1 .. row+steps."""
    ctrl = Controller.from_take(model, take, row)
    return ctrl.run(take.attacker[row:row + steps] if attacker is None else attacker,
                    contact=contact)


@functools.lru_cache(maxsize=2)
def _session_paths(seed, minutes, fps):
    from ..generate.sparring import generate_session
    take, info = generate_session(minutes, seed, fps)
    return take.attacker, info.attacker_through


def strike_paths(take):
    """(T, 2, 3) the attacker hilt and tip that ``take``'s strikes are judged on. A generated
    session's recorded attacker bounces off the recorded blocker's blade wherever that blade
    was, so a rollout whose blade lies a few centimetres deeper on the same path is never
    reached and would count as a miss: its take (source: the generator, seed and minutes) is
    judged on the session's ``attacker_through`` over its rows, each swing going on through
    its contact point (the rollout's contact response stops it where the blades meet), when
    regenerating the session gives the take's recorded attacker; any other take on its
    recorded attacker."""
    source = take.source or {}
    recorded = np.asarray(take.attacker, np.float64)
    if source.get("generator") != "swordblock session":
        return recorded
    attacker, through = _session_paths(int(source["seed"]), float(source["minutes"]),
                                       float(take.fps))
    rows = np.rint(np.asarray(take.frames, np.float64) - 1.0).astype(int)
    if rows.min() < 0 or rows.max() >= len(attacker) or not np.allclose(
            attacker[rows], recorded, atol=1e-6):
        return recorded   # made by another version of the generator: its path is unknown
    return through[rows]


def whip_limit(model):
    """Metres per frame that the character's sword tip never moves in the data: the model's
    training ``speed_limits`` times ``WHIP_MARGIN``; infinite for a model without them
    (older files, hand-made predictors: no whip is counted)."""
    speeds = model_speeds(model)
    return WHIP_MARGIN * float(speeds["sword_tip_max_m"]) if speeds else math.inf


def segment_figures(model, take, *, window_s=WINDOW_S):
    """Raw error arrays and outcomes of one segment (a Take), for ``evaluate`` to pool."""
    first = HISTORY[-1]
    T = take.num_frames
    out = {"one_step": metrics.one_step_errors(model, take), "windows": []}
    window = max(int(round(window_s * take.fps)), 1)
    for row in range(first, T - 1, window):
        steps = min(window, T - 1 - row)
        run = rollout(model, take, row, steps)
        truth = slice(row + 1, row + 1 + steps)
        out["windows"].append(metrics.pose_errors(run["joints"], run["sword"],
                                                  take.joints[truth], take.sword[truth]))
    paths = strike_paths(take)
    free = rollout(model, take, first, T - 1 - first, paths[first:T - 1], contact=True)
    # the free rollout's motion, with the recorded start row in front
    joints = np.concatenate([take.joints[first:first + 1], free["joints"]])
    sword = np.concatenate([take.sword[first:first + 1], free["sword"]])
    rows = slice(first, T)
    out["free"] = {"joints": joints, "sword": sword, "held": int(np.sum(free["held"]))}
    out["whips"] = metrics.whips(sword[:, 1], whip_limit(model))
    out["jitter_rollout"] = metrics.jitter(joints[:, :, :3, 3], take.fps)
    mocap = take.joints[rows, :, :3, 3]
    held = metrics.held_rows(mocap)
    out["jitter_mocap"] = metrics.jitter(mocap, take.fps, skip=held)
    out["mocap_rows"] = int(np.sum(~held))
    hand = take.roles["hand"]
    offset = metrics.grip_offset(take.joints[first], take.sword[first], hand)
    out["sword_in_hand_m"] = metrics.sword_in_hand(free["joints"], free["sword"], hand, offset)
    recorded = dataclasses.replace(take.slice(first, T), attacker=np.concatenate(
        [paths[first:first + 1], free["attacker"]]))
    found = metrics.take_strikes(take.slice(first, T))
    out["strike_theta"] = np.array([s["theta"] for s in found])
    out["strike_stab"] = np.array([s["stab"] for s in found], dtype=bool)
    out["strike_blocked"] = metrics.strike_outcomes_for(recorded, joints, sword, found) & ~(
        metrics.whipped(sword[:, 1], whip_limit(model),
                        [(s["start"], s["stop"]) for s in found]))
    return out


def evaluate(model, dataset, *, takes=None, window_s=WINDOW_S, guard=None,
             report=console.report):
    """Figures of ``model`` on ``dataset`` (or on ``takes``, a list of Take, instead) as a
    JSON-serialisable dict: one-step and rollout errors (cm, degrees), block rate overall and
    per direction bin, jitter, sword-in-hand error (mm), whips (frames whose sword tip moved
    farther than ``whip_limit``), and ``speed_bands``: keyed test strikes at 0.7 to 1.4
    times the session's speed from ``guard`` (take, row) (default: the dataset's first take
    at its first row with history; none for ``takes`` alone). The model's own training data
    (``trained_on``) is evaluated on its held-out segments, any other dataset whole
    (``"part"`` says which); fewer than ``FEW_STRIKES`` strikes add a ``"note"``.

    ``model``: any predictor with ``.layout`` and ``.predict(X, direction, thrust)``.
    """
    layout = model.layout
    if takes is None:
        if dataset is None:
            raise SwordBlockError("nothing to evaluate: give a dataset or takes")
        problem = layout.mismatch(dataset.layout, "the model", "the dataset")
        if problem:
            raise SwordBlockError(f"the model does not fit the dataset: {problem}")
        own = trained_on(model, dataset)
        part = "held-out" if own else "whole"
        takes = (held_out_segments(dataset, validation_mask(dataset, model)) if own
                 else whole_takes(dataset))
        if not takes:
            raise SwordBlockError("the dataset has no held-out frames to evaluate on (it is "
                                  "too short for a validation block)")
    else:
        part = "takes"
    for take in takes:
        problem = layout.mismatch(Layout.for_take(take), "the model", f"take '{take.name}'")
        if problem:
            raise SwordBlockError(f"the model does not fit take '{take.name}': {problem}")
    parts = []
    for i, take in enumerate(takes):
        report({'INFO'}, f"evaluate: segment {i + 1}/{len(takes)}: take '{take.name}', "
               f"{take.num_frames} rows")
        parts.append(segment_figures(model, take, window_s=window_s))
    fig = {"format": FORMAT, "version": VERSION, "arch": getattr(model, "arch", None),
           "part": part,
           "segments": [{"take": t.name, "frames": [float(t.frames[0]), float(t.frames[-1])],
                         "rows": t.num_frames} for t in takes],
           "frames": int(sum(t.num_frames for t in takes)), "rollout_window_s": float(window_s)}
    fig.update(metrics.block_rates(*(np.concatenate([p[k] for p in parts]) for k in (
        "strike_theta", "strike_blocked", "strike_stab"))))
    fig.update(metrics.error_figures([p["one_step"] for p in parts], "one_step"))
    fig.update(metrics.error_figures([w for p in parts for w in p["windows"]], "rollout"))
    hand = layout.roles["hand"]
    for prefix, errors in (("one_step", [p["one_step"] for p in parts]),
                           ("rollout", [w for p in parts for w in p["windows"]])):
        fig[f"{prefix}_hand_cm"] = metrics.summary(np.concatenate(
            [e["joint_pos_m"][:, hand] for e in errors]), 100.0)["mean"]
    def pooled(key, weight):
        known = [(p[key], w) for p, w in zip(parts, weight) if p[key] is not None]
        if not known:
            return None
        values, weights = zip(*known)
        return float(np.average(values, weights=weights))

    fig["jitter_rollout"] = pooled("jitter_rollout", [t.num_frames for t in takes])
    fig["jitter_mocap"] = pooled("jitter_mocap", [p["mocap_rows"] for p in parts])
    fig["jitter_ratio"] = (fig["jitter_rollout"] / fig["jitter_mocap"]
                           if fig["jitter_rollout"] is not None and fig["jitter_mocap"]
                           else None)
    hand = metrics.summary(np.concatenate([p["sword_in_hand_m"] for p in parts]), 1000.0)
    fig["sword_in_hand_mm_mean"], fig["sword_in_hand_mm_max"] = hand["mean"], hand["max"]
    raw = metrics.summary(np.concatenate([p["one_step"]["raw_sword_in_hand_m"] for p in parts]),
                          1000.0)
    fig["one_step_sword_in_hand_mm_mean"] = raw["mean"]
    fig["one_step_sword_in_hand_mm_max"] = raw["max"]
    fig["held_frames"] = int(sum(p["free"]["held"] for p in parts))
    fig["whips"] = int(sum(p["whips"] for p in parts))
    if guard is None and dataset is not None:
        guard = (dataset.takes[0], HISTORY[-1])
    if guard is not None:
        report({'INFO'}, "evaluate: test strikes at " + ", ".join(
            f"{f:g}x" for f in SPEED_FACTORS) + " the session's median speed")
        fig["speed_bands"] = speed_bands(model, *guard)
    fig["note"] = few_strikes_note(fig)
    if fig["note"]:
        report({'WARNING'}, f"evaluate: {fig['note']}")
    return fig


def band_strikes(factor, *, gap=0.9, start=0.5):
    """Test strikes at ``factor`` times the generated session's median swing speed
    (``sparring.median_swing``): 32 cuts (16 directions, turned by a band's own offset so
    that the bands cover 80 directions, at two heights) and 8 stabs (``BAND_STAB_HEIGHTS``),
    as [(start s, StrikeSpec)]. Enough that a band's rates can show the goals (95% of cuts,
    85% of stabs) short of perfection: one miss is 3% of the cuts and 12.5% of the stabs."""
    duration = median_swing() / float(factor)
    turn = math.radians(9.0) * SPEED_FACTORS.index(factor) if factor in SPEED_FACTORS else 0.0
    specs = [strikes.StrikeSpec(kind="cut", theta=(k * math.pi / 8 + turn) % (2 * math.pi),
                                height=h, duration=duration)
             for h in (0.06, -0.1) for k in range(16)]
    specs += [strikes.StrikeSpec(kind="stab", height=h, duration=duration, reach=0.8)
              for h in BAND_STAB_HEIGHTS]
    out, t = [], start
    for spec in specs:
        out.append((t, spec))
        t += spec.total + gap
    return out


def speed_bands(model, take, row=HISTORY[-1], *, factors=SPEED_FACTORS, contact=True):
    """``sequence_block_rate`` of ``band_strikes`` at each speed factor, from the guard pose
    at ``row`` of ``take``: [{"speed", "block_rate_cut", "block_rate_stab", "block_rate",
    "whips", "held_frames"}]."""
    out = []
    for factor in factors:
        r = sequence_block_rate(model, take, band_strikes(factor), row=row, contact=contact)
        out.append({"speed": float(factor), "block_rate": r["block_rate"],
                    "block_rate_cut": r["block_rate_cut"], "cuts": r["strikes"] - r["stabs"],
                    "block_rate_stab": r["block_rate_stab"], "stabs": r["stabs"],
                    "whips": r["whips"], "held_frames": r["held_frames"]})
    return out


GUARD_CM = 5.0          # back in guard: mean joint distance from the starting guard pose
GUARD_AFTER_S = 1.0     # ... this long after the last strike ends
STRETCH_TOL = 1e-4      # metres a bone may change length by


def random_strikes(seconds, seed, *, speeds=(1.0, 1.0, 2.0, 3.0), distances=(1.0, 1.0, 1.5, 2.0),
                   gap=(0.3, 1.2)):
    """Random strikes (core/strikes specs) filling ``seconds``: [(start s, spec, distance)],
    some much faster (``speeds``: swing time divided by it) or from farther (``distances``:
    the wind-up and idle pushed forward by that factor) than in training."""
    rng = np.random.default_rng(seed)
    out, t = [], 0.0
    while True:
        t += float(rng.uniform(*gap))
        spec = strikes.random_spec(rng, speed=float(rng.choice(speeds)))
        far = float(rng.choice(distances))
        if t + spec.total > seconds:
            return out
        out.append((t, spec, far))
        t += spec.total


def strike_track(sequence, centre, times, *, blade=strikes.BLADE):
    """Attacker hilt and tip (N, 2, 3) in root coordinates of ``random_strikes`` at ``times``
    for an attacker blade of ``blade`` metres: core/strikes' unblocked paths, with each
    strike's far part (more than 60 cm ahead of the centre) pushed forward by its distance
    factor."""
    hilt, rot = strikes.sequence_path([(t, spec) for t, spec, _ in sequence], centre, times,
                                      blade=blade)
    hilt = hilt.copy()
    for t, spec, far in sequence:
        span = (times >= t) & (times <= t + spec.total)
        ahead = np.maximum(hilt[span, 1] - centre[1] - 0.6, 0.0)
        hilt[span, 1] += (far - 1.0) * ahead
    return np.stack([hilt, hilt + blade * rot[:, :, 1]], axis=1)


def demo_strikes(*, rounds=2, stabs=2, gap=0.9, start=0.5):
    """The demo's test strikes: ``rounds`` rounds of cuts from the 8 directions (0, 45, ...,
    315 degrees: right, up-right, overhead, ...) each followed by ``stabs`` stabs, as
    [(start s, core/strikes StrikeSpec)] with ``gap`` seconds between strikes. Round r aims
    10 cm lower and swings faster than round r-1 (0.55 s, then 0.45 s, ...)."""
    specs = []
    for r in range(rounds):
        height, duration = -0.1 * r, max(0.55 - 0.1 * r, 0.3)
        specs += [strikes.StrikeSpec(kind="cut", theta=k * math.pi / 4, height=height,
                                     duration=duration) for k in range(8)]
        specs += [strikes.StrikeSpec(kind="stab", height=height, duration=duration,
                                     reach=0.8)] * stabs
    out, t = [], start
    for spec in specs:
        out.append((t, spec))
        t += spec.total + gap
    return out


def _driven(take, row, run, attacker):
    """A Take of rows 0..steps: the recorded pose at ``row`` of ``take`` then the rollout
    ``run`` (Controller.run's dict), with the attacker sword ``attacker`` (steps, 2, 3)."""
    first = take.slice(row, row + 1)
    steps = len(run["joints"])
    return dataclasses.replace(
        first, joints=np.concatenate([first.joints, run["joints"]]),
        sword=np.concatenate([first.sword, run["sword"]]),
        sword_normal=np.concatenate([first.sword_normal, run["sword_normal"]]),
        attacker=np.concatenate([attacker, attacker[-1:]]),
        armature=np.repeat(first.armature, steps + 1, 0),
        frames=np.arange(steps + 1, dtype=np.float64))


def sequence_block_rate(model, take, sequence, *, row=HISTORY[-1], contact=True):
    """Block rates (``metrics.block_rates``, with "block_rate_cut") of ``model`` driven from
    the pose at ``row`` of ``take`` (a guard) against a strike ``sequence`` [(start s,
    StrikeSpec)] keyed as core/strikes' unblocked paths, with the blades' contact response
    (``contact``): what a bake of the same strikes gives, without Blender; also "whips"
    (``whip_limit``), "held_frames" and "contacts"."""
    root = root_frames(take.slice(row, row + 1))[0]
    centre = take.joints[row, take.roles["centre"], :3, 3]
    blade = float(np.linalg.norm(take.attacker[row, 1] - take.attacker[row, 0]))
    _, hilt, rot = strikes.world_path(sequence, root, centre, take.fps, blade=blade,
                                      unwind=True)
    attacker = np.stack([hilt, hilt + blade * rot[:, :, 1]], axis=1)
    run = rollout(model, take, row, len(attacker), attacker, contact=contact)
    driven = _driven(take, row, run, run["attacker"])
    found = metrics.sequence_strikes(sequence, take.fps)
    windows = [(s["start"], s["stop"]) for s in found]
    whipped = metrics.whipped(driven.sword[:, 1], whip_limit(model), windows)
    blocked = [o[0] and not w for o, w in zip(metrics.strike_results(driven, windows), whipped)]
    stab = np.array([s["stab"] for s in found], bool)
    out = metrics.block_rates([s["theta"] for s in found], blocked, stab)
    out["block_rate_cut"] = metrics._mean(np.asarray(blocked, bool)[~stab])
    out["whips"] = metrics.whips(driven.sword[:, 1], whip_limit(model))
    out["held_frames"] = int(np.sum(run["held"]))
    out["contacts"] = len(run["contacts"])
    return out


def robustness(model, take, *, minutes=10.0, seed=0, row=HISTORY[-1], report=console.report):
    """A long free rollout of random strikes (faster and from farther than in training)
    from the guard pose at ``row`` of ``take``. Checks: no NaN, no stretched bone (bone
    lengths constant to ``STRETCH_TOL``), back in guard (mean joint distance under
    ``GUARD_CM`` cm) within ``GUARD_AFTER_S`` after the last strike. Returns figures, with
    "ok" and "problems" (list of sentences)."""
    fps = float(take.fps)
    seconds = float(minutes) * 60.0
    sequence = random_strikes(seconds - GUARD_AFTER_S - 0.5, seed)
    if not sequence:
        raise SwordBlockError(f"{minutes:g} minutes is too short for a strike")
    root = root_frames(take.slice(row, row + 1))[0]
    centre = (take.joints[row, take.roles["centre"], :3, 3] - root[:3, 3]) @ root[:3, :3]
    steps = int(round(seconds * fps))
    times = np.arange(steps) / fps
    blade = float(np.linalg.norm(take.attacker[row, 1] - take.attacker[row, 0]))
    local = strike_track(sequence, centre, times, blade=blade)
    attacker = local @ root[:3, :3].T + root[:3, 3]
    report({'INFO'}, f"robustness: {len(sequence)} strikes over {minutes:g} minutes ({steps} steps)")
    run = rollout(model, take, row, steps, attacker, contact=True)
    joints = np.concatenate([take.joints[row:row + 1], run["joints"]])   # rows 0..steps
    heads = joints[:, :, :3, 3]
    finite = bool(np.all(np.isfinite(joints)) and np.all(np.isfinite(run["sword"])))
    parents = np.asarray(take.parents)
    child = np.flatnonzero(parents >= 0)
    bone = np.linalg.norm(heads[:, child] - heads[:, parents[child]], axis=-1)
    stretch = float(np.nanmax(np.abs(bone - bone[0]))) if child.size else 0.0
    guard = np.linalg.norm(heads - heads[0], axis=-1).mean(axis=1) * 100.0   # cm per row
    last_end = max(t + spec.total for t, spec, _ in sequence)
    end_row = int(math.ceil(last_end * fps))
    check_row = min(end_row + int(round(GUARD_AFTER_S * fps)), steps)
    settled = np.flatnonzero(guard[end_row:] < GUARD_CM)
    windows = [(s["start"], min(s["stop"], steps + 1)) for s in metrics.sequence_strikes(
        [(t, spec) for t, spec, _ in sequence], fps)]
    moved = _driven(take, row, run, run["attacker"])
    blocked = [o[0] for o in metrics.strike_results(moved, windows)]
    fig = {"minutes": float(minutes), "seed": int(seed), "steps": steps,
           "strikes": len(sequence),
           # swings shorter than any in training (core/strikes.random_spec: 0.42 s and up)
           "fast_strikes": sum(1 for _, spec, _ in sequence if spec.duration < 0.42),
           "far_strikes": sum(1 for _, _, far in sequence if far > 1.0),
           "finite": finite, "max_bone_stretch_m": stretch,
           "guard_distance_cm": float(guard[check_row]) if finite else None,
           "back_in_guard_s": (float(settled[0] / fps) if settled.size else None),
           "held_frames": int(np.sum(run["held"])),
           "whips": metrics.whips(moved.sword[:, 1], whip_limit(model)),
           "block_rate": float(np.mean(blocked)) if blocked else None}
    problems = []
    if not finite:
        problems.append("the rollout produced NaN or infinite values")
    if not stretch <= STRETCH_TOL:
        problems.append(f"a bone changed length by {stretch:.3g} m")
    if fig["guard_distance_cm"] is None or not fig["guard_distance_cm"] < GUARD_CM:
        dist = fig["guard_distance_cm"]
        problems.append(f"{GUARD_AFTER_S:g} s after the last strike the pose is "
                        f"{'?' if dist is None else f'{dist:.1f}'} cm from guard on average")
    fig["ok"], fig["problems"] = not problems, problems
    report({'INFO'}, f"robustness: {'ok' if not problems else '; '.join(problems)}")
    return fig


# Figures of the side-by-side table, in order, with how they read.
TABLE = (("block_rate", "block rate", "{:.1%}"),
         ("one_step_joint_pos_cm", "one-step joint position (cm)", "{:.2f}"),
         ("one_step_joint_angle_deg", "one-step joint angle (deg)", "{:.2f}"),
         ("one_step_sword_tip_cm", "one-step sword tip (cm)", "{:.2f}"),
         ("rollout_joint_pos_cm", "rollout joint position (cm)", "{:.2f}"),
         ("rollout_joint_angle_deg", "rollout joint angle (deg)", "{:.2f}"),
         ("rollout_hand_cm", "rollout sword hand (cm)", "{:.2f}"),
         ("rollout_sword_tip_cm", "rollout sword tip (cm)", "{:.2f}"),
         ("jitter_rollout", "jitter (m/s^2)", "{:.2f}"),
         ("jitter_ratio", "jitter vs mocap (times)", "{:.2f}"),
         ("sword_in_hand_mm_max", "sword in hand, max (mm)", "{:.2f}"),
         ("one_step_sword_in_hand_mm_mean", "network's own hilt off the hand (mm)", "{:.1f}"))


def compare(models, dataset, *, takes=None, report=console.report):
    """Evaluate several models on the same held-out data; ``models``: {name: predictor}.

    Returns {"models": [names], "figures": {name: evaluate dict}, "table": {figure: {name:
    value}}, "better": {figure: name of the best model}} (lower is better except block rate).
    """
    results = {}
    for name, model in models.items():
        report({'INFO'}, f"evaluate: model '{name}'")
        results[name] = evaluate(model, dataset, takes=takes, report=report)
    table, better = {}, {}
    for key, _label, _fmt in TABLE:
        row = {name: results[name].get(key) for name in results}
        table[key] = row
        known = {n: v for n, v in row.items() if v is not None}
        if known:
            if key == "block_rate":
                better[key] = max(known, key=known.get)
            elif key == "jitter_ratio":
                better[key] = min(known, key=lambda n: abs(math.log(max(known[n], 1e-12))))
            else:
                better[key] = min(known, key=known.get)
    table["block_rate_by_direction"] = {n: r["block_rate_by_direction"] for n, r in results.items()}
    return {"models": list(results), "figures": results, "table": table, "better": better}


def format_table(comparison):
    """The comparison as aligned text lines."""
    names = comparison["models"]
    width = max(len(label) for _k, label, _f in TABLE)
    lines = [" " * width + "".join(f"{n:>14}" for n in names)]
    for key, label, fmt in TABLE:
        cells = []
        for n in names:
            v = comparison["table"][key][n]
            cell = "-" if v is None else fmt.format(v)
            cells.append(f"{cell + ('*' if comparison['better'].get(key) == n else ''):>14}")
        lines.append(f"{label:<{width}}" + "".join(cells))
    lines.append("(* the better of the models)")
    return lines


def format_summary(fig):
    """A readable summary of an ``evaluate`` dict, as lines."""
    def f(v, fmt):
        return "-" if v is None else fmt.format(v)

    lines = [f"{fig.get('part', 'held-out')}: {len(fig['segments'])} segment(s), "
             f"{fig['frames']} frames",
             f"block rate: {f(fig['block_rate'], '{:.1%}')} of {fig['strikes']} strikes"]
    per = ", ".join(f"{int(d)}deg {f(r, '{:.0%}')} ({n})" for d, r, n in zip(
        fig["direction_bin_degrees"], fig["block_rate_by_direction"], fig["strikes_by_direction"]))
    lines.append(f"  by direction: {per}")
    if fig.get("stabs"):
        lines.append(f"  stabs: {f(fig['block_rate_stab'], '{:.0%}')} of {fig['stabs']}")
    for key, label, fmt in TABLE[1:]:
        lines.append(f"{label}: {f(fig.get(key), fmt)}")
    lines.append(f"jitter of the mocap (m/s^2): {f(fig['jitter_mocap'], '{:.2f}')}")
    lines.append(f"sword in hand, mean (mm): {f(fig['sword_in_hand_mm_mean'], '{:.2f}')}")
    lines.append(f"frames held by the controller's safety checks: {fig.get('held_frames', 0)}")
    lines.append(f"whips (sword tip faster than the data, a failure): {fig.get('whips', 0)}")
    for b in fig.get("speed_bands") or ():
        lines.append(f"test strikes at {b['speed']:g}x speed: cuts "
                     f"{f(b['block_rate_cut'], '{:.0%}')} of {b['cuts']}, stabs "
                     f"{f(b['block_rate_stab'], '{:.0%}')} of {b['stabs']}, whips {b['whips']}, "
                     f"held {b['held_frames']}")
    if fig.get("note"):
        lines.append(f"note: {fig['note']}")
    return lines


REPORT_FILES = ("evaluation.json", "evaluation_directions.png")   # write_evaluation_report's


def write_evaluation_report(fig, folder, *, name="evaluation"):
    """Write ``folder``/name.json and name_directions.png (polar block rates) atomically;
    returns the paths. ``fig`` is an ``evaluate`` or ``compare`` dict."""
    os.makedirs(folder, exist_ok=True)
    json_path = os.path.join(folder, f"{name}.json")
    png_path = os.path.join(folder, f"{name}_directions.png")
    if "table" in fig:
        rates = fig["table"]["block_rate_by_direction"]
        counts = {label: fig["figures"][label]["strikes_by_direction"] for label in rates}
    else:
        rates = {fig.get("arch") or "model": fig["block_rate_by_direction"]}
        counts = {label: fig["strikes_by_direction"] for label in rates}
    metrics.polar_plot(rates, png_path, counts=counts)
    write_text(json_path, json.dumps(fig, indent=1))
    return [json_path, png_path]


def evaluate_files(model_path, dataset_path, *, as_json=False, report_dir=None):
    """Evaluate the model file on the dataset file and print the figures on stdout (one JSON
    object with ``as_json``), progress on stderr; ``report_dir``: write the report there
    (checked before the evaluation runs)."""
    from ..files import check_folder
    from ..model.file import Model
    from ..motion.dataset import Dataset

    if report_dir:
        check_folder(report_dir, "--report", REPORT_FILES)
    model = Model.load(model_path)
    dataset = Dataset.load(dataset_path)
    fig = evaluate(model, dataset, report=console.report)
    if report_dir:
        write_evaluation_report(fig, report_dir)
    if as_json:
        print(json.dumps(fig))
    else:
        for line in format_summary(fig):
            print(line)
