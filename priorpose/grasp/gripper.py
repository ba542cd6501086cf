"""A parallel-jaw gripper described by the few numbers grasp planning needs."""

from __future__ import annotations

from dataclasses import dataclass

from priorpose.errors import InvalidInputError

__all__ = ["Gripper"]


@dataclass(frozen=True)
class Gripper:
    """A parallel-jaw gripper (all lengths in metres).

    Attributes:
        max_width: the largest opening between the finger pads.
        finger_depth: how far behind the TCP (against the approach axis) the object may reach
            before it touches the palm.
        pad_length: extent of a finger pad along the approach axis (z of the grasp frame).
        pad_width: extent of a finger pad along x of the grasp frame.
        clearance: the extra opening beyond the object's width when approaching, per side.
        name: a label for reports.
    """

    max_width: float = 0.08
    finger_depth: float = 0.036
    pad_length: float = 0.0185
    pad_width: float = 0.0175
    clearance: float = 0.005
    name: str = "parallel"

    def __post_init__(self) -> None:
        for k in ("max_width", "finger_depth", "pad_length", "pad_width"):
            if not float(getattr(self, k)) > 0:
                raise InvalidInputError(f"Gripper.{k} must be positive, got {getattr(self, k)}")
        if self.clearance < 0:
            raise InvalidInputError(f"Gripper.clearance must be >= 0, got {self.clearance}")

    @classmethod
    def panda(cls) -> Gripper:
        """The Franka Hand: 80 mm stroke; the palm is 37 mm behind the TCP (pad centres)."""
        return cls(max_width=0.08, finger_depth=0.036, pad_length=0.0185, pad_width=0.0175,
                   clearance=0.005, name="franka_hand")

    def fits(self, width: float) -> bool:
        """True if an object ``width`` m wide fits between the open fingers with clearance."""
        return 0.0 <= width <= self.max_width - 2 * self.clearance
