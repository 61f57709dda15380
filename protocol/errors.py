"""Exceptions of the ``protocol`` package.

Everything ``protocol`` raises on bad input derives from :class:`ProtocolError`,
so a receiver loop can ``except ProtocolError`` (or the narrower
:class:`MessageError`), log the message and count the rejection.
"""

from __future__ import annotations


class ProtocolError(Exception):
    """Base class of every error raised by the protocol package."""


# --- configuration and the mission definition --------------------------------------------


class ConfigError(ProtocolError, ValueError):
    """A configuration value is missing, unknown, of the wrong type or out of range."""


class ScenarioError(ConfigError):
    """A scenario (mission definition) cannot be found or does not describe a valid world."""


# --- clocks --------------------------------------------------------------------------------


class ClockError(ProtocolError):
    """A clock was used in a way it does not support (e.g. a hold without a UAV id)."""


# --- geodesy -----------------------------------------------------------------------------


class GeodesyError(ProtocolError):
    """A geodetic or grid conversion got an invalid input (NaN, bad shape, bad frame)."""


class OutOfAreaError(GeodesyError):
    """A position lies outside the search area."""


# --- key expressions ---------------------------------------------------------------------


class KeyExprError(ProtocolError):
    """A Zenoh key expression, mission name or UAV id is invalid or foreign."""


# --- message codec -----------------------------------------------------------------------


class MessageError(ProtocolError):
    """A message could not be encoded or decoded; ``str(exc)`` says what was wrong."""


class TruncatedMessageError(MessageError):
    """Fewer bytes than the header or the declared payload needs."""


class OversizedMessageError(MessageError):
    """The message is larger than :data:`protocol.messages.MAX_MESSAGE_BYTES`."""


class BadMagicError(MessageError):
    """The bytes do not start with the swarm-search magic: not one of our messages."""


class UnknownVersionError(MessageError):
    """The schema version in the header is not one this code understands."""


class UnknownMessageTypeError(MessageError):
    """The message type code in the header is not known."""


class ChecksumError(MessageError):
    """The CRC32 in the header does not match the bytes: corruption in transit."""


class MalformedMessageError(MessageError):
    """The payload's structure is inconsistent (lengths, counts, trailing bytes)."""


class InvalidFieldError(MessageError):
    """A field's value is out of range, NaN where not allowed, or of the wrong shape."""


class NonFiniteFieldError(InvalidFieldError):
    """A float field is NaN or infinite (a detector reading's ``nan`` refusal)."""


class OutOfAreaCellError(InvalidFieldError):
    """A cell index lies outside the grid given as ``area_shape``."""


# --- MAVLink ------------------------------------------------------------------------------


class MavlinkError(ProtocolError):
    """Bad MAVLink helper input: unknown mode, invalid setpoint, unreadable key, bad URL."""


# --- zenoh set-up ------------------------------------------------------------------------


class ZenohSetupError(ProtocolError):
    """A Zenoh configuration is invalid or a session could not be opened."""
