"""Real-time pipeline: OpenIGTLink wire format, server and client, sources, engine, sinks.

- :mod:`.igtl`: message pack/unpack (no sockets), CRC-64, stream parser.
- :mod:`.server` / :mod:`.client`: threaded multi-client server, reconnecting client.
- :mod:`.sources`: interrogator interface + replay, EM replay, OpenIGTLink EM (PLUS names).
- :mod:`.engine`: EM alignment with staleness, drop policy, counters, status line.
- :mod:`.sinks`: OpenIGTLink publisher (POLYDATA, TRANSFORM, POINT, STRING), recorder.

See docs/streaming.md.
"""

from cathsense.stream.client import IGTLClient
from cathsense.stream.engine import (
    EngineCounters,
    ShapeMethod,
    StreamEngine,
    StreamFrame,
    align_em_live,
    process_sample,
    resolve_shape_method,
    select_pending,
)
from cathsense.stream.server import IGTLServer
from cathsense.stream.sinks import IGTLNames, IGTLSink, RecorderSink, frame_messages
from cathsense.stream.sources import (
    EMSample,
    FBGSample,
    IGTLEMSource,
    InterrogatorSource,
    ReplayEMSource,
    ReplayFBGSource,
    StreamClock,
    parse_em_map,
    parse_plus_name,
)

__all__ = [
    "EMSample",
    "EngineCounters",
    "FBGSample",
    "IGTLClient",
    "IGTLEMSource",
    "IGTLNames",
    "IGTLServer",
    "IGTLSink",
    "InterrogatorSource",
    "RecorderSink",
    "ReplayEMSource",
    "ReplayFBGSource",
    "ShapeMethod",
    "StreamClock",
    "StreamEngine",
    "StreamFrame",
    "align_em_live",
    "frame_messages",
    "parse_em_map",
    "parse_plus_name",
    "process_sample",
    "resolve_shape_method",
    "select_pending",
]
