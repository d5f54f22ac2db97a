"""The fixed layout of an MCAP Message record, for the numpy paths that read (``alignment.mcap_fast``)
and write (``acquisition.mcap_chunks``) many messages at once."""

from __future__ import annotations

import numpy as np

MAGIC = b"\x89MCAP0\r\n"
MSG_HEADER = np.dtype(
    [
        ("opcode", "u1"),
        ("length", "<u8"),
        ("channel", "<u2"),
        ("sequence", "<u4"),
        ("log_time", "<u8"),
        ("publish_time", "<u8"),
    ]
)  # packed: 31 bytes, the payload follows
MSG_HEADER_SIZE = MSG_HEADER.itemsize
