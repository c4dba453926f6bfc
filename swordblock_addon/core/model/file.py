"""Read a SwordBlock model file back: check it, describe it, run it with onnxruntime."""

import json
import os

import numpy as np

from ..errors import SwordBlockError
from ..motion import features
from .onnx_export import DIRECTION, FORMAT, FORMAT_VERSION, INPUT, OUTPUT, THRUST

PREDICT_CHUNK = 1024  # rows per onnxruntime call: the graph holds (rows, K T hidden) blocks


def bundled_model_path():
    """The model shipped with the extension: ``assets/model.onnx`` inside the package of an
    installed extension (the build stages the repository's ``assets/`` there), else at the
    top of the repository (a checkout)."""
    package = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    installed = os.path.join(package, "assets", "model.onnx")
    if os.path.isfile(installed):
        return installed
    return os.path.join(os.path.dirname(package), "assets", "model.onnx")


class Model:
    """A loaded model: ``layout`` (features.Layout), ``meta`` (dict of the metadata, with
    ``training`` parsed), ``arch``, ``sets`` (directions), ``levels`` (thrust levels),
    ``hidden``, ``path``; ``predict``;
    ``initializers()`` (the graph's weight arrays by name) and ``x_mean`` / ``x_std`` (the
    training input statistics, float32 (in_dim,), for the controller's range check)."""

    def __init__(self, path, session, layout, meta, initializers=None):
        self.path = path
        self._session = session
        self.layout = layout
        self.meta = meta
        self.arch = meta["arch"]
        self.sets = int(meta.get("sets", 1))
        self.levels = int(meta.get("levels", 1))
        self.hidden = int(meta.get("hidden", 0))
        self._initializers = initializers

    def initializers(self):
        """{name: numpy array} of the graph's initializers (``x_mean``, ``x_std``, ``W0`` ..;
        see core/onnx_export.py), read once when the file was loaded."""
        if self._initializers is None:
            self._initializers = _read_initializers(self.path)
        return self._initializers

    @property
    def x_mean(self):
        """Mean of the training inputs, float32 (in_dim,); None if the file has none."""
        return self._statistic("x_mean")

    @property
    def x_std(self):
        """Standard deviation of the training inputs, float32 (in_dim,); None if none."""
        return self._statistic("x_std")

    def _statistic(self, name):
        value = self.initializers().get(name)
        return None if value is None else np.asarray(value, np.float32).reshape(-1)

    @classmethod
    def load(cls, path, threads=1):
        """Load and check ``path``; SwordBlockError for a missing, corrupt, foreign or newer
        file. ``threads``: onnxruntime intra-op threads (1: best for batch-1 steps)."""
        import onnx
        import onnxruntime as ort

        path = os.fspath(path)
        name = os.path.basename(path)
        if not os.path.isfile(path):
            raise SwordBlockError(f"model file {path} does not exist")
        try:
            with open(path, "rb") as f:
                data = f.read()
            proto = onnx.load_from_string(data)
        except Exception as err:  # protobuf raises its own DecodeError; any failure = not ONNX
            raise SwordBlockError(f"model {name} is not an ONNX file or is damaged ({err})") from None
        meta = {p.key: p.value for p in proto.metadata_props}
        if meta.get("format") != FORMAT:
            raise SwordBlockError(
                f"model {name} is an ONNX file but not a SwordBlock model (no SwordBlock metadata)")
        try:
            version = int(meta.get("format_version", ""))
        except ValueError:
            raise SwordBlockError(f"model {name} has no valid format version") from None
        if version > FORMAT_VERSION:
            raise SwordBlockError(
                f"model {name} has format version {version}, newer than this SwordBlock reads "
                f"({FORMAT_VERSION}); update the extension")
        if version < FORMAT_VERSION:
            raise SwordBlockError(
                f"model {name} has format version {version}, older than this SwordBlock reads "
                f"({FORMAT_VERSION}: a thrust input beside the direction); train it again")
        if "arch" not in meta or "layout" not in meta:
            raise SwordBlockError(f"model {name} lacks its architecture or layout metadata")
        layout = features.Layout.from_json(meta["layout"])
        try:
            meta["training"] = json.loads(meta.get("training") or "{}")
        except ValueError:
            raise SwordBlockError(f"model {name} has damaged training metadata") from None
        try:
            onnx.checker.check_model(proto)
            options = ort.SessionOptions()
            options.intra_op_num_threads = int(threads)
            options.inter_op_num_threads = 1
            session = ort.InferenceSession(data, options, providers=["CPUExecutionProvider"])
        except Exception as err:
            raise SwordBlockError(f"model {name} is damaged and cannot run ({err})") from None
        names_in = [i.name for i in session.get_inputs()]
        names_out = [o.name for o in session.get_outputs()]
        if names_in != [INPUT, DIRECTION, THRUST] or names_out != [OUTPUT]:
            raise SwordBlockError(
                f"model {name} has inputs {names_in} and outputs {names_out}; a SwordBlock model "
                f"has inputs ['{INPUT}', '{DIRECTION}', '{THRUST}'] and output ['{OUTPUT}']")
        return cls(path, session, layout, meta, initializers=_arrays(proto))

    def predict(self, x, direction, thrust):
        """Raw prediction (N, out_dim) float32 for features (N, in_dim), directions (N,) and
        thrusts (N,)."""
        x = np.ascontiguousarray(x, dtype=np.float32).reshape(-1, self.layout.in_dim)
        d = np.ascontiguousarray(direction, dtype=np.float32).reshape(-1)
        s = np.ascontiguousarray(thrust, dtype=np.float32).reshape(-1)
        if not len(x) == len(d) == len(s):
            raise ValueError(f"predict: {len(x)} feature rows but {len(d)} directions and "
                             f"{len(s)} thrusts")
        if len(x) <= PREDICT_CHUNK:
            return self._session.run(None, {INPUT: x, DIRECTION: d, THRUST: s})[0]
        return np.concatenate([self._session.run(None, {INPUT: x[i:i + PREDICT_CHUNK],
                                                        DIRECTION: d[i:i + PREDICT_CHUNK],
                                                        THRUST: s[i:i + PREDICT_CHUNK]})[0]
                               for i in range(0, len(x), PREDICT_CHUNK)])

    def fits(self, layout):
        """None if this model can drive a character of ``layout``; else SwordBlockError naming
        what differs (joints, parents, fps, layout version, roles)."""
        problem = self.layout.mismatch(layout, mine="the model", theirs="the character")
        if problem:
            raise SwordBlockError(f"model {os.path.basename(self.path)} does not fit: {problem}")


def _arrays(proto):
    from onnx import numpy_helper
    return {t.name: numpy_helper.to_array(t) for t in proto.graph.initializer}


def _read_initializers(path):
    """The initializers of the ONNX file ``path`` (for a Model made without them)."""
    import onnx
    try:
        return _arrays(onnx.load(os.fspath(path)))
    except Exception as err:  # noqa: BLE001 (protobuf raises its own DecodeError)
        raise SwordBlockError(f"model {path} cannot be read ({err})") from None
