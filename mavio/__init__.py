"""MAVLink I/O layer shared by ``sitl_stub`` and ``companion``.

Connection URLs (:mod:`mavio.url`), non-blocking asyncio links and a pymavlink
codec (:mod:`mavio.transport`), .tlog logging (:mod:`mavio.tlog`), STATUSTEXT
chunking (:mod:`mavio.statustext`) and the event loop both programs run on
(:mod:`mavio.eventloop`).
"""

from mavio.errors import LinkClosedError, LinkConfigError, TlogPathError
from mavio.tlog import TlogWriter, read_tlog, read_tlog_raw
from mavio.transport import Link, MavlinkCodec, load_dialect, open_link
from mavio.url import LinkAddress, parse_url

__all__ = [
    "Link",
    "LinkAddress",
    "LinkClosedError",
    "LinkConfigError",
    "MavlinkCodec",
    "TlogPathError",
    "TlogWriter",
    "load_dialect",
    "open_link",
    "parse_url",
    "read_tlog",
    "read_tlog_raw",
]
