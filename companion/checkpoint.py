"""theta_hat checkpoints: JSON written atomically (temp file, fsync, rename).

A checkpoint records the frame it was learnt on and a fingerprint of the allocator's
virtual effectiveness matrix M_v (``M``, 3 x l, for moments; ``M_T``, 4 x l, for moments
and thrust), and ``theta_hat`` has the shape l x n_v; one that does not match the running frame, or that
cannot be parsed, is refused with :class:`CheckpointError` (the service logs it
and starts from zero: never fatal).
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import time
from pathlib import Path

import numpy as np

FORMAT = "companion-theta-checkpoint/1"


class CheckpointError(ValueError):
    """A checkpoint file is unreadable, corrupt or belongs to another frame."""


def fingerprint(M: np.ndarray) -> str:
    """Short hash of M (float64 little-endian bytes): same frame file, same fingerprint."""
    return hashlib.sha256(np.ascontiguousarray(M, dtype="<f8").tobytes()).hexdigest()[:16]


def write_atomic(path: Path, text: str) -> None:
    """Write ``text`` so that a reader sees the old file or the new one, never half of one."""
    path = Path(path)
    temporary = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    with temporary.open("w", encoding="utf-8") as handle:
        handle.write(text)
        handle.flush()
        os.fsync(handle.fileno())
    os.replace(temporary, path)
    directory = os.open(path.parent, os.O_RDONLY)
    try:
        os.fsync(directory)
    finally:
        os.close(directory)


def save_checkpoint(path: Path, theta_hat: np.ndarray, *, frame_name: str, M: np.ndarray, steps: int) -> None:
    data = {
        "format": FORMAT,
        "frame": frame_name,
        "M_fingerprint": fingerprint(M),
        "shape": list(theta_hat.shape),
        "theta_hat": theta_hat.tolist(),
        "steps": steps,
        "saved_unix_s": time.time(),
    }
    write_atomic(Path(path), json.dumps(data, indent=1))


def load_checkpoint(path: Path, *, frame_name: str, M: np.ndarray) -> np.ndarray:
    """theta_hat from ``path`` (shape (l, n_v) for ``M`` = M_v, n_v x l); raises CheckpointError
    saying what is wrong."""
    path = Path(path)
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise CheckpointError(f"checkpoint '{path}': cannot be read ({exc.strerror or exc})") from exc
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise CheckpointError(f"checkpoint '{path}': corrupt or truncated ({exc})") from exc
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        raise CheckpointError(f"checkpoint '{path}': not a {FORMAT} file")
    if data.get("frame") != frame_name or data.get("M_fingerprint") != fingerprint(M):
        raise CheckpointError(
            f"checkpoint '{path}': learnt on frame '{data.get('frame')}' (M {data.get('M_fingerprint')}), "
            f"this vehicle is '{frame_name}' (M {fingerprint(M)})"
        )
    try:
        theta = np.array(data["theta_hat"], dtype=float)
    except (KeyError, TypeError, ValueError) as exc:
        raise CheckpointError(f"checkpoint '{path}': theta_hat missing or not a matrix") from exc
    expected = (M.shape[1], M.shape[0])
    if theta.shape != expected or not all(math.isfinite(v) for v in theta.ravel()):
        raise CheckpointError(f"checkpoint '{path}': theta_hat must be a finite {expected[0]} x {expected[1]} matrix")
    return theta
