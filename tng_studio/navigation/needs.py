"""What the navigator needs of the learned models, as protocols.

:class:`~tng_studio.navigation.bundle.NavigationModels` (a project's trained models) is one
``NavigatorModels``; a test's stand-ins, which say exactly what g sees and where a place is
recognised, are others. The navigator and its perception read the models through these and nothing
else, so a stand-in that satisfies them is checked by the type checker like the real thing.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np

from sim.robot import Command

if TYPE_CHECKING:
    from tng_studio.learning.people import Person
    from tng_studio.learning.recogniser import Decision, Features
    from tng_studio.learning.recogniser.settings import RecogniserSettings
    from tng_studio.navigation.bundle import Memory
    from tng_studio.navigation.localiser import PlaceIndex
    from tng_studio.navigation.planner import GraphEdge


class Encodes(Protocol):
    def encode(self, images: np.ndarray) -> Any:
        """An encoder pass over a batch of camera images (``pooled``, and the maps the heads read)."""
        ...


class Drives(Protocol):
    def act(self, encoded: Any) -> Command:
        """The vertex controller's command for one encoded image."""
        ...


class Spreads(Protocol):
    def spread_if(self, min_inliers: int, hfov_deg: float | None = None) -> float | None:
        """How much further the frame's camera stands from the place than the snapshot's, or None
        with fewer than ``min_inliers`` inliers (:meth:`~tng_studio.learning.recogniser.PairMatch.spread_if`)."""
        ...


class RecognisesPlaces(Protocol):
    """An edge's intersection recogniser, or the goal's (:class:`~tng_studio.learning.recogniser.Recogniser`)."""

    @property
    def settings(self) -> RecogniserSettings: ...

    def screen(self, pooled: np.ndarray | None) -> Decision | None:
        """A refusal from the pooled features alone, or None: look at the keypoints."""
        ...

    def check(self, image: np.ndarray) -> Decision: ...

    def check_features(self, features: Features) -> Decision: ...

    def match(self, features: Features, snapshot: int = 0) -> Spreads: ...


class FindsPeople(Protocol):
    def detect(self, encoded: Any) -> Sequence[Sequence[Person]]:
        """The people in each image of an encoder pass."""
        ...


class NavigatorModels(Protocol):
    """Everything a trip reads of the models."""

    @property
    def encoder(self) -> Encodes: ...

    @property
    def controllers(self) -> Mapping[str, Drives]: ...

    @property
    def recognisers(self) -> Mapping[tuple[str, str], RecognisesPlaces]: ...

    @property
    def edges(self) -> Sequence[GraphEdge]: ...

    @property
    def lengths(self) -> Mapping[str, float]: ...

    @property
    def memory(self) -> Mapping[str, Memory]: ...

    @property
    def people(self) -> FindsPeople | None: ...

    def place_index(self, bin_m: float) -> PlaceIndex: ...

    def probabilities(self, encoded: Any) -> dict[str, float]: ...
