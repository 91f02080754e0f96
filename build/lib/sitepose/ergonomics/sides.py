"""Both sides of one assessment: REBA and RULA score each side and carry the worse forward."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Generic, TypeVar

T = TypeVar("T")

__all__ = ["BothSides"]


@dataclass(frozen=True)
class BothSides(Generic[T]):
    """The left and the right side's result; ``worse`` is the higher final score (right on a tie)."""

    left: T
    right: T

    @property
    def worse_side(self) -> str:
        return "left" if self.left.score > self.right.score else "right"

    @property
    def worse(self) -> T:
        return self.left if self.worse_side == "left" else self.right

    def to_dict(self) -> dict:
        return {**self.worse.to_dict(), "side": self.worse_side, "left": self.left.to_dict(),
                "right": self.right.to_dict()}
