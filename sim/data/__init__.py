"""highD-format recordings: reader/writer, synthetic generation with SUMO, the shipped sample."""

from sim.data.highd import (
    Carriageway,
    Recording,
    RecordingFiles,
    RecordingFormatError,
    find_recordings,
    read_folder,
    read_recording,
    write_recording,
)

__all__ = ["Carriageway", "Recording", "RecordingFiles", "RecordingFormatError", "find_recordings",
           "read_folder", "read_recording", "write_recording"]
