"""The one place that imports cyclonedds, and the parts of it used beyond its public API.

cyclonedds is the optional ``dds`` extra: importing it here gives a one-line error naming the extra
when it is missing, instead of a ModuleNotFoundError deep in a traceback.

Beyond the public API (tests/ddsio/test_cyclonedds_private_api.py checks each on the installed
version; pyproject.toml admits only the 11.0 line they were checked on):

* ``_clayer.ddspy_take(reader_ref, mask, n)``: the raw CDR bytes (with their 4-byte encapsulation
  header) of each sample taken, which the public ``DataReader.take`` deserialises and discards. The
  record files keep exactly the bytes that arrived (PX4's padding bytes included).
* ``_clayer.ddspy_write(writer_ref, data)``: writes bytes we serialised ourselves, so that the record
  of a sent sample holds the very bytes sent, serialised once.
* ``Entity.__del__()``: cyclonedds deletes an entity only when the Python object is collected; the
  link closes deterministically by calling the finaliser itself (a later collection is a no-op).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

EXTRA_HINT = "pip install 'adaptive-allocation-companion[dds]'"

try:
    import cyclonedds  # noqa: F401
    from cyclonedds import _clayer
    from cyclonedds.core import InstanceState, SampleState, ViewState
except ImportError:
    raise ImportError(f"ddsio needs the optional cyclonedds package, which the base install leaves out: "
                      f"{EXTRA_HINT}") from None

__all__ = ["EXTRA_HINT", "TAKE_ANY_MASK", "delete_entity", "take_raw", "write_raw"]

#: Every sample, whatever its sample, view and instance state.
TAKE_ANY_MASK = SampleState.Any | ViewState.Any | InstanceState.Any


def take_raw(reader: Any, max_samples: int) -> Sequence[tuple[bytes, Any]]:
    """Take up to ``max_samples`` from ``reader``: ``(cdr_bytes_with_header, sample_info)`` pairs.

    Raises
    ------
    cyclonedds.core.DDSException
        If Cyclone returns an error code.
    """
    from cyclonedds.core import DDSException

    result = _clayer.ddspy_take(reader._ref, TAKE_ANY_MASK, max_samples)
    if isinstance(result, int):
        raise DDSException(result, f"taking from {reader!r}")
    return result


def write_raw(writer: Any, data: bytes) -> None:
    """Write serialised ``data`` (4-byte encapsulation header included) on ``writer``."""
    from cyclonedds.core import DDSException

    result = _clayer.ddspy_write(writer._ref, data)
    if result < 0:
        raise DDSException(result, f"writing on {writer!r}")


def delete_entity(entity: Any) -> None:
    """Delete a Cyclone entity (and its children) now rather than when Python collects it."""
    entity.__del__()
