"""Error codes: the `code` of a ProtocolError, an Error message or a Refuse message."""

from __future__ import annotations

from enum import StrEnum


class ErrorCode(StrEnum):
    # The codec: a frame that does not decode.
    MALFORMED = "malformed"  # not msgpack, not a map, a missing or unknown field, bad bits
    BAD_TYPE = "bad_type"  # unknown message type, or a field of the wrong type
    BAD_SHAPE = "bad_shape"  # array sizes that disagree with each other or the mode
    NOT_FINITE = "not_finite"  # a NaN or an infinity
    OUT_OF_RANGE = "out_of_range"  # a number or a string length outside its range
    TOO_LARGE = "too_large"  # a frame above MAX_MESSAGE_BYTES, a batch above MAX_RECORDS
    VERSION_MISMATCH = "version_mismatch"  # "v" or Hello.protocol_version is not ours
    # The connection: a frame that decodes but is not allowed now.
    UNEXPECTED = "unexpected"  # wrong order or wrong direction (Upstream before Welcome)
    RATE_LIMITED = "rate_limited"  # frames arrive faster than the limits allow
    TOO_MANY_ERRORS = "too_many_errors"  # the connection is closed for repeated errors
    # The server application, in Refuse.
    BAD_TOKEN = "bad_token"
    ROOM_FULL = "room_full"
    ROOM_BUSY = "room_busy"  # too many joins under way: the message says when to retry
    BAD_AVATAR = "bad_avatar"
    UNKNOWN_AVATAR = "unknown_avatar"  # avatar_hash names no description the server knows
    UNKNOWN_ROOM = "unknown_room"
    BAD_RESUME = "bad_resume"  # resume_id names no waiting avatar of this room
    SERVER_ERROR = "server_error"
