"""The TNG navigator: one ``step(observation) -> (command, event)`` per control period.

States (``NavEvent.state``)::

    localise --> follow --(next edge recognised)--> [turn] --> follow --> ... --> follow goal leg --> arrived
        ^          |  \\-- g disagrees with the plan, or the edge was not seen where expected --> localise
        |          \\---- detection controller unsure --> unsure (stopped) --> follow when sure again
        \\---- lost: g cannot tell the trajectory, or no plan (the event says why; it keeps trying)

* **localise**: stand still for a few frames, average the classifier ``g``; the vertex is the
  argmax, the place along it the recorded frame with the closest features; then **plan**
  (:func:`~tng_studio.navigation.planner.plan`, Dijkstra with recorded distances).
* **follow**: the active vertex's controller drives. Odometry counts the metres driven on the
  leg; the recogniser of the next edge is only consulted within a window around where the plan
  expects the intersection (``window_m`` or ``window_fraction`` of the leg, whichever is larger),
  which keeps repeated doors elsewhere from switching it, and costs nothing away from it. Within
  the window, the recogniser's feature gate (:mod:`~tng_studio.learning.place_gate`, on the pooled
  features this step already computed) decides first whether the keypoints are worth matching. A
  place is recognised on ``confirm_frames`` consecutive fires.
* **turn** (crossings, ``|turn| > turn_threshold_deg``): the edge stores the turn from the
  source's heading to the target's, measured when it was taught. The robot turns in place,
  measured by odometry, and stops turning once it has turned ``|turn| - turn_early_deg`` *and*
  the target vertex's classifier probability is at least ``turn_confident`` (or at ``|turn| +
  tolerance`` regardless). Alongside meetings switch controllers without stopping, just before
  the place (after their approach, below). A person who takes over during a turn and hands back
  (:meth:`Navigator.hand_back`) makes the navigator relocalise; an approach they interrupted
  goes on if they left the robot on its way, a leg it was following if they left it heading
  about as they found it. While a person drives (:meth:`Navigator.take_over`) the navigator
  watches but does not relocalise: that waits for the hand-back and a standing robot.
* **approach**: a goal or crossing is usually recognised a little before it is reached. How far
  before was measured by replaying the recording through its recogniser (``approach_m``: the goal
  when it is set, each edge when its recogniser is trained); the robot drives on that far by
  odometry, then turns (crossing) or switches controllers (alongside). At the goal it stops
  where the goal image's keypoints say the image was taken, or just past the match's best
  (:meth:`Navigator._goal_reached`).
* **arrived**: on the goal's vertex the goal recogniser replaces the edge's; once it is confirmed
  and approached the robot stops.

The navigator's inputs are the camera image and wheel odometry (:class:`sim.sim.Observation`);
ground truth never reaches it.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from sim.bullet import CameraSpec
from sim.geometry import wrap_angle
from sim.sim import STOP, Command, Observation, Odometry
from tng_studio.learning.recogniser import Confirmation, Decision, Recogniser, describe
from tng_studio.navigation.bundle import WINDOW_FRACTION, WINDOW_M, Goal, NavigationModels
from tng_studio.navigation.planner import GraphEdge, Leg, Plan, PlanError, plan

APPROACH_MIN_M = 0.05  # a place recognised less than this before it is reached is acted on at once
ALONGSIDE_LEAD_M = 0.7  # controllers are switched this far before an alongside meeting's place (Navigator._ahead)
GOAL_SPREAD_INLIERS = 12  # inliers with the goal image that measure how far it still is (PairMatch.spread)...
CAMERA_HFOV_DEG = CameraSpec().hfov_deg  # ...turned first to the goal image's heading (a turned view reads nearer)
GOAL_SPREAD_READINGS = 6  # ...this many of them, over at least GOAL_SPREAD_SPAN_M of the approach, place the goal
GOAL_SPREAD_SPAN_M = 0.5
GOAL_SPREAD_KEPT = 40  # the line is fitted to the last this many (a robot held still by a person adds one a frame)
# The line's slope is held to 4.3-9.8 metres a unit of spread: 6.5 (the office's calibration in
# propose.calibrate_views gives 5.6-7.1) over or times 1.5. Readings taken while the robot still
# turns into a corridor fall faster than the metres (measured, Table 2 seed 1 T1->T4: 3 m a unit,
# and the robot stopped 1.1 m short).
GOAL_SPREAD_DEPTH_M = (4.3, 9.8)
# The line places the goal only while its readings agree with it: their median distance from it at
# most this (measured on Table 2 goal approaches: at most 0.048 where the line stopped the robot,
# on 133 of them; on seed 0 T2->T5, readings scattered 0.1-0.15 about their line put the goal 0.5 m
# behind the robot when it was 1.67 m ahead).
GOAL_SPREAD_AGREE = 0.08
GOAL_ZONE_M = 0.7  # on the goal's approach, from this far before where the recording says it is reached (approach_m)...
GOAL_PAST_PEAK_M = 0.35  # ...the robot stops once the match has not improved for this far...
GOAL_EXTEND_M = 2.0  # ...or this far beyond where the recording says it should be (approach_m), whichever is first
# A goal just before a corner (the recording turns GOAL_CORNER_DEG within bundle.GOAL_CORNER_M past
# it): once the robot has turned GOAL_TURNED_DEG that way since its approach began it is in the
# corner, past the goal, and stops (measured, Table 2 seed 2 T3->T1 on the proposed graph: the goal
# recognised at its place, the match went on improving into the corner, and the robot stopped 0.96
# m past it; stopped at 20 degrees, 0.67 m past).
GOAL_CORNER_DEG = 45.0
GOAL_TURNED_DEG = 20.0
GOAL_BEHIND_M = 1.0  # localised on the goal's vertex at most this far past it, with the goal in view: arrived
APPROACH_RESUME_DEG = 20.0  # an approach a person interrupted goes on if they left the robot turned less than this...
APPROACH_RESUME_M = 1.0  # ...and no further than this past where it was to stop or turn
PERSON_TURNED_DEG = 60.0  # a person who hands back the robot turned more than this from where they took it drove it through a turn
# Localising after a hand-back, the robot is looked for this far either side of where odometry puts
# it (the leg it was on, or the trajectory its edge leads to, plus the metres driven since).
HANDED_BACK_WINDOW_M = 5.0

LOCALISE, FOLLOW, APPROACH, TURN, ARRIVED, UNSURE, LOST = "localise", "follow", "approach", "turn", "arrived", "unsure", "lost"


@dataclass(frozen=True)
class NavigatorSettings:
    localise_frames: int = 5  # frames averaged while standing still to localise
    min_localise_probability: float = 0.6  # below: lost, the event names the candidates
    window_m: float = WINDOW_M  # recognisers are consulted this many metres either side of the expected place...
    window_fraction: float = WINDOW_FRACTION  # ...or this fraction of the leg, whichever is larger (goals are calibrated for these)
    confirm_frames: int = 2  # consecutive recogniser fires that recognise a place
    disagree_s: float = 4.0  # g prefers another vertex for this long: relocalise and replan
    disagree_probability: float = 0.85  # ...with at least this smoothed probability
    smoothing_s: float = 1.0  # time constant of the smoothed g
    grace_s: float = 3.0  # after a switch, g is not checked against the plan for this long
    turn_threshold_deg: float = 30.0  # larger turns at an edge are made in place
    turn_rate: float = 1.0  # rad/s while turning in place
    turn_tolerance_deg: float = 20.0  # without a confident g the turn goes on to |turn| + this
    # A confident g may end the turn this much before |turn|. Wheel odometry over-counts a turn in
    # place (the wheels slip: 79° counted for 72° turned, in the walkthrough), so the full count is
    # already short; a controller taught on a few clean passes does not correct what is left.
    turn_early_deg: float = 0.0
    turn_confident: float = 0.6  # g of the target vertex that ends a turn
    max_relocalisations: int = 6


@dataclass(frozen=True)
class NavEvent:
    """Everything the navigator decided in one step (the CLI logs these; the studio draws them)."""

    step: int
    t: float
    state: str
    vertex: str | None
    plan: tuple[str, ...]
    leg: int
    command: tuple[float, float]
    message: str
    probabilities: dict[str, float]
    leg_travelled_m: float
    leg_expected_m: float | None
    recogniser: dict[str, Any] | None = None  # what: edge label or "goal", inliers, need, fired, reason
    detection: dict[str, Any] | None = None  # box, confidence, error, unsure (detection controllers)

    def to_dict(self) -> dict[str, Any]:
        return {k: getattr(self, k) for k in self.__dataclass_fields__}


@dataclass
class _Leg:
    leg: Leg
    start_m: float  # odometry distance when the leg began


@dataclass
class Navigator:
    models: NavigationModels
    goal: Goal
    settings: NavigatorSettings = field(default_factory=NavigatorSettings)

    def __post_init__(self) -> None:
        self.state = LOCALISE
        self.message = "localising"
        self.plan: Plan | None = None
        self.leg_index = 0
        self.current: _Leg | None = None
        self.relocalisations = 0
        self._seen: deque[tuple[np.ndarray, np.ndarray]] = deque()
        self._smoothed: np.ndarray | None = None
        self._disagree_since: float | None = None
        self._leg_started_t = 0.0
        self._confirm = Confirmation(self.settings.confirm_frames)
        self._turn_from: float | None = None
        self._turn_target: float = 0.0
        self._approach_heading = 0.0  # odometry heading where the approach began
        # Metres driven forward since, step by step along the robot's heading (_advance): round a
        # corner too (a goal just past one); a person who backed the robot out took those back.
        self._approach_done = 0.0
        self._approach_m = 0.0
        self._goal_inliers: deque[int] = deque(maxlen=3)  # the goal's last matches on its approach
        # (metres approached, the goal image's spread) on its approach, the last GOAL_SPREAD_KEPT
        self._goal_spreads: deque[tuple[float, float]] = deque(maxlen=GOAL_SPREAD_KEPT)
        self._goal_best, self._goal_best_at = -1.0, 0.0  # their best median, and metres approached there
        self._odometry: Odometry | None = None  # the last step's
        self.person_driving = False  # between take_over and hand_back
        self._taken_theta: float | None = None  # odometry heading when the person took over
        # vertex -> metres along it where odometry put the robot when it was handed back, and the
        # odometry distance then: the next localisation looks near there (_odometry_places)
        self._expected: dict[str, float] = {}
        self._expected_at = 0.0

    @property
    def vertex(self) -> str | None:
        return self.current.leg.vertex if self.current else None

    def step(self, observation: Observation) -> tuple[Command, NavEvent]:
        """Decide the next command from the camera image and wheel odometry."""
        if not isinstance(observation, Observation):
            raise TypeError(f"Navigator.step takes a sim.sim.Observation (camera image and odometry), got {type(observation).__name__}")
        encoded = self.models.encoder.encode(observation.image[None])
        probs = self.models.probabilities(encoded)
        self._smooth(np.array([probs[c] for c in self.models.classes]), observation.t)
        rec_info: dict[str, Any] | None = None
        det_info: dict[str, Any] | None = None
        command = STOP
        odo = observation.odometry
        if self.state == APPROACH and self._odometry is not None:
            self._approach_done += _advance(self._odometry, odo)
        self._odometry = odo
        if self.state in (LOCALISE, LOST) and self.person_driving:
            # Frames of a robot a person is driving place it where it was, not where it is
            # (measured: 0.5 m short, and a goal passed): localise once they hand it back.
            self._seen.clear()
            self.message = f"{self.message.split(';')[0]}; localising once the person hands back"
        elif self.state in (LOCALISE, LOST):
            command = self._localise(encoded.pooled[0], probs, observation)
        elif self.state == TURN:
            command = self._turn(probs, observation)
        elif self.state == APPROACH:
            assert self.current is not None
            leg = self.current.leg
            command = self.models.controllers[leg.vertex].act(encoded)
            if leg.edge is None:
                rec = self.goal.recogniser
                features = describe(observation.image, rec.settings.features)
                decision = rec.check_features(features)
                rec_info = self._rec_info(decision, "goal", leg)
                spread = rec.match(features, 0).spread_if(GOAL_SPREAD_INLIERS, CAMERA_HFOV_DEG)
                if self._goal_reached(decision.inliers, spread, self._approach_done):
                    command = self._recognised(leg, observation)
            elif self._approach_done >= self._approach_m:
                if self._turns(leg.edge):
                    command = self._recognised(leg, observation)
                else:
                    self._recognised(leg, observation)  # alongside: the next controller takes over next step, no stop
        elif self.state in (FOLLOW, UNSURE):
            assert self.current is not None
            leg = self.current.leg
            controller = self.models.controllers[leg.vertex]
            command = controller.act(encoded)
            det_info = _detection_info(controller)
            if det_info is not None and det_info.get("unsure"):
                self.state, self.message = UNSURE, f"unsure on {leg.vertex}: {det_info.get('reason', 'low confidence')}; stopped"
                command = STOP
            else:
                self.state = FOLLOW
                travelled = odo.distance - self.current.start_m
                window = max(self.settings.window_m, self.settings.window_fraction * leg.distance_m)
                if travelled >= leg.distance_m - window:
                    decision, what = self._check(observation.image, encoded.pooled[0], leg)
                    rec_info = self._rec_info(decision, what, leg)
                    if self._confirm.update(decision.fired):
                        ahead = self._ahead(leg)
                        if leg.edge is None or self._turns(leg.edge) or ahead > APPROACH_MIN_M:
                            # The goal, a crossing, or a meeting recognised well before its place: go
                            # on to the place, then stop, turn or switch controllers.
                            self.state = APPROACH
                            self._approach_heading = odo.theta
                            self._approach_done = 0.0
                            self._approach_m = ahead
                            self.message = f"{what} recognised ({decision.inliers} inliers); {self._approach_m:.1f} m to go"
                            self._goal_inliers.clear()
                            self._goal_spreads.clear()
                            self._goal_best = -1.0
                            if leg.edge is None:
                                self._goal_reached(decision.inliers, None, 0.0)
                            elif self._approach_m <= APPROACH_MIN_M:
                                command = self._recognised(leg, observation)
                        else:
                            self._recognised(leg, observation)  # alongside: the next controller takes over next step, no stop
                    elif travelled > leg.distance_m + window and not self.person_driving:
                        where = f"{window:.1f} m of where the plan expects it ({leg.distance_m:.1f} m)"
                        self._relocalise(f"{what} not recognised within {where}")
                        command = STOP
                if self.state == FOLLOW and self.person_driving:
                    self._disagree_since = None  # where they drive it is theirs to choose
                elif self.state == FOLLOW:
                    self._check_agreement(leg.vertex, observation.t)
                    if self.state != FOLLOW:
                        command = STOP
        leg_now = self.current.leg if self.current else None
        event = NavEvent(
            step=observation.step,
            t=observation.t,
            state=self.state,
            vertex=self.vertex,
            plan=tuple(self.plan.vertices) if self.plan else (),
            leg=self.leg_index,
            command=(command.v, command.w),
            message=self.message,
            probabilities=probs,
            leg_travelled_m=(odo.distance - self.current.start_m) if self.current else 0.0,
            leg_expected_m=leg_now.distance_m if leg_now else None,
            recogniser=rec_info,
            detection=det_info,
        )
        return command, event

    # ---- states -------------------------------------------------------------------------------

    def _localise(self, pooled: np.ndarray, probs: dict[str, float], obs: Observation) -> Command:
        s = self.settings
        self._seen.append((pooled, np.array([probs[c] for c in self.models.classes])))
        if len(self._seen) < s.localise_frames:
            self.message = f"localising ({len(self._seen)}/{s.localise_frames} frames)"
            return STOP
        mean_p = np.mean([p for _, p in self._seen], axis=0)
        mean_f = np.mean([f for f, _ in self._seen], axis=0)
        self._seen.clear()
        expected, self._expected = self._expected, {}  # for this localisation only
        driven = obs.odometry.distance - self._expected_at  # by a person while localising waited
        order = np.argsort(-mean_p)
        vertex = self.models.classes[int(order[0])]
        if mean_p[order[0]] < s.min_localise_probability:
            top = ", ".join(f"{self.models.classes[int(i)]} {mean_p[i]:.2f}" for i in order[:3])
            self.state, self.message = LOST, f"lost: cannot tell the trajectory (g: {top}); drive me onto a taught route"
            return STOP
        if vertex in expected:
            at = self.models.locate(vertex, mean_f, near=expected[vertex] + driven, window=HANDED_BACK_WINDOW_M)
        else:
            at = self.models.locate(vertex, mean_f)
        past = at - self.goal.at_m
        if vertex == self.goal.vertex and 0.0 <= past <= GOAL_BEHIND_M and self.goal.recogniser.check(obs.image).fired:
            # Just past the goal (a person drove it there, or the approach overran), and it is in
            # view: here is where it was to stop; a plan from here would be a lap of the building.
            self.state, self.message = ARRIVED, f"arrived: localised {past:.1f} m past the goal on {vertex}, and the goal is recognised"
            return STOP
        try:
            self.plan = plan(self.models.edges, self.models.lengths, (vertex, at), (self.goal.vertex, self.goal.at_m))
        except PlanError as exc:
            self.state, self.message = LOST, f"no plan: {exc}"
            return STOP
        self.leg_index = 0
        self._start_leg(obs)
        near = f", within {HANDED_BACK_WINDOW_M:.0f} m of where odometry puts it" if vertex in expected else ""
        self.message = f"on {vertex} at {at:.1f} m (g {mean_p[order[0]]:.2f}{near}); plan {self.plan.describe()}"
        return STOP

    def _start_leg(self, obs: Observation) -> None:
        assert self.plan is not None
        self.current = _Leg(self.plan.legs[self.leg_index], obs.odometry.distance)
        self.state = FOLLOW
        self._confirm.reset()
        self._leg_started_t = obs.t
        self._disagree_since = None
        self._smoothed = None

    def _recogniser(self, leg: Leg) -> Recogniser:
        if leg.edge is None:
            return self.goal.recogniser
        return self.models.recognisers[(leg.edge.src, leg.edge.dst)]

    def _check(self, image: np.ndarray, pooled: np.ndarray, leg: Leg) -> tuple[Decision, str]:
        """The leg's recogniser on this frame: its feature gate first (the pooled features this step
        already has), keypoints only when the frame looks like the place."""
        rec = self._recogniser(leg)
        what = "goal" if leg.edge is None else f"{leg.edge.src}->{leg.edge.dst}"
        screened = rec.screen(pooled)
        if screened is not None:
            return screened, what
        return rec.check_features(describe(image, rec.settings.features)), what

    def _rec_info(self, decision: Decision, what: str, leg: Leg) -> dict[str, Any]:
        return {
            "what": what,
            "inliers": decision.inliers,
            "need": self._recogniser(leg).settings.min_inliers,
            "fired": decision.fired,
            "reason": decision.reason,
        }

    def _recognised(self, leg: Leg, obs: Observation) -> Command:
        assert self.plan is not None
        if leg.edge is None:
            self.state, self.message = ARRIVED, f"arrived: goal recognised on {leg.vertex}"
            return STOP
        e = leg.edge
        self.leg_index += 1
        if self._turns(e):
            self.state = TURN
            self._turn_from = obs.odometry.theta
            self._turn_target = e.turn
            self.message = f"at {e.src}->{e.dst}: turning {math.degrees(e.turn):+.0f} degrees onto {e.dst}"
            return Command(0.0, math.copysign(self.settings.turn_rate, e.turn))
        self._start_leg(obs)
        self.message = f"at {e.src}->{e.dst}: following {e.dst}"
        return STOP

    def _turn(self, probs: dict[str, float], obs: Observation) -> Command:
        assert self.plan is not None and self._turn_from is not None
        s = self.settings
        target = self.plan.legs[self.leg_index].vertex
        turned = abs(wrap_angle(obs.odometry.theta - self._turn_from))
        need = abs(self._turn_target)
        tol, early = math.radians(s.turn_tolerance_deg), math.radians(s.turn_early_deg)
        if (turned >= need - early and probs.get(target, 0.0) >= s.turn_confident) or turned >= need + tol:
            self._start_leg(obs)
            self.message = f"turned {math.degrees(turned):.0f} degrees; following {target} (g {probs.get(target, 0.0):.2f})"
            return STOP
        self.message = f"turning onto {target}: {math.degrees(turned):.0f} of {math.degrees(need):.0f} degrees"
        return Command(0.0, math.copysign(s.turn_rate, self._turn_target))

    def _goal_reached(self, inliers: int, spread: float | None, approached: float) -> bool:
        """Whether to stop on the goal's approach. The goal is recognised a little before it is
        reached, how far varies (the robot is not where the recording was: measured 0.1 and 2.0 m
        against 0.6 and 1.2 replayed). Where the goal image matches well the match says how far
        it still is: its inliers spread less in this frame than in the goal image while the goal
        is ahead, in proportion to the metres left (``spread``, measured with the frame turned to
        the goal image's heading; None below :data:`GOAL_SPREAD_INLIERS`). A robust line through
        the spreads so far against the metres approached (Theil-Sen: single frames are off by
        0.1) says where they reach 0; the robot stops there. Without enough of them (a plain
        wall), from :data:`GOAL_ZONE_M` before the replayed distance it drives on while the
        match's inliers improve (the median of the last three frames: single frames drop out)
        and stops once they have not for
        :data:`GOAL_PAST_PEAK_M`. A goal just before a corner: once the robot has turned into it
        (:data:`GOAL_TURNED_DEG`). At the latest :data:`GOAL_EXTEND_M` past the replayed distance."""
        self._goal_inliers.append(int(inliers))
        if spread is not None:
            self._goal_spreads.append((approached, spread))
        if approached >= self._approach_m + GOAL_EXTEND_M:
            return True
        at = _zero_crossing(self._goal_spreads)
        if at is not None:
            self.message = f"goal recognised; its image says it is {at - approached:.1f} m ahead"
            return approached >= at
        turned = wrap_angle(self._odometry.theta - self._approach_heading) if self._odometry is not None else 0.0
        corner = self.goal.turn_after
        if abs(corner) >= math.radians(GOAL_CORNER_DEG) and turned * corner > 0 and abs(turned) >= math.radians(GOAL_TURNED_DEG):
            self.message = f"goal recognised; turned {math.degrees(abs(turned)):.0f} degrees into the corner past it"
            return True
        score = float(np.median(self._goal_inliers))
        if approached < self._approach_m - GOAL_ZONE_M:
            self.message = f"goal recognised; {self._approach_m - approached:.1f} m to go"
            return False
        if score >= self._goal_best:
            self._goal_best, self._goal_best_at = score, approached
        since = approached - self._goal_best_at
        self.message = f"goal recognised; match {score:.0f} inliers, best {self._goal_best:.0f} {since:.2f} m ago"
        return since >= GOAL_PAST_PEAK_M

    def _ahead(self, leg: Leg) -> float:
        """Metres from where ``leg``'s place is recognised to where the robot acts on it: the replayed
        ``approach_m``; for a meeting it runs on into (alongside) up to :data:`ALONGSIDE_LEAD_M`
        less. Switched where recognised, T4's controller took over 3.6 m before T4 began, in T3's
        corridor, g said T3 and the robot relocalised; switched at the place, a source already
        turning away in a driven corner (it begins about 0.7 m before the line's) hands over a
        robot that turns on."""
        if leg.edge is None:
            return self.goal.approach_m
        if self._turns(leg.edge):
            return leg.edge.approach_m
        return max(leg.edge.approach_m - ALONGSIDE_LEAD_M, 0.0)

    def _turns(self, edge: GraphEdge) -> bool:
        """Whether the robot turns in place at ``edge`` (a crossing), rather than running on into
        the next trajectory (alongside)."""
        return abs(math.degrees(edge.turn)) > self.settings.turn_threshold_deg

    def take_over(self) -> None:
        """A person starts driving the robot; its commands are not used until :meth:`hand_back`.
        The navigator goes on watching: odometry counts their driving, a place recognised is
        acted on (an approach, a turn counted). It starts no relocalisation while they drive: not
        when a place was not seen where expected (they may have driven through it), not when ``g``
        disagrees with the plan, and a localisation waits for the hand-back."""
        self.person_driving = True
        self._taken_theta = self._odometry.theta if self._odometry is not None else None

    def hand_back(self) -> None:
        """A person drove the robot for a while (a take-over) and hands it back. An approach they
        interrupted goes on if they left the robot heading as it was and not past the place
        (they drove it along its path: a person in the way, a wobble); its odometry count holds
        their driving. Otherwise, and after a turn in place, where they left the robot decides
        what comes next: the navigator relocalises (and replans). So it does on a leg it was
        following if they hand it back turned more than :data:`PERSON_TURNED_DEG` from where they
        took it (a turn the plan had further on: its controller would drive the new corridor)."""
        odo = self._odometry
        taken, self._taken_theta, self.person_driving = self._taken_theta, None, False
        if self.state == FOLLOW and odo is not None and taken is not None:
            turned = abs(wrap_angle(odo.theta - taken))
            if turned > math.radians(PERSON_TURNED_DEG):
                self._expect_here()
                self._relocalise(f"handed back turned {math.degrees(turned):.0f} degrees from where the person took over")
                return
        if self.state == APPROACH and odo is not None:
            turned = abs(wrap_angle(odo.theta - self._approach_heading))
            done = self._approach_done
            if turned <= math.radians(APPROACH_RESUME_DEG) and done <= self._approach_m + APPROACH_RESUME_M:
                self.message = f"handed back during the approach: {max(self._approach_m - done, 0.0):.1f} m to go"
                return
        if self.state in (TURN, APPROACH):
            self._expect_here()
            self._relocalise(f"handed back during the {self.state}")

    def _expect_here(self) -> None:
        self._expected = self._odometry_places()
        self._expected_at = self._odometry.distance if self._odometry is not None else 0.0

    def _odometry_places(self) -> dict[str, float]:
        """Where odometry puts the robot: metres along the leg's vertex, and along the trajectory its
        edge leads to (entered at the edge's entry, the metres driven past its place on). A hand-back
        is no evidence that the leg was wrong (a leg that ran out, or g disagreeing, would be): the
        localisation that follows looks only near these places (measured: relocalised after a
        hand-back on T5, the recorded frame most like the view was 30 m from the robot, in a
        look-alike corridor, and the robot lapped the building)."""
        if self.current is None or self._odometry is None:
            return {}
        leg = self.current.leg
        travelled = self._odometry.distance - self.current.start_m
        places = {leg.vertex: leg.from_m + travelled}
        if leg.edge is not None:
            places[leg.edge.dst] = leg.edge.entry_m + travelled - leg.distance_m
        return places

    def _relocalise(self, why: str) -> None:
        self.relocalisations += 1
        self.current = None
        self.plan = None
        self._seen.clear()
        if self.relocalisations > self.settings.max_relocalisations:
            self.state, self.message = LOST, f"lost: {why}; relocalised {self.relocalisations - 1} times already"
        else:
            self.state, self.message = LOCALISE, f"relocalising: {why}"

    def _smooth(self, p: np.ndarray, t: float) -> None:
        if self._smoothed is None:
            self._smoothed, self._smoothed_t = p, t
            return
        a = 1.0 - math.exp(-max(t - self._smoothed_t, 0.0) / self.settings.smoothing_s)
        self._smoothed = (1 - a) * self._smoothed + a * p
        self._smoothed_t = t

    def _check_agreement(self, vertex: str, t: float) -> None:
        s = self.settings
        if self._smoothed is None or t - self._leg_started_t < s.grace_s:
            return
        best = int(np.argmax(self._smoothed))
        other = self.models.classes[best]
        if other != vertex and self._smoothed[best] >= s.disagree_probability:
            if self._disagree_since is None:
                self._disagree_since = t
            elif t - self._disagree_since >= s.disagree_s:
                self._relocalise(
                    f"g says {other} ({self._smoothed[best]:.2f}) for {t - self._disagree_since:.0f} s; the plan says {vertex}"
                )
        else:
            self._disagree_since = None


def _advance(before: Odometry, after: Odometry) -> float:
    """Metres driven forward (negative: backward) from one odometry reading to the next, along
    the heading between them."""
    theta = before.theta + wrap_angle(after.theta - before.theta) / 2.0
    return (after.x - before.x) * math.cos(theta) + (after.y - before.y) * math.sin(theta)


def _zero_crossing(readings: Sequence[tuple[float, float]]) -> float | None:
    """Where a robust line (Theil-Sen) through ``(x, y)`` readings crosses y = 0, its slope held
    to falling by one unit of y over :data:`GOAL_SPREAD_DEPTH_M` of x; None with fewer than
    :data:`GOAL_SPREAD_READINGS` readings, under :data:`GOAL_SPREAD_SPAN_M` of x, or readings
    further from the line than :data:`GOAL_SPREAD_AGREE` (median)."""
    if len(readings) < GOAL_SPREAD_READINGS:
        return None
    x, y = np.array(readings).T
    if x.max() - x.min() < GOAL_SPREAD_SPAN_M:
        return None
    i, j = np.triu_indices(len(x), 1)
    far = x[j] - x[i] > 0.2
    if not far.any():
        return None
    slope = float(np.median((y[j] - y[i])[far] / (x[j] - x[i])[far]))
    # Held even when it does not fall (a person across the view): the readings' level still says
    # where the goal is (measured: a goal first seen 0.5 m behind the robot, the line rising).
    slope = min(max(slope, -1.0 / GOAL_SPREAD_DEPTH_M[0]), -1.0 / GOAL_SPREAD_DEPTH_M[1])
    intercept = float(np.median(y - slope * x))
    if float(np.median(np.abs(y - slope * x - intercept))) > GOAL_SPREAD_AGREE:
        return None  # scattered readings (a look down a long corridor): wait for more
    return -intercept / slope


def _detection_info(controller: object) -> dict[str, Any] | None:
    last = getattr(controller, "last", None)
    if last is None:
        return None
    to_dict = getattr(last, "to_dict", None)
    return dict(to_dict()) if callable(to_dict) else dict(vars(last))
