"""MCAP recordings: the schemas and encodings, a writer that never blocks the control
loop, and a reader that also reads files a crash left unfinished."""

from carctl.record.reader import ParamEvent, Recording, RecordingError, Step, read_recording
from carctl.record.writer import McapRecorder, RecorderStats

__all__ = [
    "McapRecorder",
    "ParamEvent",
    "RecorderStats",
    "Recording",
    "RecordingError",
    "Step",
    "read_recording",
]
