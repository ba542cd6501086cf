"""Datasets: the NOCS file layout, synthetic generation, training samples and shards."""

from priorpose.data.nocs_format import (
    FrameRef,
    NocsFrame,
    NocsObject,
    ScanReport,
    list_frames,
    read_frame,
    scan,
    write_frame,
)

__all__ = [
    "FrameRef",
    "NocsFrame",
    "NocsObject",
    "ScanReport",
    "list_frames",
    "read_frame",
    "scan",
    "write_frame",
]
