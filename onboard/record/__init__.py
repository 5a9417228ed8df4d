"""MCAP recording: one file per mission, JSON channels with JSON Schema (see channels.py)."""

from onboard.record.channels import CHANNELS, TOPICS, ChannelSpec, Topic
from onboard.record.reader import Recording, read_recording, validate_recording
from onboard.record.writer import (
    McapRecorder,
    RecordingError,
    RecordingSummary,
    mission_metadata,
    package_versions,
)

__all__ = [
    "CHANNELS",
    "TOPICS",
    "ChannelSpec",
    "McapRecorder",
    "Recording",
    "RecordingError",
    "RecordingSummary",
    "Topic",
    "mission_metadata",
    "package_versions",
    "read_recording",
    "validate_recording",
]
