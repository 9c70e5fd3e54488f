"""NanoTrack v2's nets on ONNX Runtime instead of cv2.dnn (``nano.runtime``: "cv2" | "onnxruntime").

The same two ONNX files, the same crops, blobs, head decoding, window and penalties
(:mod:`.nanosearch` does all of that; only the forward passes move here). On this project's
CPUs ONNX Runtime runs a NanoTrack step's backbone + head in a fraction of cv2.dnn's time
(``benchmarks/bench_nanort.py``), with float differences of ~1e-5 in the score map.

Two things cv2.dnn forgives and ONNX Runtime does not:

* the backbone's input is declared 1x3x255x255, yet it encodes the 127 px exemplar (and the
  191 px crop of a 12x12 check) too: the graph's declared input/output sizes are made symbolic
  (:func:`free_spatial_dims`, a rewrite of the protobuf bytes in memory; the convolutions take
  any size, as cv2.dnn already relies on);
* the head's score-map reshape constant, rewritten by :func:`.nanosearch.head_for`'s bytes for a
  smaller map, is read the same way.

``onnxruntime`` is an optional import: asked for and missing, :func:`require_onnxruntime`
raises one line saying how to install it.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from drotrack_annotate.errors import DroTrackError, InputError

RUNTIMES = ("cv2", "onnxruntime")
#: ``$DROTRACK_NANO_RUNTIME`` overrides the preset's ``nano.runtime`` (a user without
#: onnxruntime, or a check of one runtime against the other, needs no new preset).
RUNTIME_ENV = "DROTRACK_NANO_RUNTIME"
#: onnxruntime's intra-op threads per session: 1, as measured best per step on a loaded 2-core
#: machine (bench_nanort.py: 2 threads gain little on these small convolutions and spin).
ORT_THREADS = 1
THREADS_ENV = "DROTRACK_ORT_THREADS"


class RuntimeMissing(DroTrackError):
    """The NanoTrack runtime asked for is not installed."""


def require_onnxruntime() -> Any:
    try:
        import onnxruntime
    except ImportError:
        raise RuntimeMissing(
            "nano.runtime=onnxruntime: the onnxruntime package is not installed "
            "(pip install onnxruntime==1.31.1, or set nano.runtime=cv2)"
        ) from None
    return onnxruntime


def ort_threads() -> int:
    """Intra-op threads: ``$DROTRACK_ORT_THREADS`` (a larger, quieter machine) else ORT_THREADS."""
    v = os.environ.get(THREADS_ENV, "")
    if not v:
        return ORT_THREADS
    if not v.isdigit() or not 1 <= int(v) <= 256:
        raise InputError(f"${THREADS_ENV}={v!r}: must be a whole number of threads, 1 to 256")
    return int(v)


def onnxruntime_available() -> bool:
    try:
        import onnxruntime  # noqa: F401
    except ImportError:
        return False
    return True


# --- protobuf wire format, just enough to make the graph's declared sizes symbolic ------------

def _varint(buf: bytes, i: int) -> tuple[int, int]:
    shift = result = 0
    while True:
        b = buf[i]
        i += 1
        result |= (b & 0x7F) << shift
        if not b & 0x80:
            return result, i
        shift += 7


def _enc_varint(v: int) -> bytes:
    out = bytearray()
    while True:
        b = v & 0x7F
        v >>= 7
        if v:
            out.append(b | 0x80)
        else:
            out.append(b)
            return bytes(out)


def _fields(buf: bytes) -> list[tuple[int, int, bytes]]:
    """(field number, wire type, the field's whole encoding) of one message's top-level fields."""
    out, i = [], 0
    while i < len(buf):
        start = i
        key, i = _varint(buf, i)
        num, wt = key >> 3, key & 7
        if wt == 0:
            _, i = _varint(buf, i)
        elif wt == 1:
            i += 8
        elif wt == 2:
            n, i = _varint(buf, i)
            i += n
        elif wt == 5:
            i += 4
        else:
            raise ValueError(f"unsupported protobuf wire type {wt}")
        out.append((num, wt, buf[start:i]))
    return out


def _payload(enc: bytes) -> bytes:
    """The bytes of a length-delimited field's value."""
    _, i = _varint(enc, 0)
    n, i = _varint(enc, i)
    return enc[i:i + n]


def _len_field(num: int, payload: bytes) -> bytes:
    return _enc_varint(num << 3 | 2) + _enc_varint(len(payload)) + payload


def _rewrite(buf: bytes, path: Sequence[set[int]], leaf: Any, drop: Sequence[set[int]] = ()) -> bytes:
    """``buf`` with every sub-message reached by ``path`` (field numbers, one set per level)
    replaced by ``leaf(payload)``, and the fields ``drop`` names at each level removed;
    everything else kept byte for byte."""
    if not path:
        return leaf(buf)
    out = bytearray()
    for num, wt, enc in _fields(buf):
        if drop and num in drop[0]:
            continue
        if wt == 2 and num in path[0]:
            out += _len_field(num, _rewrite(_payload(enc), path[1:], leaf, drop[1:]))
        else:
            out += enc
    return bytes(out)


def _symbolic_hw(shape: bytes) -> bytes:
    # TensorShapeProto: its dims (field 1) from the third on (H, W of NCHW) become named
    # parameters (Dimension.dim_param, field 2), which any size satisfies.
    out, k = bytearray(), 0
    for num, _, enc in _fields(shape):
        if num == 1 and k >= 2:
            out += _len_field(1, _len_field(2, f"d{k}".encode()))
        else:
            out += enc
        k += num == 1
    return bytes(out)


def free_spatial_dims(model: bytes) -> bytes:
    """The ONNX model's bytes with the height and width of every graph input and output made
    symbolic (ModelProto.graph -> input/output -> type -> tensor_type -> shape), and the
    intermediate shapes the simplifier recorded (GraphProto.value_info) dropped: they fix the
    sizes of the file's one input size, and ONNX Runtime infers them again from the input."""
    # ModelProto.graph = 7; GraphProto.input = 11, .output = 12, .value_info = 13;
    # ValueInfoProto.type = 2; TypeProto.tensor_type = 1; TypeProto.Tensor.shape = 2.
    return _rewrite(model, [{7}, {11, 12}, {2}, {1}, {2}], _symbolic_hw, [set(), {13}])


# --- a cv2.dnn.Net look-alike on an InferenceSession -----------------------------------------

class OrtNet:
    """The part of ``cv2.dnn.Net``'s interface :mod:`.nanosearch` uses (``setInput(blob,
    name)``, ``forward()`` / ``forward(names)``), on an ONNX Runtime session."""

    def __init__(self, model: bytes | Path, threads: int | None = None) -> None:
        ort = require_onnxruntime()
        raw = model.read_bytes() if isinstance(model, Path) else bytes(model)
        so = ort.SessionOptions()
        so.intra_op_num_threads = threads or ort_threads()
        so.inter_op_num_threads = 1
        so.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
        so.log_severity_level = 3  # no warnings on a user's terminal
        # A spinning worker thread burns the other engineers' / the UI's core for nothing.
        so.add_session_config_entry("session.intra_op.allow_spinning", "0")
        try:
            self.session = ort.InferenceSession(free_spatial_dims(raw), so, providers=["CPUExecutionProvider"])
        except Exception as e:  # noqa: BLE001 - onnxruntime's own exception classes derive from Exception only
            raise RuntimeError(f"onnxruntime: {str(e).strip().splitlines()[-1] if str(e).strip() else type(e).__name__}") from None
        self._inputs = [i.name for i in self.session.get_inputs()]
        self._outputs = [o.name for o in self.session.get_outputs()]
        self._feed: dict[str, np.ndarray] = {}

    def setInput(self, blob: np.ndarray, name: str = "") -> None:  # noqa: N802 (cv2's name)
        self._feed[name or self._inputs[0]] = np.ascontiguousarray(blob, dtype=np.float32)

    def forward(self, names: Sequence[str] | None = None) -> Any:
        out = self.session.run(list(names) if names else self._outputs[:1], self._feed)
        return tuple(out) if names else out[0]
