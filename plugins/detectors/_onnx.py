"""Opening an ONNX model with onnxruntime, the way both detector models are opened."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from suturekit.framework.errors import UsageError


def open_session(path: Path, threads: int, missing: str) -> Any:
    """An onnxruntime CPU session on ``path`` with ``threads`` intra-op threads (one inter-op, its
    warnings quiet). `UsageError` naming the file when it is missing (``missing`` says what
    then) or is not a model onnxruntime can load."""
    import onnxruntime as ort

    if not path.is_file():
        raise UsageError(f"{path}: {missing}")
    options = ort.SessionOptions()
    options.intra_op_num_threads = int(threads)
    options.inter_op_num_threads = 1
    options.log_severity_level = 3
    try:
        return ort.InferenceSession(str(path), sess_options=options, providers=["CPUExecutionProvider"])
    except Exception as exc:  # noqa: BLE001 - onnxruntime raises its own, undocumented types
        raise UsageError(f"{path}: not an ONNX model onnxruntime can load ({str(exc).splitlines()[0][:200]})") from None
