"""The dataset file: training features, their layout and stats, and each take's raw arrays.

One ``.npz`` written atomically. ``meta`` is a JSON string array::

    {"format": "swordblock-dataset", "version": 2, "layout": <Layout JSON>,
     "takes": [{"name", "fps", "rows", "frames": [first, last], "roles", "source"}, ...],
     "blender_version": ..., "created": ...}

Arrays: ``X``, ``Y``, ``direction``, ``thrust`` (float32), ``take``, ``row`` (int32), ``x_mean``,
``x_std``, ``y_mean``, ``y_std`` (float32, std averaged inside each feature group), and per
take i ``take{i}/joints``, ``/armature``, ``/sword``, ``/sword_normal``, ``/attacker``,
``/frames``, ``/rest``, ``/lengths``, ``/parents`` (as given, so a take rebuilds exactly).
"""

import datetime
import json
import os
import zipfile

import numpy as np

from .. import console
from ..errors import SwordBlockError
from ..files import atomic_path
from . import features
from .take import Take

FORMAT = "swordblock-dataset"
VERSION = 2   # 2: the thrust of each example
STD_FLOOR = 1e-3  # smallest group std: constant groups z-score to 0 instead of blowing up
RAW_KEYS = ("joints", "armature", "sword", "sword_normal", "attacker", "frames", "rest",
            "lengths", "parents")
_ARRAYS = ("X", "Y", "direction", "thrust", "take", "row", "x_mean", "x_std", "y_mean",
           "y_std")


def group_stats(M, groups):
    """Per-feature mean and per-group std of the rows of ``M`` (N, D) as float32 (D,) arrays.

    ``groups``: ``(name, start, stop)`` spans; each span's std is the mean of its features'
    stds, so all positions share one scale. Stds are floored at ``STD_FLOOR``.
    """
    M = np.asarray(M, dtype=np.float64)
    if M.ndim != 2 or M.shape[0] == 0:
        raise SwordBlockError("the dataset has no examples to compute feature statistics from")
    mean = M.mean(axis=0)
    per = M.std(axis=0)
    std = per.copy()
    for _, start, stop in groups:
        std[start:stop] = per[start:stop].mean()
    return mean.astype(np.float32), np.maximum(std, STD_FLOOR).astype(np.float32)


def _take_meta(take):
    return {"name": take.name, "fps": float(take.fps), "rows": take.num_frames,
            "frames": [float(take.frames[0]), float(take.frames[-1])],
            "roles": {k: int(v) for k, v in take.roles.items()}, "source": _jsonable(take.source)}


def _jsonable(value):
    """``value`` with numpy scalars and arrays turned into JSON types (str for anything else)."""
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return _jsonable(value.tolist())
    if isinstance(value, np.generic):
        return value.item()
    if value is None or isinstance(value, (bool, int, float, str)):
        return value
    return str(value)


class Dataset:
    """Training examples of one or more takes of one rig, with layout, stats and raw takes.

    Attributes: ``layout`` (features.Layout), ``X`` (N, Din), ``Y`` (N, Dout), ``direction``
    and ``thrust`` (N,) float32, ``take`` / ``row`` (N,) int32 (take index and row of each
    example), ``x_mean``, ``x_std``, ``y_mean``, ``y_std`` (float32), ``takes`` (list of
    Take), ``meta`` (dict, as stored).
    """

    def __init__(self, layout, X, Y, direction, thrust, take, row, takes, meta, stats=None):
        self.layout = layout
        self.X, self.Y, self.direction, self.thrust = X, Y, direction, thrust
        self.take, self.row = take, row
        self.takes = list(takes)
        self.meta = meta
        if stats is None:
            stats = group_stats(X, layout.inputs) + group_stats(Y, layout.outputs)
        self.x_mean, self.x_std, self.y_mean, self.y_std = stats

    def __len__(self):
        return int(self.X.shape[0])

    @classmethod
    def from_takes(cls, takes, report=console.report):
        """Features of ``takes`` (all of one layout); SwordBlockError naming a mismatch."""
        takes = list(takes)
        if not takes:
            raise SwordBlockError("no takes to build a dataset from")
        for take in takes:
            take.validate()
        layout = features.Layout.for_take(takes[0])
        _check_layouts(layout, takes, f"take '{takes[0].name}'")
        parts = [features.take_features(t) for t in takes]
        for take, (X, *_) in zip(takes, parts):
            report({'INFO'}, f"take '{take.name}': {take.num_frames} rows at {take.fps:g} fps, "
                             f"{len(X)} examples")
        return cls._assemble(layout, takes, parts)

    @classmethod
    def _assemble(cls, layout, takes, parts, created=None):
        """A dataset from takes and their ``take_features`` results; ``created``: the time
        of the file appended to (then ``modified`` is now)."""
        X = np.concatenate([p[0] for p in parts])
        Y = np.concatenate([p[1] for p in parts])
        direction = np.concatenate([p[2] for p in parts])
        thrust = np.concatenate([p[3] for p in parts])
        row = np.concatenate([p[4] for p in parts]).astype(np.int32)
        take = np.concatenate([np.full(len(p[4]), i, np.int32) for i, p in enumerate(parts)])
        versions = [t.source["blender_version"] for t in takes if t.source.get("blender_version")]
        now = datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds")
        meta = {"format": FORMAT, "version": VERSION, "layout": json.loads(layout.to_json()),
                "takes": [_take_meta(t) for t in takes],
                "blender_version": _jsonable(versions[0]) if versions else None,
                "created": created or now}
        if created:
            meta["modified"] = now
        return cls(layout, X, Y, direction, thrust, take, row, takes, meta)

    def save(self, path):
        """Write the dataset to ``path`` (.npz) atomically: the old file survives a failure."""
        path = os.fspath(path)
        if not path.lower().endswith(".npz"):
            raise SwordBlockError(f"dataset file {path} must end in .npz")
        arrays = {"meta": np.array(json.dumps(self.meta)),
                  "X": self.X, "Y": self.Y, "direction": self.direction,
                  "thrust": self.thrust, "take": self.take, "row": self.row, "x_mean": self.x_mean,
                  "x_std": self.x_std, "y_mean": self.y_mean, "y_std": self.y_std}
        for i, take in enumerate(self.takes):
            for key in RAW_KEYS:
                arrays[f"take{i}/{key}"] = np.asarray(getattr(take, key))
        try:
            with atomic_path(path) as tmp:
                np.savez(tmp, **arrays)
        except OSError as err:
            raise SwordBlockError(
                f"could not write dataset {path}: {err.strerror or err}") from None

    @classmethod
    def load(cls, path):
        """Read a dataset file; SwordBlockError naming the file and what is wrong with it."""
        path = os.fspath(path)
        if not os.path.isfile(path):
            raise SwordBlockError(f"dataset {path} not found")
        if not zipfile.is_zipfile(path):
            if path.lower().endswith(".npz"):
                raise SwordBlockError(f"dataset {path} is damaged (not a complete .npz archive)")
            raise SwordBlockError(f"dataset {path} is not a .npz file")
        try:
            with np.load(path, allow_pickle=False) as npz:
                if "meta" not in npz.files:
                    raise SwordBlockError(f"dataset {path} is not a SwordBlock dataset (no meta)")
                meta = json.loads(str(npz["meta"]))
                _check_meta(path, meta)
                layout = features.Layout.from_json(json.dumps(meta["layout"]))
                arrays = {k: npz[k] for k in _ARRAYS}
                raw = [{k: npz[f"take{i}/{k}"] for k in RAW_KEYS}
                       for i in range(len(meta["takes"]))]
        except SwordBlockError as err:
            if path in str(err):
                raise
            raise SwordBlockError(f"dataset {path}: {err}") from None
        except (KeyError, ValueError, OSError, EOFError, zipfile.BadZipFile) as err:
            raise SwordBlockError(f"dataset {path} is damaged or incomplete ({err})") from None
        takes = []
        for entry, arr in zip(meta["takes"], raw):
            try:
                take = Take(name=entry["name"], fps=float(entry["fps"]),
                            joint_names=layout.joint_names,
                            roles={k: int(v) for k, v in entry["roles"].items()},
                            source=entry.get("source", {}), **arr)
                take.validate()
            except (KeyError, TypeError, ValueError, AttributeError, SwordBlockError) as err:
                raise SwordBlockError(
                    f"dataset {path}: take {len(takes)} is damaged ({err})") from None
            takes.append(take)
        N = len(arrays["X"])
        shapes = {"X": (N, layout.in_dim), "Y": (N, layout.out_dim), "direction": (N,),
                  "thrust": (N,), "take": (N,), "row": (N,)}
        bad = [k for k, s in shapes.items() if arrays[k].shape != s]
        if bad:
            raise SwordBlockError(f"dataset {path} is damaged: arrays {', '.join(bad)} do not "
                                  "fit its layout")
        if N and not _rows_fit(arrays["take"], arrays["row"], takes):
            raise SwordBlockError(f"dataset {path} is damaged: its examples name takes or rows "
                                  "that it does not hold")
        stats = tuple(arrays[k] for k in ("x_mean", "x_std", "y_mean", "y_std"))
        dims = (layout.in_dim, layout.in_dim, layout.out_dim, layout.out_dim)
        if any(a.shape != (d,) for a, d in zip(stats, dims)):
            raise SwordBlockError(f"dataset {path} is damaged: its feature statistics do not fit "
                                  "its layout")
        return cls(layout, arrays["X"], arrays["Y"], arrays["direction"], arrays["thrust"],
                   arrays["take"], arrays["row"], takes, meta, stats)


FINGERPRINT_SCALE = 1e6  # the motion is hashed in whole micrometres (and millionths of an axis)


def fingerprint(dataset):
    """A hex digest of a dataset's motion and examples: each take's frame rate, joints, swords
    and attacker (integers in units of 1 / FINGERPRINT_SCALE) and the examples' (take, row).
    The same motion gives the same fingerprint wherever it is stored, whatever last bits the
    feature arithmetic of a newer version gives it; a model records its training data's."""
    import hashlib
    h = hashlib.sha256()

    def add(key, a):
        a = np.ascontiguousarray(a)
        h.update(f"{key}{a.dtype.str}{a.shape}".encode())
        h.update(a.tobytes())
    for t in dataset.takes:
        add("fps", np.float64(t.fps))
        for key in ("joints", "sword", "sword_normal", "attacker"):
            add(key, np.rint(np.asarray(getattr(t, key), np.float64) * FINGERPRINT_SCALE)
                .astype(np.int64))
    add("take", dataset.take)
    add("row", dataset.row)
    return h.hexdigest()[:32]


def _rows_fit(take, row, takes):
    """Whether every example's take index and row are example rows of a stored take."""
    if take.min() < 0 or take.max() >= len(takes):
        return False
    last = np.array([t.num_frames - 2 for t in takes])[take]
    return bool(np.all((row >= features.HISTORY[-1]) & (row <= last)))


def _check_meta(path, meta):
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        found = meta.get("format") if isinstance(meta, dict) else None
        raise SwordBlockError(f"dataset {path} is not a SwordBlock dataset (format {found!r})")
    version = meta.get("version")
    if not isinstance(version, int) or version > VERSION:
        raise SwordBlockError(f"dataset {path} has version {version}, newer than this "
                              f"SwordBlock reads ({VERSION}); update the extension")
    if version < VERSION:
        raise SwordBlockError(f"dataset {path} has version {version}, older than this "
                              f"SwordBlock reads ({VERSION}: with each example's thrust); "
                              "export it again")
    if not isinstance(meta.get("takes"), list) or "layout" not in meta:
        raise SwordBlockError(f"dataset {path} is damaged: its meta has no takes or layout")


def _check_layouts(layout, takes, mine):
    for take in takes:
        problem = layout.mismatch(features.Layout.for_take(take), mine, f"take '{take.name}'")
        if problem:
            raise SwordBlockError(problem)


def append_takes(path, takes, report=console.report):
    """Add ``takes`` to the dataset at ``path`` (rewritten atomically) and return it.

    Refuses, naming the difference, when a take's layout does not match the dataset's.
    """
    ds = Dataset.load(path)
    takes = list(takes)
    for take in takes:
        take.validate()
    _check_layouts(ds.layout, takes, "dataset")
    parts = []
    for i in range(len(ds.takes)):
        pick = ds.take == i
        parts.append((ds.X[pick], ds.Y[pick], ds.direction[pick], ds.thrust[pick],
                      ds.row[pick]))
    for take in takes:
        parts.append(features.take_features(take))
        report({'INFO'}, f"take '{take.name}': {take.num_frames} rows at {take.fps:g} fps, "
                         f"{len(parts[-1][0])} examples added")
    new = Dataset._assemble(ds.layout, ds.takes + takes, parts, created=ds.meta.get("created"))
    new.save(path)
    return new
