"""Segmenters: propose object masks when the user gives none."""

from priorpose.segment.tabletop import TabletopSegmenter

__all__ = ["TabletopSegmenter"]
