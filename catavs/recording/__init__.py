"""Recordings: MCAP files written and read back.

Layers, bottom up:

- :mod:`.core`: the MCAP file (a writer of encoded messages :class:`McapSink`, the reader
  :func:`iter_records`, :func:`read_metadata`, :func:`bag_info`, :func:`bag_recover`); knows
  nothing about message contents.
- :mod:`.typed`: our schemas' messages in and out (:class:`RunRecorder`, :func:`read_run`,
  :func:`read_messages`, :func:`recorded_messages`).
- :mod:`.topics`: THE table of topics (:func:`pipeline_keys`, :func:`sim_topics`).
- :mod:`.runs`: run files, a simulation run written (``write_run``) and a run's result read
  back (``result_from_recording``); import it from :mod:`catavs.recording.runs` (it needs the
  runners, which this package does not load).

The runtime's recorder service (:mod:`catavs.runtime.recorder`) writes through :class:`McapSink`.
"""

from .core import (
    COMPRESSIONS,
    MAX_CHUNK_BYTES,
    METADATA_NAME,
    McapSink,
    TruncatedRecordingWarning,
    bag_info,
    bag_recover,
    check_file,
    iter_records,
    read_metadata,
)
from .topics import ROBOTS, PipelineKeys, SimTopics, pipeline_keys, sim_topics
from .typed import RunMessage, RunRecorder, read_messages, read_run, recorded_messages

__all__ = [
    "COMPRESSIONS",
    "MAX_CHUNK_BYTES",
    "METADATA_NAME",
    "ROBOTS",
    "McapSink",
    "PipelineKeys",
    "RunMessage",
    "RunRecorder",
    "SimTopics",
    "TruncatedRecordingWarning",
    "bag_info",
    "bag_recover",
    "check_file",
    "iter_records",
    "pipeline_keys",
    "read_messages",
    "read_metadata",
    "read_run",
    "recorded_messages",
    "sim_topics",
]
