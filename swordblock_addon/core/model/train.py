"""The trainer: mini-batch Adam on a dataset, early stopping, checkpoints, ONNX export.

Defaults, for about 26,000 frames (15 minutes at 30 fps): batch 256 (smaller data: a batch of
about a sixteenth of the training rows, at least 16), at least ``min_steps`` Adam steps an
epoch on small data (below ``ENOUGH_FRAMES``: it passes over its rows several times),
learning rate 2e-3
halved when the validation loss has not improved for 3 epochs, dropout 0.05 on each layer's
input, no weight decay (dropout and early stopping regularise; the sets start equal, see
network.py), at most 30 epochs, stopping after 6 without improvement. The loss is the MSE in
normalised (z-scored) space.

Self-rollouts (against exposure bias): trained on recorded frames only, the network never
sees its own slightly wrong poses, and its autoregressive rollouts leave the data within a
second or two. From epoch ``rollout_from`` on, each epoch first drives the runtime
controller (core/runtime/controller, the code the add-on runs) with the current weights from
``rollouts`` random training rows for ``rollout_steps`` frames against the recorded attacker
sword, and adds every input it built, paired with the recorded next frame as the target, to
that epoch's examples (DAgger-style, the recording as the expert): the network learns to
pull its own drift back to the data. Their rows are bounded to ``rollout_share`` of the
epoch's recorded rows, so that on minutes of data they do not outweigh the recording. The
targets are expressed in the controller's root frame, which stays where the drive started
(``features.output_vectors``), not in each row's root(t), because that is the frame the
controller predicts in. Targets come from training rows only; validation stays one-step on
recorded frames. All rollouts step together with one batched prediction a frame
(``controller.step_together``).

On small data the saved model is chosen by the one-step validation loss plus a closed-loop
one: the controller driven from validation rows for up to ``rollout_steps`` frames, its
predictions against the recorded next frames (normalised MSE, the same units), since there
the self-rollout rows outnumber the recorded ones and the one-step loss alone keeps a model
that drifts. On enough data the one-step loss alone chooses: there the closed-loop term is
noisier than the differences between epochs it would judge.

``init``: a model file of the same layout whose weights (and normalisation) training starts
from, to fine-tune it on new data (its width and sets unless given). ``augment`` adds, to the
training rows only, the time-scaled and attack-varied copies (core/motion/augment) of each
run of consecutive training rows; ``mix_share`` adds that many rows of a generated session
(``mix_minutes`` long) per recorded training row each epoch, drawn afresh, so that a
fine-tuned model keeps blocking the strikes the user's data lacks (core/model/finetune).

Validation holds out whole time blocks (8 s at 30 fps), about every seventh block of each
take, and leaves a gap of 8 rows on either side out of training: neighbouring frames share
their t-6 history and t+1 target, so a random frame split would leak.

Every epoch writes a checkpoint beside the model (``MODEL.onnx.ckpt.npz``, atomic) that
``resume`` continues from, exactly (weights, Adam state and random generator state); every
improvement exports the best model (atomic), so a cancel or crash leaves the last good model.
A finished run removes its checkpoint and writes the report (report.py).

Progress: one JSON object per line on stdout (``emit``): ``epoch, epochs, train_loss,
val_loss, closed_loop_loss, best_val_loss (of the model kept), samples_per_s,
rollout_examples, epoch_s, eta_s``; from ``train_file`` a ``{"warning": ...}`` first when
the data is small, then ``{"start": what it starts from and why, "init": the model file or
null}``; at the end ``{"done": true, ...}``. ``eta_s`` (``Trainer.eta_s``) prices the
epochs left at the rates measured so far, each with as many self-rollouts as an epoch can
make: an epoch's rollouts lengthen as the network learns, so the epochs so far would make
the estimate fall short.
"""

import dataclasses
import json
import math
import os
import sys
import threading
import time

import numpy as np

from ..errors import SwordBlockError
from ..files import atomic_path
from ..runtime.controller import speed_limits
from .network import Network
from .onnx_export import export_onnx

CHECKPOINT_SUFFIX = ".ckpt.npz"
CHECKPOINT_VERSION = 2


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """Training settings; None for ``hidden`` / ``sets`` (directions) / ``levels`` (thrust
    levels) takes the architecture's default (or the ``init`` model's).

    ``batch`` None: from the data's size (``batch_for``). ``rollouts``, ``rollout_steps``,
    ``rollout_from``: self-rollouts per epoch (None: as many as ``rollout_share`` allows, at
    most 200; 0: none; a dataset without ``takes`` gets none), their length in frames, and
    the first epoch (1 is the first) that adds them (see the module docstring). ``init``: a
    model file to start from.
    """

    arch: str = "direction"
    hidden: int = None
    sets: int = None
    levels: int = None
    epochs: int = 30
    batch: int = None
    min_steps: int = 100     # Adam steps an epoch, at least
    lr: float = 2e-3
    dropout: float = 0.05
    patience: int = 6
    lr_patience: int = 3
    val_every: int = 7       # every seventh time block is validation
    block: int = 240         # rows per time block
    gap: int = 8             # rows left out of training on each side of a validation block
    seed: int = 0
    rollouts: int = None
    rollout_steps: int = 30
    rollout_from: int = 2
    rollout_share: float = 0.5   # self-rollout rows per recorded training row, at most
    val_rollouts: int = 32       # closed-loop validation runs
    init: str = None
    augment: bool = False
    mix_share: float = 0.0       # generated-session rows per recorded training row
    mix_minutes: float = 5.0


MAX_ROLLOUTS = 200
ENOUGH_FRAMES = 9000   # 5 minutes at 30 fps: below this the data is small


def batch_for(rows):
    """The default batch size for ``rows`` training rows: 256, or for small data the power
    of two nearest a sixteenth of them (at least 16)."""
    return int(min(256, max(16, 2 ** round(math.log2(max(rows, 1) / 16)))))


def small_data_message(frames, fps):
    """A warning (str) when ``frames`` recorded rows at ``fps`` are too few to train a
    blocker on alone, saying how much is needed; None when there are enough."""
    if frames >= ENOUGH_FRAMES:
        return None
    have, need = frames / fps, ENOUGH_FRAMES / 30.0
    return (f"the dataset holds {have:.0f} s of motion ({frames} frames); a blocker trained "
            f"on it alone needs about {need / 60:.0f} minutes ({ENOUGH_FRAMES} frames at 30 "
            "fps): record more blocks, add recorded attackers (export --attackers), or "
            "fine-tune a model trained on more data (train --init MODEL; the bundled "
            "model by default on the canonical skeleton)")


# A self-rollout step costs about this many trained examples (the controller's work for one
# rollout; 1.5-2 measured on the bundled configuration), until an epoch has measured it.
ROLLOUT_COST = 2.0
RATE_EPOCHS = 5


def epochs_time(config, done, train_examples, rollouts, fit_s, rollout_s):
    """Seconds that epochs ``done`` + 1 .. ``config.epochs`` should take: each trains on
    ``train_examples`` and, from ``config.rollout_from`` on, steps and trains on ``rollouts``
    self-rollout examples, at ``fit_s`` seconds per trained example and ``rollout_s`` per
    rollout step (``Trainer.rates``).

    ``rollouts`` is the most an epoch can add (``Trainer.rollouts_per_epoch``): the count
    rises as the network learns to keep its rollouts going (in the bundled configuration
    from 800 of 6,000 in the second epoch to 4,000 by the fourth), and the epochs' time with
    it, so the estimate takes the most rather than the count so far; early stopping makes it
    too long, never too short."""
    total = 0.0
    for epoch in range(done + 1, config.epochs + 1):
        extra = rollouts if epoch >= config.rollout_from else 0
        total += fit_s * (train_examples + extra) + rollout_s * extra
    return total


def checkpoint_path(model_path):
    """Where the checkpoint of a training run that writes ``model_path`` lives."""
    return os.fspath(model_path) + CHECKPOINT_SUFFIX


def time_block_split(take, row, block=240, every=7, gap=8):
    """(train indices, validation indices) of examples, by contiguous time blocks per take.

    Block b of the whole dataset (counted over takes in order) is validation when
    b % every == every // 2; training leaves out rows within ``gap`` of a validation row.
    Short datasets get shorter blocks (at least two validation blocks in all).
    """
    take = np.asarray(take)
    row = np.asarray(row)
    block = max(1, min(int(block), len(row) // (2 * every)))
    val = np.zeros(len(row), bool)
    near = np.zeros(len(row), bool)
    base = 0
    takes = np.unique(take)
    blocks_of = {}
    for t in takes:
        sel = np.flatnonzero(take == t)
        r = row[sel] - row[sel].min()
        blocks_of[t] = (sel, r, r // block)
    total = sum(int(b.max()) + 1 for _, _, b in blocks_of.values())
    every = max(2, min(every, total))
    for t in takes:
        sel, r, b = blocks_of[t]
        is_val = (b + base) % every == every // 2
        base += int(b.max()) + 1
        val[sel] = is_val
        vr = r[is_val]
        if len(vr):
            # Distance from each row to the nearest validation row of the same take.
            vs = np.sort(vr)
            pos = np.clip(np.searchsorted(vs, r), 1, len(vs)) - 1
            dist = np.minimum(np.abs(r - vs[pos]), np.abs(r - vs[np.minimum(pos + 1, len(vs) - 1)]))
            near[sel] = dist <= gap
    if not val.any():
        raise SwordBlockError("the dataset is too small to hold out a validation block")
    train = np.flatnonzero(~val & ~near)
    if len(train) == 0:
        raise SwordBlockError("the dataset is too small to train on after holding out validation")
    return train, np.flatnonzero(val)


class _Adam:
    """Adam over a network's canonical parameter views, in place, float32.

    The update runs in chunks that stay in the CPU cache, so each parameter, gradient and
    moment is read and written once per step (about twice as fast as whole-array ops)."""

    CHUNK = 1 << 17

    def __init__(self, pairs, lr, b1=0.9, b2=0.999, eps=1e-8):
        self.flat = [(p.reshape(-1), g.reshape(-1)) for p, g in pairs]
        self.lr, self.b1, self.b2, self.eps = lr, b1, b2, eps
        self.m = [np.zeros_like(p) for p, _ in self.flat]
        self.v = [np.zeros_like(p) for p, _ in self.flat]
        self.tmp = np.empty(self.CHUNK, self.flat[0][0].dtype)
        self.t = 0

    def step(self):
        self.t += 1
        b1, b2 = self.b1, self.b2
        scale = self.lr * math.sqrt(1 - b2 ** self.t) / (1 - b1 ** self.t)
        for (p, g), m, v in zip(self.flat, self.m, self.v):
            for s in range(0, p.shape[0], self.CHUNK):
                e = min(s + self.CHUNK, p.shape[0])
                pc, gc, mc, vc, tmp = p[s:e], g[s:e], m[s:e], v[s:e], self.tmp[:e - s]
                np.subtract(gc, mc, out=tmp)          # m += (1 - b1) (g - m)
                tmp *= 1 - b1
                mc += tmp
                np.multiply(gc, gc, out=tmp)          # v += (1 - b2) (g^2 - v)
                tmp -= vc
                tmp *= 1 - b2
                vc += tmp
                np.sqrt(vc, out=tmp)
                tmp += self.eps
                np.divide(mc, tmp, out=tmp)
                tmp *= scale
                pc -= tmp


class Trainer:
    """One training run of a dataset into a model file, an epoch per ``step()``.

    ``dataset``: anything with ``X, Y, direction, take, row, x_mean, x_std, y_mean, y_std,
    layout`` (a dataset.Dataset). ``emit(dict)`` receives the progress records.
    """

    def __init__(self, dataset, out, config=TrainConfig(), *, resume=False, emit=None,
                 source=None):
        self.out = os.fspath(out)
        if not self.out.lower().endswith(".onnx"):
            raise SwordBlockError(f"model file {self.out} must end in .onnx")
        self.config = config
        self.layout = dataset.layout
        self.emit = emit or (lambda record: None)
        self.source = source
        self._cancel = threading.Event()
        cfg = config
        X = np.asarray(dataset.X, np.float32)
        Y = np.asarray(dataset.Y, np.float32)
        if len(X) < 2:
            raise SwordBlockError("the dataset has too few examples to train on")
        init = self._init_model(cfg.init) if cfg.init else None
        self.net = Network(cfg.arch, X.shape[1], Y.shape[1],
                           hidden=cfg.hidden or (init and init.hidden),
                           sets=cfg.sets or (init and init.sets),
                           levels=cfg.levels or (init and init.levels),
                           x_mean=dataset.x_mean, x_std=dataset.x_std, y_mean=dataset.y_mean,
                           y_std=dataset.y_std, seed=cfg.seed)
        if init:
            self._init_from(init)
        direction = np.asarray(dataset.direction, np.float32)
        thrust = np.asarray(dataset.thrust, np.float32)
        self.Xn = np.ascontiguousarray(self.net.normalise(X, direction, thrust))
        self.Yn = np.ascontiguousarray((Y - self.net.y_mean) / self.net.y_std, np.float32)
        self.seg, self.coef = self.net.blend_of(direction, thrust)
        self.train_idx, self.val_idx = time_block_split(dataset.take, dataset.row, cfg.block,
                                                        cfg.val_every, cfg.gap)
        self.fingerprint = np.array([len(X), X.shape[1], Y.shape[1], float(X[:, 0].sum()),
                                     float(Y[:, 0].sum())], np.float64)
        self.takes = getattr(dataset, "takes", None)
        from ..motion.dataset import fingerprint
        self.dataset_fingerprint = fingerprint(dataset)
        self.ex_take = np.asarray(dataset.take)
        self.ex_row = np.asarray(dataset.row)
        self.augmented = self._augmented_rows() if cfg.augment else None
        rows = len(self.train_idx) + (len(self.augmented[0]) if self.augmented else 0)
        self.batch = cfg.batch or batch_for(len(self.train_idx))
        # small data: several passes an epoch, the kept model chosen in closed loop too
        self.small = small_data_message(len(X), float(self.layout.fps)) is not None
        self.passes = max(1, math.ceil(cfg.min_steps * self.batch / rows)) if self.small else 1
        self.rollout_starts = self._rollout_starts(cfg.rollout_steps, self.train_idx)
        self.val_starts, self.val_steps = self._val_rollout_starts()
        self.mix = self._mix_rows() if cfg.mix_share > 0 else None
        mean = self.Yn[self.train_idx].mean(axis=0)
        self.mean_val_loss = float(np.mean((self.Yn[self.val_idx] - mean) ** 2))
        self.adam = _Adam(self.net.parameters(), cfg.lr)
        self.rng = np.random.default_rng(cfg.seed)
        self.epoch = 0
        self.best_val = math.inf
        self.best_score = math.inf
        self.best_epoch = 0
        self.best_state = None
        self.bad_epochs = 0
        self.since_lr = 0
        self.history = []
        self.epoch_times = []
        self.epoch_costs = []     # per epoch: rollout seconds, rollout examples, examples, seconds
        self.done = False
        self.cancelled = False
        self.final = None
        if resume:
            self._load_checkpoint()

    def _init_model(self, path):
        """The model file ``path`` to start from, checked against the dataset's layout."""
        from .file import Model
        model = Model.load(path)
        problem = model.layout.mismatch(self.layout, "the --init model", "the dataset")
        if problem:
            raise SwordBlockError(f"cannot fine-tune {os.path.basename(path)}: {problem}")
        return model

    def _init_from(self, model):
        """Start from the weights and normalisation of ``model`` (a file.Model)."""
        path = model.path
        net = self.net
        if (model.arch, model.sets, model.levels, model.hidden) != (net.arch, net.K, net.T,
                                                                     net.hidden):
            raise SwordBlockError(
                f"cannot fine-tune {os.path.basename(path)}: it is a {model.arch} network "
                f"(sets {model.sets}, levels {model.levels}, hidden {model.hidden}); train "
                f"with --arch {model.arch} --sets {model.sets} --levels {model.levels} "
                f"--hidden {model.hidden}")
        arrays = model.initializers()
        state = {}
        for l in range(len(net.W)):
            W, b = net.sets(l)
            state[f"W{l}"] = arrays[f"W{l}"].reshape(W.shape)
            state[f"b{l}"] = arrays[f"b{l}"].reshape(b.shape)
        net.load_weights(state)
        for k in ("x_mean", "x_std", "y_mean", "y_std"):
            setattr(net, k, np.asarray(arrays[k], np.float32).reshape(-1))

    def _normalised(self, parts):
        """(Xn, Yn, seg, coef) of ``take_features`` results, in the network's statistics."""
        X = np.concatenate([p[0] for p in parts])
        d = np.concatenate([p[2] for p in parts])
        s = np.concatenate([p[3] for p in parts])
        seg, coef = self.net.blend_of(d, s)
        Y = np.concatenate([p[1] for p in parts])
        return (np.ascontiguousarray(self.net.normalise(X, d, s)),
                np.ascontiguousarray((Y - self.net.y_mean) / self.net.y_std, np.float32),
                seg, coef)

    def _augmented_rows(self):
        """Normalised rows of the augmented copies of each run of consecutive training rows
        (with its 6 rows of history and the next frame, all outside validation); None
        without takes."""
        if self.takes is None:
            return None
        from ..motion.augment import augmented
        from ..motion.features import HISTORY, take_features
        from ..motion.take import MIN_FRAMES
        rows = self.ex_row[self.train_idx]
        takes = self.ex_take[self.train_idx]
        breaks = np.flatnonzero((np.diff(rows) != 1) | (np.diff(takes) != 0)) + 1
        parts = []
        for k, run in enumerate(np.split(np.arange(len(rows)), breaks)):
            first, last = int(rows[run[0]]), int(rows[run[-1]])
            part = self.takes[int(takes[run[0]])].slice(first - HISTORY[-1], last + 2)
            if part.num_frames < 2 * MIN_FRAMES:
                continue
            for extra in augmented(part, seed=self.config.seed + k):
                if extra.num_frames >= MIN_FRAMES:
                    parts.append(take_features(extra))
        return self._normalised(parts) if parts else None

    def _mix_rows(self):
        """Normalised rows of a generated session (``mix_minutes``, seed ``seed + 1``) on the
        dataset's layout, which must be the canonical one."""
        from ..generate.sparring import generate_session
        from ..motion.features import Layout, take_features
        take, _ = generate_session(self.config.mix_minutes, self.config.seed + 1,
                                   fps=float(self.layout.fps))
        problem = Layout.for_take(take).mismatch(self.layout, "the generated session",
                                                 "the dataset")
        if problem:
            raise SwordBlockError("generated rows can only be mixed into a dataset on the "
                                  f"canonical skeleton: {problem}")
        return self._normalised([take_features(take)])

    def _val_rollout_starts(self):
        """Validation examples that start the closed-loop runs (evenly spread, at most
        ``val_rollouts``) and their length: ``rollout_steps`` or the longest run of
        consecutive validation rows that the data has, at least 2."""
        for steps in (self.config.rollout_steps, 15, 8, 4, 2):
            starts = self._rollout_starts(steps, self.val_idx)
            if len(starts):
                pick = np.unique(np.linspace(0, len(starts) - 1, self.config.val_rollouts)
                                 .round().astype(int))
                return starts[pick], steps
        return np.array([], int), 0

    def _rollout_starts(self, steps, pool):
        """Examples i of ``pool`` whose next ``steps`` examples i .. i+steps-1 are
        consecutive rows of ``pool`` of the same take (a rollout's targets)."""
        train = np.zeros(len(self.ex_row), bool)
        train[pool] = True
        ok = train.copy()
        for k in range(1, steps):
            nxt = np.zeros_like(ok)
            nxt[:-k] = (train[k:] & (self.ex_take[k:] == self.ex_take[:-k])
                        & (self.ex_row[k:] == self.ex_row[:-k] + k))
            ok &= nxt
        return np.flatnonzero(ok)

    # ---- control ----
    def cancel(self):
        """Stop at the next mini-batch; the best model so far stays on disk. Thread-safe."""
        self._cancel.set()

    @property
    def checkpoint(self):
        return checkpoint_path(self.out)

    # ---- time left ----
    def rates(self):
        """(fit, rollout): the seconds an epoch spends per example it trains on and per
        controller step of its self-rollouts (each rollout's last step, the one that ended
        it, counted as one), medians of the last ``RATE_EPOCHS`` epochs (so that they follow
        a machine that other work slows down or frees); None before the first epoch, and
        ``ROLLOUT_COST`` fits a step before the first epoch with rollouts."""
        costs = self.epoch_costs[-RATE_EPOCHS:]
        if not costs:
            return None
        fit = float(np.median([(t - r) / max(n, 1) for r, _, n, t in costs]))
        rolled = [r / (k + self.rollout_count) for r, k, _, _ in costs if k]
        return fit, float(np.median(rolled)) if rolled else ROLLOUT_COST * fit

    @property
    def rollout_count(self):
        """Self-rollouts an epoch runs: ``rollouts`` (None: ``MAX_ROLLOUTS``), at most
        ``rollout_share`` of the recorded training rows' worth; 0 where none can start."""
        cfg = self.config
        if not len(self.rollout_starts):
            return 0
        bound = int(cfg.rollout_share * len(self.train_idx) * self.passes / cfg.rollout_steps)
        return max(0, min(MAX_ROLLOUTS if cfg.rollouts is None else cfg.rollouts, bound))

    @property
    def rollouts_per_epoch(self):
        """The most self-rollout examples an epoch can add (0 where it makes none)."""
        return self.rollout_count * self.config.rollout_steps

    def eta_s(self):
        """Seconds the remaining epochs should take (``epochs_time`` at ``rates``); 0 when
        the run is over."""
        rates = self.rates()
        if self.done or rates is None:
            return 0.0
        return epochs_time(self.config, self.epoch, len(self.train_idx) * self.passes,
                           self.rollouts_per_epoch, *rates)

    # ---- one epoch ----
    def step(self):
        """Train one epoch, validate, checkpoint, export on improvement; return the record,
        or None when the run is over (finished, stopped early or cancelled)."""
        if self.done:
            return None
        cfg = self.config
        t0 = time.perf_counter()
        rows = self._epoch_rows()
        rollout_time, rollout_examples = time.perf_counter() - t0, len(rows[0]) - len(self.Xn)
        losses = self._train_epoch(*rows)
        if losses is None:
            return self._stop(cancelled=True)
        total, seen = losses
        train_time = time.perf_counter() - t0
        train_loss = total / (seen * self.Yn.shape[1])
        val_loss = self.validation_loss()
        closed = self.closed_loop_loss() if self.small else None
        self.epoch += 1
        improved = self._keep_best(val_loss + (closed or 0.0), val_loss)
        self.history.append({"epoch": self.epoch, "train_loss": train_loss, "val_loss": val_loss,
                             "closed_loop_loss": closed, "lr": self.adam.lr})
        self.epoch_times.append(time.perf_counter() - t0)
        self.epoch_costs.append([rollout_time, rollout_examples, seen, self.epoch_times[-1]])
        if self.epoch >= cfg.epochs or self.bad_epochs >= cfg.patience:
            self.done = True
        self._save_checkpoint()
        record = {"epoch": self.epoch, "epochs": cfg.epochs, "train_loss": train_loss,
                  "val_loss": val_loss, "closed_loop_loss": closed,
                  "best_val_loss": self.best_val, "improved": improved,
                  "samples_per_s": seen / train_time, "rollout_examples": rollout_examples,
                  "epoch_s": self.epoch_times[-1], "eta_s": self.eta_s()}
        self.emit(record)
        if self.done:
            self._stop(cancelled=False)
        return record

    def _epoch_rows(self):
        """This epoch's normalised rows ``(Xn, Yn, seg, coef, pool)``: the recorded ones and
        the self-rollouts', ``pool`` the training rows among them."""
        Xn, Yn, seg, coef = self.Xn, self.Yn, self.seg, self.coef
        pool = np.tile(self.train_idx, self.passes)
        recorded = len(pool)
        if self.augmented is not None:
            Xn, Yn, seg, coef, pool = _joined(Xn, Yn, seg, coef, pool, self.augmented,
                                              np.tile(np.arange(len(self.augmented[0])),
                                                      self.passes))
            recorded = len(pool)
        extra = self._self_rollouts()
        if extra is not None:
            Xn, Yn, seg, coef, pool = _joined(Xn, Yn, seg, coef, pool, extra,
                                              np.arange(len(extra[0])))
        if self.mix is not None:
            count = int(round(self.config.mix_share * recorded))
            Xn, Yn, seg, coef, pool = _joined(Xn, Yn, seg, coef, pool, self.mix,
                                              self.rng.integers(0, len(self.mix[0]), count))
        return Xn, Yn, seg, coef, pool

    def _train_epoch(self, Xn, Yn, seg, coef, pool):
        """One pass of mini-batch Adam over ``pool`` in random order (each batch sorted by
        segment for the network's grouped products): ``(sum of squared errors, rows)``, or
        None when cancelled."""
        cfg, net = self.config, self.net
        order = self.rng.permutation(pool)
        total, seen = 0.0, 0
        for start in range(0, len(order), self.batch):
            if self._cancel.is_set():
                return None
            idx = order[start:start + self.batch]
            idx = idx[np.argsort(seg[idx], kind="stable")]
            y = net.forward(Xn[idx], seg[idx], coef[idx], dropout=cfg.dropout,
                            rng=self.rng, keep=True)
            err = y - Yn[idx]
            n = len(idx)
            total += float(np.dot(err.ravel(), err.ravel()))
            seen += n
            err *= np.float32(2.0 / (n * err.shape[1]))
            net.backward(err)
            self.adam.step()
            net.sync()
        return total, seen

    def _keep_best(self, score, val_loss):
        """Keep and export the network (its ``val_loss`` the best) when ``score`` (one-step
        plus closed-loop validation loss) improves; else count the epoch
        against the patience and halve the learning rate after ``lr_patience`` epochs
        without improvement. Returns whether it improved."""
        cfg = self.config
        if score < self.best_score:
            self.best_score = score
            self.best_val, self.best_epoch, self.bad_epochs, self.since_lr = \
                val_loss, self.epoch, 0, 0
            self.best_state = self.net.state()
            self._export()
            return True
        self.bad_epochs += 1
        self.since_lr += 1
        if self.since_lr >= cfg.lr_patience:
            self.adam.lr *= 0.5
            self.since_lr = 0
        return False

    def _self_rollouts(self):
        """(Xn, Yn, seg, coef) of this epoch's self-rollouts, or None: the runtime controller
        driven by the current weights from random training rows with the recorded attacker,
        each input it builds paired with the recorded next frame as the target, expressed in
        the controller's root frame (fixed at the rollout's start, see core/controller)."""
        cfg, count = self.config, self.rollout_count
        if count <= 0 or self.epoch + 1 < cfg.rollout_from:
            return None
        return self._rollouts(self.rng.choice(self.rollout_starts, size=count),
                              cfg.rollout_steps)

    def closed_loop_loss(self):
        """Normalised MSE of the current weights' predictions along closed-loop runs from
        validation rows against the recorded next frames; None without takes."""
        if not len(self.val_starts):
            return None
        runs = self._rollouts(self.val_starts, self.val_steps)
        if runs is None:
            return None
        Xn, Yn, seg, coef = runs
        order = np.argsort(seg, kind="stable")
        err = self.net.forward(Xn[order], seg[order], coef[order]) - Yn[order]
        return float(np.mean(err ** 2))

    def _rollouts(self, starts, steps):
        """(Xn, Yn, seg, coef) of controller runs from examples ``starts`` for ``steps``
        frames with the recorded attacker, or None (see ``_self_rollouts``)."""
        if self.takes is None:
            return None
        from ..motion.features import output_vectors, root_frames
        from ..runtime.controller import Controller, step_together
        predictor = _Predictor(self.net, self.layout)
        runs = []                                   # (take, row, controller, inputs)
        for i in starts:
            take, row = self.takes[int(self.ex_take[i])], int(self.ex_row[i])
            runs.append((take, row, Controller.from_take(
                predictor, take, row, max_feature_z=ROLLOUT_FEATURE_Z), []))
        active = runs
        for k in range(steps):              # all rollouts step together: one batch a frame
            if not active:
                break
            out = step_together(predictor, [r[2] for r in active],
                                [r[0].attacker[r[1] + k] for r in active])
            still = []
            for run, (res, x, theta, thrust) in zip(active, out):
                if x is not None and not res.held:   # a refused or held step ends it
                    run[3].append((x, theta, thrust))
                    still.append(run)
            active = still
        xs, ys = [], []
        for take, row, _, inputs in runs:
            if inputs:
                root = root_frames(take.slice(row, row + 1))[0]   # the controller's root
                xs += inputs
                ys.append(output_vectors(take, np.arange(row, row + len(inputs)), root))
        if not xs:
            return None
        X = np.array([x for x, _, _ in xs], np.float32)
        d = np.array([d for _, d, _ in xs], np.float32)
        s = np.array([s for _, _, s in xs], np.float32)
        Y = np.concatenate(ys)
        seg, coef = self.net.blend_of(d, s)
        return (self.net.normalise(X, d, s), (Y - self.net.y_mean) / self.net.y_std, seg, coef)

    def run(self):
        """Train to the end (or a cancel); return the final record."""
        while self.step() is not None:
            pass
        if self.final is None:      # resumed a run that had already reached its end
            self._stop(cancelled=False)
        return self.final

    def validation_loss(self, state=None):
        """MSE (normalised) of the current (or ``state``'s) weights on the validation rows."""
        return float(np.mean(self.validation_errors(state) ** 2))

    def validation_errors(self, state=None):
        """Normalised errors (n_val, out) on the validation rows."""
        net = self.net
        if state is not None:
            net = Network.from_state(state)
        idx = self.val_idx
        idx = idx[np.argsort(self.seg[idx], kind="stable")]
        out = np.empty((len(idx), self.Yn.shape[1]), np.float32)
        for s in range(0, len(idx), 4096):
            part = idx[s:s + 4096]
            out[s:s + len(part)] = net.forward(self.Xn[part], self.seg[part], self.coef[part])
            out[s:s + len(part)] -= self.Yn[part]
        return out

    # ---- files ----
    def figures(self):
        """The final figures (JSON-able): losses, per output group errors of the best epoch."""
        from .report import group_errors
        figures = {"arch": self.net.arch, "sets": self.net.K, "levels": self.net.T,
                   "hidden": self.net.hidden,
                   "batch": self.batch, "passes_per_epoch": self.passes,
                   "parameters": self.net.num_parameters(), "epochs_run": self.epoch,
                   "best_epoch": self.best_epoch, "best_val_loss": self.best_val,
                   "mean_predictor_val_loss": self.mean_val_loss,
                   "train_examples": int(len(self.train_idx)),
                   "val_examples": int(len(self.val_idx)), "seed": self.config.seed,
                   "dataset": self.source, "cancelled": self.cancelled,
                   "init": self.config.init and os.path.basename(self.config.init)}
        if self.best_state is not None:
            errors = self.validation_errors(self.best_state)
            figures["val_groups"] = group_errors(errors, self.net.y_std, self.layout.outputs)
        return figures

    def _export(self):
        meta = {"epoch": self.best_epoch, "val_loss": self.best_val,
                "mean_predictor_val_loss": self.mean_val_loss,
                "train_loss": self.history[-1]["train_loss"] if self.history else None,
                "train_examples": int(len(self.train_idx)),
                "val_examples": int(len(self.val_idx)), "seed": self.config.seed,
                "dataset": self.source, "dataset_fingerprint": self.dataset_fingerprint,
                "config": dataclasses.asdict(self.config)}
        if self.takes:
            meta["speeds"] = speed_limits(self.takes)
        try:
            export_onnx(Network.from_state(self.best_state), self.layout, self.out, meta)
        except OSError as err:
            raise SwordBlockError(f"could not write model {self.out}: {err.strerror or err}") from None

    def _stop(self, cancelled):
        from .report import write_report
        self.done = True
        self.cancelled = cancelled
        figures = self.figures()
        paths = write_report(self.out, self.history, figures) if self.history else {}
        if not cancelled and os.path.exists(self.checkpoint):
            os.remove(self.checkpoint)
        self.final = {"done": True, "cancelled": cancelled, "model": self.out
                      if self.best_state is not None else None, "epochs_run": self.epoch,
                      "best_epoch": self.best_epoch, "best_val_loss": self.best_val,
                      "mean_predictor_val_loss": self.mean_val_loss, **paths}
        self.emit(self.final)
        return None

    def _save_checkpoint(self):
        arrays = {"version": np.array(CHECKPOINT_VERSION), "fingerprint": self.fingerprint,
                  "config": np.array(json.dumps(dataclasses.asdict(self.config))),
                  "progress": np.array(json.dumps({
                      "epoch": self.epoch, "best_val": self.best_val, "best_epoch": self.best_epoch,
                      "best_score": self.best_score,
                      "bad_epochs": self.bad_epochs, "since_lr": self.since_lr,
                      "history": self.history, "epoch_times": self.epoch_times,
                      "epoch_costs": self.epoch_costs,
                      "adam_t": self.adam.t, "lr": self.adam.lr, "done": self.done,
                      "rng": self.rng.bit_generator.state}))}
        for k, v in self.net.state().items():
            arrays[f"net/{k}"] = v
        for k, v in (self.best_state or {}).items():
            arrays[f"best/{k}"] = v
        for i, (m, v) in enumerate(zip(self.adam.m, self.adam.v)):
            arrays[f"adam/m{i}"], arrays[f"adam/v{i}"] = m, v
        try:
            with atomic_path(self.checkpoint) as tmp:
                np.savez(tmp, **arrays)
        except OSError as err:
            raise SwordBlockError(f"could not write checkpoint {self.checkpoint}: "
                                  f"{err.strerror or err}") from None

    def _load_checkpoint(self):
        path = self.checkpoint
        if not os.path.isfile(path):
            raise SwordBlockError(f"no checkpoint {path} to resume from")
        try:
            with np.load(path, allow_pickle=False) as npz:
                version = int(npz["version"])
                if version != CHECKPOINT_VERSION:
                    raise SwordBlockError(
                        f"checkpoint {path} is of checkpoint version {version}, this SwordBlock "
                        f"resumes version {CHECKPOINT_VERSION}; train without resume")
                config = json.loads(str(npz["config"]))
                progress = json.loads(str(npz["progress"]))
                fingerprint = npz["fingerprint"]
                net = {k[4:]: npz[k] for k in npz.files if k.startswith("net/")}
                best = {k[5:]: npz[k] for k in npz.files if k.startswith("best/")}
                adam = {k[5:]: npz[k] for k in npz.files if k.startswith("adam/")}
        except SwordBlockError:
            raise
        except Exception as err:
            raise SwordBlockError(f"checkpoint {path} is damaged ({err})") from None
        mine = dataclasses.asdict(self.config)
        shape_keys = ("arch", "hidden", "sets", "levels")
        if any(config.get(k) != mine[k] for k in shape_keys):
            raise SwordBlockError(
                f"checkpoint {path} is of another network ("
                + ", ".join(f"{k} {config.get(k)}" for k in shape_keys) + "); train without resume")
        if not np.array_equal(fingerprint, self.fingerprint):
            raise SwordBlockError(f"checkpoint {path} was trained on another dataset")
        self.net.load_weights(net)
        self.best_state = best or None
        for i in range(len(self.adam.m)):
            self.adam.m[i][...] = adam[f"m{i}"]
            self.adam.v[i][...] = adam[f"v{i}"]
        self.adam.t, self.adam.lr = progress["adam_t"], progress["lr"]
        self.epoch, self.best_val = progress["epoch"], progress["best_val"]
        self.best_score = progress.get("best_score", self.best_val)
        self.best_epoch, self.bad_epochs = progress["best_epoch"], progress["bad_epochs"]
        self.since_lr, self.history = progress["since_lr"], progress["history"]
        self.epoch_times = progress["epoch_times"]
        self.epoch_costs = progress.get("epoch_costs", [])
        self.rng.bit_generator.state = progress["rng"]
        if self.epoch >= self.config.epochs or self.bad_epochs >= self.config.patience:
            self.done = True


def _joined(Xn, Yn, seg, coef, pool, extra, picks):
    """The rows with ``extra`` (Xn, Yn, seg, coef) appended and ``picks`` (indices into
    ``extra``) added to the pool."""
    base = len(Xn)
    return (np.concatenate([Xn, extra[0]]), np.concatenate([Yn, extra[1]]),
            np.concatenate([seg, extra[2]]), np.concatenate([coef, extra[3]]),
            np.concatenate([pool, base + picks]))


# A self-rollout ends where its inputs lie this many (group-averaged) stds from the data:
# what follows would teach nothing the data can correct.
ROLLOUT_FEATURE_Z = 60.0


class _Predictor:
    """A Network as the controller's predictor (``layout``, input statistics, ``predict``)."""

    def __init__(self, net, layout):
        self.net, self.layout = net, layout
        self.x_mean, self.x_std = net.x_mean, net.x_std

    def predict(self, x, direction, thrust):
        return self.net.predict(x, direction, thrust)


def _print_json(record):
    sys.stdout.write(json.dumps(record) + "\n")
    sys.stdout.flush()


def _watch_stdin(trainer):
    """Cancel the trainer when standard input closes or reads 'cancel' (the Blender job)."""
    def watch():
        for line in sys.stdin:
            if line.strip() == "cancel":
                break
        trainer.cancel()
    threading.Thread(target=watch, daemon=True).start()


def train_file(dataset_path, out, config, *, resume=False, stdin_cancel=False, auto_init=True):
    """Train on the dataset file and export to ``out``, printing JSON lines (the command
    line's ``train``); where it starts is ``finetune.start``'s (``auto_init``: small data
    fine-tunes the bundled model), said in a ``{"start": ..., "init": ...}`` record. Returns
    130 when cancelled (the best model so far is kept), else 0."""
    import signal

    from ..files import check_writable
    from ..motion.dataset import Dataset
    from .finetune import start
    from .report import report_paths

    for path in (out, checkpoint_path(out), *report_paths(out).values()):
        check_writable(path, "--out")
    if not os.fspath(out).lower().endswith(".onnx"):
        raise SwordBlockError(f"model file {out} must end in .onnx")
    ds = Dataset.load(dataset_path)
    config, note = start(ds, config, auto=auto_init)
    warning = small_data_message(len(ds), float(ds.layout.fps))
    if warning:
        _print_json({"warning": warning})
        print(f"swordblock train: warning: {warning}", file=sys.stderr, flush=True)
    _print_json({"start": note, "init": config.init})
    print(f"swordblock train: {note}", file=sys.stderr, flush=True)
    trainer = Trainer(ds, out, config, resume=resume, emit=_print_json,
                      source=os.path.basename(dataset_path))
    if stdin_cancel:
        _watch_stdin(trainer)
    if hasattr(signal, "SIGTERM") and threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGTERM, lambda *_: trainer.cancel())
    try:
        final = trainer.run()
    except KeyboardInterrupt:
        trainer.cancel()
        final = trainer.run()
    if final.get("model") is None:
        raise SwordBlockError("training stopped before the first epoch finished; no model written")
    return 130 if final["cancelled"] else 0
