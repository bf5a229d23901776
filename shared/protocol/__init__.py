"""The wire protocol, sans-I/O: messages, their msgpack codec, the connection state
machines, and the server's per-client jitter buffer. docs/protocol.md is the reference."""

from pliant.shared.protocol.bandwidth import (
    EncodingReport,
    measure_array,
    measure_snapshots,
    measure_upstream,
)
from pliant.shared.protocol.codec import MAX_MESSAGE_BYTES, decode, encode
from pliant.shared.protocol.codes import ErrorCode
from pliant.shared.protocol.connection import ClientConnection, ServerConnection, State, broadcast
from pliant.shared.protocol.jitter import JitterBuffer, JitterStats, PlayoutStatus, Record
from pliant.shared.protocol.limits import Limits
from pliant.shared.protocol.messages import (
    PROTOCOL_VERSION,
    AvatarBodies,
    Bye,
    ContactEvent,
    Error,
    Hello,
    Message,
    Ping,
    PlayerId,
    Pong,
    PropPose,
    Refuse,
    Snapshot,
    Upstream,
    Welcome,
)
from pliant.shared.protocol.snapshot_encoding import SnapshotEncoding, SnapshotHistory
from pliant.shared.protocol.upstream_encoding import UpstreamEncoding, UpstreamHistory

__all__ = [
    "MAX_MESSAGE_BYTES",
    "PROTOCOL_VERSION",
    "AvatarBodies",
    "Bye",
    "ClientConnection",
    "ContactEvent",
    "EncodingReport",
    "Error",
    "ErrorCode",
    "Hello",
    "JitterBuffer",
    "JitterStats",
    "Limits",
    "Message",
    "Ping",
    "PlayerId",
    "PlayoutStatus",
    "Pong",
    "PropPose",
    "Record",
    "Refuse",
    "ServerConnection",
    "Snapshot",
    "SnapshotEncoding",
    "SnapshotHistory",
    "State",
    "Upstream",
    "UpstreamEncoding",
    "UpstreamHistory",
    "Welcome",
    "broadcast",
    "decode",
    "encode",
    "measure_array",
    "measure_snapshots",
    "measure_upstream",
]
