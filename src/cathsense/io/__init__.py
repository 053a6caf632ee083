"""Adapters for files: catheter configuration (TOML), recordings (CSV) and results.

Formats: CONVENTIONS.md, extended in docs/formats.md.
"""

from cathsense.io.config import ConfigError, load_config
from cathsense.io.recordings import (
    EMRecording,
    FBGRecording,
    RecordingError,
    read_em_csv,
    read_fbg_csv,
    read_reference,
    write_em_csv,
    write_fbg_csv,
)

__all__ = [
    "ConfigError",
    "EMRecording",
    "FBGRecording",
    "RecordingError",
    "load_config",
    "read_em_csv",
    "read_fbg_csv",
    "read_reference",
    "write_em_csv",
    "write_fbg_csv",
]
