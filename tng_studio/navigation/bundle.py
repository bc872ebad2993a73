"""Everything a navigator loads from a project: the shared encoder, the trajectory classifier, one
controller per vertex, the intersection recognisers, the graph with its distances, and a memory of
the recorded frames (pooled features and odometry) to say *where along* a trajectory an image was
taken — for the start of a plan and for a goal image.

Goals: :meth:`NavigationModels.goal` turns an image into a target vertex (``argmax g``), a place on
it (the recorded frame that matches the image best, by features and then keypoint geometry) and a
goal recogniser ``r`` calibrated on the recording around that place.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Literal, TypeVar

import numpy as np
import torch

from tng_studio.errors import TngError
from tng_studio.learning.controllers import Controller, load_controller
from tng_studio.learning.encoder import Encoder, EncoderOutput, load_encoder
from tng_studio.learning.features import TrainingError, load_pass_features
from tng_studio.learning.heads import ClassifierHead
from tng_studio.learning.models import load_classifier
from tng_studio.learning.recogniser import Confirmation, Features, FeatureSettings, Recogniser, RecogniserError, calibrate, describe
from tng_studio.navigation.planner import GraphEdge
from tng_studio.store import ProjectStore

if TYPE_CHECKING:
    from tng_studio.navigation.needs import RecognisesPlaces

ControllerKind = Literal["regression", "detection"]

GOAL_NEAR_M = (-0.8, 0.2)  # recorded frames this far before/after the goal's place show it (calibration positives)
GOAL_AWAY_M = 4.0  # frames further than this from the goal's place are elsewhere (negatives)...
# ...but only those the navigator could see while it looks for the goal: it consults a place's
# recogniser within this window of where the plan expects it (NavigatorSettings' defaults).
WINDOW_M = 4.0  # metres either side of the expected place...
WINDOW_FRACTION = 0.15  # ...or this fraction of the leg, whichever is larger (a leg is at most its vertex's length)
GOAL_NEGATIVE_MARGIN_M = 2.0  # negatives reach this much beyond the largest window (odometry drifts)
GOAL_CANDIDATES = 8  # recorded frames per pass most like the goal by features, verified by keypoints
GOAL_SCAN_M = 1.0  # ...and, unless one is a clear match, a recorded frame every this many metres (look-alike corridors)
GOAL_SURE_FACTOR = 3  # a clear match: this many times the recogniser's minimum inliers
GOAL_CANDIDATE_PROBABILITY = 0.05  # trajectories this likely by g are searched for the goal too (shared corridors)
GOAL_CORNER_M = 2.0  # how far past the goal's place the recording's turn is measured (Goal.turn_after)
APPROACH_REPLAY_M = 6.0  # how far before a place the recording is replayed to learn where its recogniser fires
CONFIRM_FRAMES = 2  # consecutive fires that recognise a place (as the navigator and the offline metrics)
GOALS_CACHED = 64  # placed goals kept per set of models (a goal is a few snapshots' keypoints)
FRAME_FEATURES_CACHED = 30_000  # recorded frames whose keypoints are kept between goals (about 8 KB each)


class NavigationError(TngError):
    """The project cannot be navigated (a model is missing, a goal is refused); the message says
    what to do."""


@dataclass(frozen=True)
class Memory:
    """The recorded frames of one trajectory: unit-length pooled features, and where they were taken
    and heading which way (odometry)."""

    features: np.ndarray  # (N, D) float32, L2-normalised
    at_m: np.ndarray  # (N,) odometry metres along the trajectory
    pass_ids: np.ndarray  # (N,)
    images: tuple[str, ...]  # (N,) project-relative image paths
    length_m: float  # median pass length
    theta: np.ndarray = field(default_factory=lambda: np.zeros(0))  # (N,) odometry heading, radians; empty: not kept

    def pass_length(self, pass_id: int) -> float:
        """Odometry metres of one pass (its last frame's distance)."""
        return float(self.at_m[self.pass_ids == pass_id].max())


_Gap = TypeVar("_Gap", float, np.ndarray)


def wrapped_gap(d: _Gap, length: float) -> _Gap:
    """``d`` (metres, or an array of them) folded into [-length/2, length/2): the signed gap along
    a closed trajectory (the planner treats every trajectory as a loop, see ``planner.along``)."""
    return (d + length / 2) % length - length / 2 if length > 0 else d


@dataclass(frozen=True)
class Goal:
    vertex: str
    at_m: float  # metres along the vertex where the goal image was taken (median over passes)
    probabilities: dict[str, float]  # g on the goal image
    recogniser: RecognisesPlaces
    image: np.ndarray
    approach_m: float = 0.0  # the recogniser is confirmed this many metres before the place (median over the recording)
    # Each likely trajectory searched for the goal: (passes that show it, passes, best inliers).
    matched: dict[str, tuple[int, int, int]] = field(default_factory=dict)
    # Radians the recording turns in the GOAL_CORNER_M past the place (median over passes, + left):
    # large for a goal just before a corner.
    turn_after: float = 0.0

    def describe(self) -> str:
        p = self.probabilities[self.vertex]
        others = [f"{v}: g {self.probabilities[v]:.2f}, {k}/{n} passes" for v, (k, n, _) in self.matched.items() if v != self.vertex]
        k, n, _ = self.matched.get(self.vertex, (0, 0, 0))
        shown = f", seen on {k}/{n} passes" if n else ""
        also = f" (also searched {'; '.join(others)})" if others else ""
        return (
            f"goal placed on {self.vertex} at {self.at_m:.1f} m, where its picture matches the recording (g = {p:.2f}{shown}){also}; "
            "recogniser needs "
            f"{self.recogniser.settings.min_inliers} inliers, fires {self.approach_m:.1f} m before the place"
        )


@dataclass
class NavigationModels:
    store: ProjectStore
    encoder: Encoder
    classifier: ClassifierHead
    classes: list[str]
    controllers: dict[str, Controller]
    controller_kind: ControllerKind
    recognisers: dict[tuple[str, str], Recogniser]
    edges: list[GraphEdge]
    memory: dict[str, Memory]
    people: Any = None  # the people head (learning.people.PeopleHead), or None: nobody is waited for
    _frame_features: dict[tuple[str, FeatureSettings], Features] = field(default_factory=dict, repr=False)
    _places: dict[float, Any] = field(default_factory=dict, repr=False)
    _goals: dict[str, Goal] = field(default_factory=dict, repr=False)

    @property
    def lengths(self) -> dict[str, float]:
        return {k: m.length_m for k, m in self.memory.items()}

    missing: tuple[str, ...] = ()  # models not trained, in words (load(require_all=False) leaves them out)

    @classmethod
    def load(
        cls, store: ProjectStore, controller: ControllerKind = "regression", encoder: Encoder | None = None, require_all: bool = True
    ) -> NavigationModels:
        """Load the latest model of every kind the navigator needs.

        With ``require_all`` (the experiments, ``tng-studio navigate``) every vertex needs a
        controller and every edge a recogniser. Without it (the studio) the vertices and edges
        whose models are missing are left out of the graph the navigator plans on, and
        :attr:`missing` names them: a goal on a trained trajectory can be reached before the rest
        of the project is trained.

        Raises:
            NavigationError: naming the missing models and the command that trains them.
        """
        encoder = encoder or load_encoder()
        size = (int(encoder.input_size[0]), int(encoder.input_size[1]))
        trajectories = store.trajectories()
        names = {t.id: t.name for t in trajectories}
        project = store.name
        classifier_model = store.current_model("classifier")
        if classifier_model is None:
            raise NavigationError(f"no trajectory classifier in {project!r}: tng-studio train --project {project} --kind classifier")
        classifier = load_classifier(store, classifier_model, encoder.id, size)
        classes = list(classifier_model.meta.get("classes", []))
        unknown = sorted(set(names.values()) - set(classes))
        if unknown:
            raise NavigationError(
                f"the classifier knows {', '.join(classes)} but not {', '.join(unknown)}: retrain it "
                f"(tng-studio train --project {project} --kind classifier)"
            )
        controllers: dict[str, Controller] = {}
        untrained = []
        for t in trajectories:
            record = store.current_model(controller, t.id)
            if record is None:
                untrained.append(t.name)
                continue
            controllers[t.name] = load_controller(store, record, encoder.id, size)
        if untrained and (require_all or not controllers):
            raise NavigationError(
                f"no {controller} controller for {', '.join(untrained)}: tng-studio train --project {project} --kind {controller}"
            )
        missing = [f"the {controller} controller of {v}" for v in untrained]
        recognisers: dict[tuple[str, str], Recogniser] = {}
        edges: list[GraphEdge] = []
        graph_edges = store.edges()
        recogniser_model = store.current_model("recogniser")
        if graph_edges and recogniser_model is None and require_all:
            raise NavigationError(f"no intersection recognisers in {project!r}: tng-studio train --project {project} --kind recogniser")
        entries = torch.load(store.root / recogniser_model.path, weights_only=True)["entries"] if graph_edges and recogniser_model else {}
        for e in graph_edges:
            label = f"{names[e.src]}->{names[e.dst]}"
            if names[e.src] not in controllers or names[e.dst] not in controllers:
                continue  # an edge into or out of an untrained vertex cannot be driven (named above)
            if label not in entries:
                if require_all:
                    raise NavigationError(f"edge {label} has no trained recogniser: tng-studio train --project {project} --kind recogniser")
                missing.append(f"the recogniser of {label}")
                continue
            rec = Recogniser.from_dict(entries[label]["recogniser"], store.load_image)
            if rec.gate is not None and rec.gate.encoder != encoder.id:
                raise NavigationError(
                    f"edge {label}: its recogniser's feature gate was trained on encoder {rec.gate.encoder!r}, this encoder is "
                    f"{encoder.id!r}; tng-studio train --project {project} --kind recogniser"
                )
            recognisers[(names[e.src], names[e.dst])] = rec
            if e.at_m is None:
                raise NavigationError(f"edge {label} has no position along {names[e.src]}; mark it again while driving a pass")
            approach = float(entries[label].get("approach_m", 0.0))
            edges.append(GraphEdge.of(e, names, approach))
        memory = {t.name: _memory(store, encoder.id, t.id, t.name) for t in trajectories}
        people_model = store.current_model("people")
        people = None
        if people_model is not None:
            from tng_studio.learning.people import load_people

            people = load_people(store, people_model, encoder.id, size)
        models = cls(store, encoder, classifier, classes, controllers, controller, recognisers, edges, memory, people)
        models.missing = tuple(missing)
        return models

    def needs(self, vertex: str) -> str | None:
        """Why a goal on ``vertex`` cannot be driven to with these models, or None."""
        if vertex in self.controllers:
            return None
        return (
            f"the goal is on {vertex}, whose {self.controller_kind} controller is not trained; "
            "train it (Train tab: Train what navigation needs)"
        )

    # ---- perception helpers -------------------------------------------------------------------

    def place_index(self, bin_m: float) -> Any:
        """The recorded frames sorted into the localiser's bins of ``bin_m`` metres, built once."""
        from tng_studio.navigation.localiser import PlaceIndex

        if bin_m not in self._places:
            self._places[bin_m] = PlaceIndex(self.memory, bin_m, edges=self.edges)
        return self._places[bin_m]

    def frame_features(self, rel: str, settings: FeatureSettings) -> Features:
        """Keypoints of the recorded frame at ``rel``, computed once: placing a goal reads hundreds of
        recorded frames, and the next goal on the same trajectory reads the same ones again."""
        key = (rel, settings)
        found = self._frame_features.get(key)
        if found is None:
            found = describe(self.store.load_image(rel), settings)
            if len(self._frame_features) >= FRAME_FEATURES_CACHED:
                self._frame_features.pop(next(iter(self._frame_features)))  # the oldest
            self._frame_features[key] = found
        return found

    def probabilities(self, encoded: EncoderOutput) -> dict[str, float]:
        p = self.classifier.probabilities(encoded.pooled)[0]
        return {c: float(v) for c, v in zip(self.classes, p, strict=True)}

    def goal(self, image: np.ndarray) -> Goal:
        """Target vertex, place and recogniser for a goal image, placed once per image (a goal clicked
        again is sent at once; placing one reads hundreds of recorded frames).

        See :meth:`place_goal`."""
        check_goal_image(image, self.encoder.input_size)
        key = hashlib.sha1(np.ascontiguousarray(image).tobytes()).hexdigest()
        found = self._goals.get(key)
        if found is None:
            found = self.place_goal(image)
            if len(self._goals) >= GOALS_CACHED:
                self._goals.pop(next(iter(self._goals)))
            self._goals[key] = found
        return found

    def place_goal(self, image: np.ndarray) -> Goal:
        """Target vertex, place and recogniser for a goal image.

        g says where to look first; the goal image's keypoints place it. Where routes share a
        corridor g may prefer one that only passes near the goal, and at a place two routes share,
        or a view unlike the rest of its route, g may be unsure of every trajectory: a picture of a
        taught place is still one. So every trajectory with ``g >= GOAL_CANDIDATE_PROBABILITY``
        (the best always) is searched by keypoints for the recorded frames that show the goal, the
        rest on the frames most like it by features, and the trajectory whose passes show it best
        (keypoint inliers per pass, 0 for a pass that does not show it; then g) is the target.

        Raises:
            NavigationError: the image has no keypoints to match, or no recorded frame of any
                trajectory matches it by keypoints (naming g's candidates).
        """
        check_goal_image(image, self.encoder.input_size)
        encoded = self.encoder.encode(image[None])
        probs = self.probabilities(encoded)
        ranked = sorted(probs.items(), key=lambda kv: -kv[1])
        try:
            probe = Recogniser.from_images([image])
        except RecogniserError as exc:
            raise NavigationError(f"goal image: {exc}") from exc
        q = encoded.pooled[0] / max(float(np.linalg.norm(encoded.pooled[0])), 1e-9)
        candidates = [v for k, (v, pv) in enumerate(ranked) if k == 0 or pv >= GOAL_CANDIDATE_PROBABILITY]
        found = {v: self._place_goal(probe, v, q) for v in candidates}
        # g can be sure and wrong where two corridors look alike (a classifier is trained to tell
        # trajectories apart, not places). The other trajectories are checked too, on the frames
        # most like the goal by features only (no scan): the place itself is among them when it
        # was recorded there.
        for v, _ in ranked:
            if v not in found:
                found[v] = self._place_goal(probe, v, q, full=False)
        placed = {v: f for v, f in found.items() if f[0]}
        if not placed:
            top = ", ".join(f"{k} {v:.2f}" for k, v in ranked[:3])
            raise NavigationError(
                f"goal image: no recorded frame of any trajectory matches it by keypoints (g's candidates: {top}); "
                "pick an image taken on a taught route with texture in view (posters, doors), or teach the route there again"
            )

        def evidence(v: str) -> tuple[float, float]:
            # Inliers per pass, a pass that does not show the goal counting 0: many passes seeing it
            # and seeing it well both count; a stray match on one pass of a neighbour does not win.
            return (sum(placed[v][2]) / len(np.unique(self.memory[v].pass_ids)), probs[v])

        vertex = max(placed, key=evidence)
        places, extra, _ = placed[vertex]
        m = self.memory[vertex]
        # One image is a narrow view of the place: the recorded frames that match it best (taken a
        # little to either side on other passes) join it as snapshots; calibration keeps the useful ones.
        positives, negatives = [], []
        # A look-alike further away than the navigator ever looks for the goal cannot stop it there,
        # so it does not set the threshold (a goal on a plain wall would otherwise be calibrated
        # against a textured corner far away and reject most of its own frames).
        seen_within = max(WINDOW_M, WINDOW_FRACTION * m.length_m) + GOAL_NEGATIVE_MARGIN_M
        for k, (rel, at, pid) in enumerate(zip(m.images, m.at_m, m.pass_ids, strict=True)):
            if int(pid) not in places or k == extra[int(pid)]:
                continue
            gap = wrapped_gap(at - places[int(pid)], m.pass_length(int(pid)))
            if GOAL_NEAR_M[0] <= gap <= GOAL_NEAR_M[1]:
                positives.append(self.frame_features(rel, probe.settings.features))
            elif GOAL_AWAY_M < abs(gap) <= seen_within and k % 3 == 0:
                negatives.append(self.frame_features(rel, probe.settings.features))
        snapshots = [image, *(self.store.load_image(m.images[i]) for i in extra.values())]
        names = ["goal", *(m.images[i] for i in extra.values())]
        try:
            recogniser = calibrate(snapshots, positives, negatives, names=names, keep=[0])
        except RecogniserError as exc:
            raise NavigationError(f"goal image: {exc}") from exc
        approach = self._approach(recogniser, m, places)
        matched = {
            v: (len(f[0]), len(np.unique(self.memory[v].pass_ids)), max(f[2], default=0))
            for v, f in found.items()
            if v in candidates or f[0]
        }
        # The place's median over passes, on a closed trajectory (0.2 m and 59.9 m are 0.3 m apart).
        ref = next(iter(places.values()))
        at_m = (ref + float(np.median([wrapped_gap(at - ref, m.length_m) for at in places.values()]))) % m.length_m
        return Goal(vertex, at_m, probs, recogniser, image, approach, matched, _turn_after(m, places))

    def _place_goal(
        self, probe: Recogniser, vertex: str, q: np.ndarray, full: bool = True
    ) -> tuple[dict[int, float], dict[int, int], list[int]]:
        """Where on ``vertex`` the goal image was taken, per pass: the recorded frames most like it
        by features, verified by keypoints. Returns (pass id -> metres along, pass id -> frame
        index in the vertex's memory, best inliers of each matched pass)."""
        m = self.memory[vertex]
        sim = m.features @ q
        places: dict[int, float] = {}
        extra: dict[int, int] = {}
        inliers_of: list[int] = []

        def inliers_at(i: int) -> tuple[int, int]:
            return probe.check_features(self.frame_features(m.images[i], probe.settings.features)).inliers, int(i)

        for pid in np.unique(m.pass_ids):
            idx = np.flatnonzero(m.pass_ids == pid)
            # Pooled features alone miss places in look-alike corridors (the frames most similar to
            # the goal can all be elsewhere), so the pass is also scanned by keypoints every
            # GOAL_SCAN_M metres, then the best place is refined frame by frame.
            candidates = idx[np.argsort(-sim[idx])[:GOAL_CANDIDATES]]
            inliers, i = max(inliers_at(int(k)) for k in candidates)
            if full and inliers < GOAL_SURE_FACTOR * probe.settings.min_inliers:  # not a clear match: scan the pass
                scan = idx[np.unique(np.searchsorted(m.at_m[idx], np.arange(m.at_m[idx][0], m.at_m[idx][-1], GOAL_SCAN_M)))]
                scan = np.setdiff1d(scan, candidates)
                inliers, i = max([(inliers, i), *(inliers_at(int(k)) for k in scan)])
                candidates = np.union1d(candidates, scan)
            near = idx[np.abs(m.at_m[idx] - m.at_m[i]) <= GOAL_SCAN_M]
            inliers, i = max([(inliers, i), *(inliers_at(int(k)) for k in near if k not in candidates)])
            if inliers >= probe.settings.min_inliers:
                places[int(pid)] = float(m.at_m[i])
                extra[int(pid)] = i
                inliers_of.append(inliers)
        return places, extra, inliers_of

    def _approach(self, recogniser: Recogniser, m: Memory, places: dict[int, float]) -> float:
        """How far before the place the recogniser is confirmed, replayed on the recorded passes."""
        offsets = []
        for pid, place in places.items():
            confirm = Confirmation(CONFIRM_FRAMES)
            idx = np.flatnonzero(m.pass_ids == pid)
            gaps = np.array([wrapped_gap(at - place, m.pass_length(pid)) for at in m.at_m[idx]])
            window = (gaps >= -APPROACH_REPLAY_M) & (gaps <= 1.0)
            for k, gap in sorted(zip(idx[window], gaps[window], strict=True), key=lambda kg: kg[1]):  # in driving order
                features = self.frame_features(m.images[k], recogniser.settings.features)
                if confirm.update(recogniser.check_features(features).fired):
                    offsets.append(-float(gap))
                    break
        return max(float(np.median(offsets)), 0.0) if offsets else 0.0


def _turn_after(m: Memory, places: dict[int, float]) -> float:
    """Radians the recorded passes turn over the :data:`GOAL_CORNER_M` past the goal's place, by
    odometry (per pass the largest heading change from the frame at the place; the median over
    passes; + left). 0 without headings."""
    if len(m.theta) != len(m.at_m):
        return 0.0
    turns = []
    for pid, place in places.items():
        idx = np.flatnonzero(m.pass_ids == pid)
        gaps = wrapped_gap(m.at_m[idx] - place, m.pass_length(pid))
        at = m.theta[idx[np.argmin(np.abs(gaps))]]
        after = m.theta[idx[(gaps > 0) & (gaps <= GOAL_CORNER_M)]]
        if len(after):
            change = np.angle(np.exp(1j * (after - at)))
            turns.append(float(change[np.argmax(np.abs(change))]))
    return float(np.median(turns)) if turns else 0.0


def check_goal_image(image: Any, input_size: tuple[int, int]) -> None:
    """A goal image is an RGB uint8 array the size of the camera's frames, ``input_size`` (H, W) (the
    studio's upload crops and resizes a picture to that). Raises NavigationError saying what it got."""
    h, w = (int(v) for v in input_size)
    if not isinstance(image, np.ndarray):
        raise NavigationError(f"goal image: expected an RGB image array ({h}, {w}, 3) of uint8, got a {type(image).__name__}")
    if image.dtype != np.uint8 or image.ndim != 3 or image.shape[2] != 3:
        raise NavigationError(
            f"goal image: expected an RGB image array ({h}, {w}, 3) of uint8, got shape {image.shape} of {image.dtype}; "
            "load PNG or JPEG pictures as RGB"
        )
    if image.shape[:2] != (h, w):
        raise NavigationError(
            f"goal image: {image.shape[1]}×{image.shape[0]} pixels, but the robot's camera takes {w}×{h}; "
            f"crop it to {w}:{h} and resize it to {w}×{h} first (the studio's upload does)"
        )


def _memory(store: ProjectStore, encoder_id: str, trajectory_id: int, name: str) -> Memory:
    passes = [p for p in store.passes(trajectory_id) if p.status == "complete"]
    if not passes:
        raise NavigationError(f"trajectory {name} has no complete pass; record one")
    feats: list[np.ndarray] = []
    at: list[float] = []
    theta: list[float] = []
    pids: list[int] = []
    images: list[str] = []
    for p in passes:
        try:
            pf = load_pass_features(store, encoder_id, p.id)
        except TrainingError as exc:
            raise NavigationError(f"{exc} (tng-studio train --project {store.name})") from exc
        frames = {f.id: f for f in store.frames(p.id)}
        feats.append(pf.pooled)
        at.extend(frames[int(i)].odom_distance for i in pf.frame_ids)
        theta.extend(frames[int(i)].odom_theta for i in pf.frame_ids)
        images.extend(frames[int(i)].image for i in pf.frame_ids)
        pids.extend([p.id] * len(pf.frame_ids))
    f = np.concatenate(feats).astype(np.float32)
    f /= np.maximum(np.linalg.norm(f, axis=1, keepdims=True), 1e-9)
    length = float(np.median([p.distance for p in passes]))
    return Memory(f, np.asarray(at), np.asarray(pids), tuple(images), length, np.asarray(theta))
