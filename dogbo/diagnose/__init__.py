"""Mismatch diagnosis: where a MuJoCo model and real recordings differ, and which physics is missing."""

from dogbo.diagnose.pipeline import diagnose, diagnose_recordings
from dogbo.diagnose.recordings import Recording, RecordingError, load_recording, write_recording

__all__ = ["diagnose", "diagnose_recordings", "Recording", "RecordingError", "load_recording", "write_recording"]
