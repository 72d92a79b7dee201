"""MAVLink I/O layer shared by ``sitl_stub`` and ``companion``.

Connection URLs (:mod:`mavio.url`), non-blocking asyncio links
(:mod:`mavio.transport`), a pymavlink codec (:mod:`mavio.codec`), .tlog logging (:mod:`mavio.tlog`), STATUSTEXT
chunking (:mod:`mavio.statustext`), and what both programs run on: the event loop
(:mod:`mavio.eventloop`) and the log format (:mod:`mavio.logsetup`).
"""

from mavio.codec import MavlinkCodec, load_dialect
from mavio.errors import LinkClosedError, LinkConfigError, TlogPathError
from mavio.tlog import TlogWriter, read_tlog
from mavio.transport import Link, open_link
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
]
