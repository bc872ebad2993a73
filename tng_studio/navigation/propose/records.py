"""What the proposer hands out and saves: proposals (an edge with its snapshots, confidence and
warnings), their set for one run, and the error it raises."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any

from tng_studio.errors import TngError
from tng_studio.teach import TURNING


class ProposalError(TngError):
    """Proposing the graph is impossible (e.g. fewer than two recorded trajectories)."""


@dataclass(frozen=True)
class ProposalWarning:
    # "false-fire", "alongside" (look-alike places), "blank" (snapshots without keypoints), and for
    # the placement on the map "indirect" (tied by views through others) or "odometry-only"
    kind: str
    text: str
    picture: str  # path relative to the project folder


@dataclass
class Proposal:
    id: int
    src: str
    dst: str
    at_m: float  # odometry metres along src where the robot leaves it
    entry_m: float  # odometry metres along dst where it is entered
    turn: float  # radians from src's heading at the mark to dst's at the entry
    snapshot_frames: list[list[int]]  # frame ids: one list of images per snapshot (pass)
    confidence: float  # 0-1
    votes: int  # pass pairs on the map that found this meeting
    pairs: int  # verified view pairs that tie src and dst together on the map
    median_inliers: float  # of the view pairs behind the votes; the map's votes carry none (0)
    alongside_m: float  # how far src and dst run together after the mark (0 at a crossing)
    warnings: list[ProposalWarning] = field(default_factory=list)
    status: str = "proposed"  # proposed, accepted, or ambiguous (look-alike places, not proposed)

    mapped: bool = False  # found on the map of passes sharing odometry; False in files of the view-alignment proposer

    @property
    def kind(self) -> str:
        return "alongside" if abs(self.turn) <= TURNING else "crossing"

    @property
    def evidence(self) -> str:
        if self.mapped:
            return f"{self.votes} pass pair(s) on the odometry map; {self.pairs} view pair(s) tie {self.src} and {self.dst} together"
        return f"{self.votes} alignments of {self.pairs} matched views, median {self.median_inliers:.0f} inliers"


@dataclass
class ProposalSet:
    project: str
    created: float
    seconds: float
    samples: int
    verified: int
    candidates: int
    proposals: list[Proposal]
    timings: dict[str, float]
    ambiguous: list[Proposal] = field(default_factory=list)  # look-alike places: not proposed, shown with a picture

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)
