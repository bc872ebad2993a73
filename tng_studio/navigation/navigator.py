"""The TNG navigator: one ``step(observation) -> (command, event)`` per control period.

Each step has two halves. **Perception** (:class:`Percept`, computed once): the encoder's pooled
features, the trajectory classifier ``g``, the metres and radians odometry moved, whether the
camera's view still changes, and the localiser's belief (:mod:`~tng_studio.navigation.localiser`),
moved by odometry and weighed by the view. **Decision** reads only the percept and the state.

States, their transitions and what the robot does in each: :mod:`~tng_studio.navigation.states`;
the settings, each with its reason: :mod:`~tng_studio.navigation.settings`.

While a person drives (:meth:`Navigator.take_over`) perception goes on, the localiser follows
their driving, and no decision but acting on a recognised place is made; at the hand-back the
robot goes on with its leg if they left it heading as they found it, else it replans from the
belief. The inputs are the camera image and wheel odometry (:class:`sim.robot.Observation`);
ground truth never reaches the navigator.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from sim.geometry import wrap_angle
from sim.robot import STOP, CameraSpec, Command, Observation
from tng_studio.learning.recogniser import Confirmation, Decision, describe
from tng_studio.navigation.bundle import Goal, wrapped_gap
from tng_studio.navigation.goal_stop import GoalStop
from tng_studio.navigation.localiser import Estimate, Localiser
from tng_studio.navigation.needs import NavigatorModels, RecognisesPlaces
from tng_studio.navigation.perception import Percept, Perception
from tng_studio.navigation.planner import GraphEdge, Leg, Plan, PlanError, plan
from tng_studio.navigation.settings import NavigatorSettings
from tng_studio.navigation.states import TRANSITIONS, NavEvent, State


@dataclass
class _Leg:
    leg: Leg
    start_m: float  # odometry distance where the leg's from_m is (ahead of the robot: it is still before the place)
    correction_m: float = 0.0  # the belief's correction to the odometry metres of the leg (last step)
    via: GraphEdge | None = None  # the edge that began the leg, until the belief has been moved across it
    hold_m: float = 0.0  # odometry metres from the leg's start driven at hold_heading, not by the controller
    hold_heading: float = 0.0

    def travelled(self, odometry_m: float) -> float:
        return odometry_m - self.start_m + self.correction_m


class Navigator:
    """One trip to one goal (see the module docstring)."""

    def __init__(
        self, models: NavigatorModels, goal: Goal, settings: NavigatorSettings | None = None, camera: CameraSpec | None = None
    ) -> None:
        self.models, self.goal = models, goal
        self.settings = settings or NavigatorSettings()
        s = self.settings
        self.state: State = State.LOCALISE
        self.message = "localising"
        self.plan: Plan | None = None
        self.leg_index = 0
        self.current: _Leg | None = None
        self.relocalisations = 0  # replans after the first plan
        self.localiser = Localiser(models.place_index(s.localiser.bin_m), s.localiser)
        self.perception = Perception(models, self.localiser, s.perception, camera)
        self._standing = 0  # frames stood still while localising
        self._confirm = Confirmation(s.confirm_frames)
        self._off_plan_since: float | None = None
        self._turn_from = 0.0
        self._turn_target = 0.0
        self._turned = 0.0  # radians turned so far in the turn's direction (odometry)
        self._compass: list[tuple[float, float]] = []  # (turned, likeness to the target's entry)
        self._settling = False
        self._corner_m = 0.0  # metres the target's recording still turns after the entry
        self._approach_heading = 0.0  # odometry heading where the approach began
        self._approach_done = 0.0  # metres driven forward since (a person who backed it out took those back)
        self._approach_m = 0.0
        self._goal_stop = GoalStop(goal, s.goal_stop)
        self.person_driving = False  # between take_over and hand_back
        self._taken_theta: float | None = None
        self._last: Percept | None = None
        self._wait_from = State.FOLLOW  # the state a wait for a person returns to
        self._wait_started = 0.0
        self._clear_since: float | None = None
        self._in_way_frames = 0  # consecutive frames with a person in the lane within stop_m

    @property
    def vertex(self) -> str | None:
        return self.current.leg.vertex if self.current else None

    def _go(self, state: State, message: str) -> None:
        if state not in TRANSITIONS[self.state]:
            raise AssertionError(f"navigator: no transition {self.state.value} -> {state.value} ({message})")
        self.state, self.message = state, message

    # ---- the step -------------------------------------------------------------------------------

    def step(self, observation: Observation) -> tuple[Command, NavEvent]:
        """Decide the next command from the camera image and wheel odometry."""
        if not isinstance(observation, Observation):
            raise TypeError(f"Navigator.step takes a sim.robot.Observation (camera image and odometry), got {type(observation).__name__}")
        p = self.perception.perceive(observation)
        self._last = p
        if self.state == State.APPROACH:
            self._approach_done += p.advance_m
        info: dict[str, Any] = {}
        command = self._decide(p, info)
        self.perception.commanded = command
        leg_now = self.current.leg if self.current else None
        e = p.estimate
        event = NavEvent(
            step=observation.step,
            t=observation.t,
            state=self.state.value,
            vertex=self.vertex,
            plan=tuple(self.plan.vertices) if self.plan else (),
            leg=self.leg_index,
            command=(command.v, command.w),
            message=self.message,
            probabilities=p.probabilities,
            leg_travelled_m=self.current.travelled(p.odometry.distance) if self.current else 0.0,
            leg_expected_m=leg_now.distance_m if leg_now else None,
            recogniser=info.get("recogniser"),
            detection=info.get("detection"),
            estimate={"vertex": e.vertex, "at_m": round(e.at_m, 2), "confidence": round(e.confidence, 3), "sigma_m": round(e.sigma_m, 2)},
            people=tuple(person.to_dict() for person in p.people),
        )
        return command, event

    def _decide(self, p: Percept, info: dict[str, Any]) -> Command:
        if self.state in (State.LOCALISE, State.LOST):
            if self.person_driving:
                self._standing = 0
                self.message = f"{self._why_waiting()}; localising once the person hands back"
                return STOP
            return self._localise(p)
        if self.state == State.TURN:
            return self._turn(p)
        if self.state == State.STUCK:
            return STOP
        if self.state == State.WAIT:
            return self._wait(p)
        assert self.current is not None
        leg = self.current.leg
        controller = self.models.controllers[leg.vertex]
        command = controller.act(p.encoded)
        if self._stuck(p):
            return STOP
        if self._person_stops(p):
            return STOP
        command = self._slow_for_people(p, command)
        if self.state == State.APPROACH:
            return self._approach(p, leg, command, info)
        det = _detection_info(controller)
        if det is not None:
            info["detection"] = det
            if det.get("unsure"):
                self._go(State.UNSURE, f"unsure on {leg.vertex}: {det.get('reason', 'low confidence')}; stopped")
                return STOP
        if self.state == State.UNSURE:
            self._go(State.FOLLOW, f"following {leg.vertex}")
        cur = self.current
        if cur.hold_m > 0.0 and p.odometry.distance - cur.start_m < cur.hold_m and not self.person_driving:
            command = self._hold_heading(p, command, cur.hold_heading)
        return self._follow(p, leg, command, info)

    # ---- states -------------------------------------------------------------------------------

    def _why_waiting(self) -> str:
        return "lost" if self.state == State.LOST else "localising"

    def _localise(self, p: Percept) -> Command:
        s = self.settings
        self._standing += 1
        if self._standing == 1:
            self.localiser.weigh_full(p.pooled, p.probabilities)
        if self._standing < s.localise_frames:
            self.message = f"localising ({self._standing}/{s.localise_frames} frames)"
            return STOP
        self._standing = 0
        return self._start_from_estimate(self.localiser.estimate(), p, "localised")

    def _start_from_estimate(self, e: Estimate, p: Percept, verb: str) -> Command:
        s = self.settings
        on_one = e.vertex_mass.get(e.vertex, 0.0) >= s.trajectory_confidence and e.vertex_mass[e.vertex] == max(e.vertex_mass.values())
        if e.confidence < s.localise_confidence and not on_one:
            top = ", ".join(f"{v} {m:.2f}" for v, m in sorted(e.vertex_mass.items(), key=lambda kv: -kv[1])[:3])
            self._go(State.LOST, f"lost: not sure where I am (best {e.describe()}; trajectories {top}); drive me along a taught route")
            return STOP
        if e.vertex not in self.models.controllers:
            trained = ", ".join(sorted(self.models.controllers))
            self._go(State.LOST, f"on {e.describe()}, whose controller is not trained: drive me onto {trained}, or train {e.vertex}")
            return STOP
        past = wrapped_gap(e.at_m - self.goal.at_m, self.localiser.index.lengths[e.vertex])
        if e.vertex == self.goal.vertex and 0.0 <= past <= s.goal_behind_m and self.goal.recogniser.check(p.observation.image).fired:
            self._go(State.ARRIVED, f"arrived: localised {past:.1f} m past the goal on {e.vertex}, and the goal is recognised")
            return STOP
        try:
            self.plan = plan(self.models.edges, self.models.lengths, (e.vertex, e.at_m), (self.goal.vertex, self.goal.at_m))
        except PlanError as exc:
            self._go(State.LOST, f"no plan: {exc}")
            return STOP
        self.leg_index = 0
        self._start_leg(p)
        where = e.describe()
        if e.confidence < s.localise_confidence:
            where += f"; {e.vertex_mass[e.vertex]:.2f} of the belief is on {e.vertex}, the place along it unsure until I drive"
        self.message = f"{verb} on {where}; plan {self.plan.describe()}"
        return STOP

    def _replan(self, why: str, p: Percept) -> Command:
        """Plan again from the belief's best place, without stopping when it is sure of it."""
        self.relocalisations += 1
        self.current, self.plan, self._standing = None, None, 0
        if self.relocalisations > self.settings.max_replans:
            self._go(State.LOST, f"lost: {why}; replanned {self.relocalisations - 1} times already")
            return STOP
        e = self.localiser.estimate()
        if e.confidence < self.settings.localise_confidence:
            self._go(State.LOCALISE, f"relocalising: {why}")
            return STOP
        self._start_from_estimate(e, p, f"replanned ({why}):")
        if self.state != State.FOLLOW or self.current is None or self.person_driving:
            return STOP
        return self.models.controllers[self.current.leg.vertex].act(p.encoded)  # sure of the place: no stop

    def _start_leg(self, p: Percept, via: GraphEdge | None = None, before_m: float = 0.0) -> None:
        """Begin the plan's next leg; ``via`` the edge taken ``before_m`` before its place."""
        assert self.plan is not None
        self.current = _Leg(self.plan.legs[self.leg_index], p.odometry.distance + before_m, via=via)
        self._go(State.FOLLOW, f"following {self.current.leg.vertex}")
        self._confirm.reset()
        self._off_plan_since = None

    def _track(self, p: Percept) -> tuple[float, float, float]:
        """The leg's metres driven by the belief (odometry corrected by the view), the belief's mass
        near there on the leg's vertex, and its spread."""
        cur = self.current
        assert cur is not None
        leg, odo_m = cur.leg, p.odometry.distance - cur.start_m
        vertex, expected = leg.vertex, leg.from_m + odo_m
        if cur.via is not None and odo_m + cur.correction_m < 0:
            # switched controllers before an alongside meeting's place: still on the source's stretch
            vertex, expected = cur.via.src, cur.via.at_m + odo_m
        elif cur.via is not None:
            self.localiser.transfer(cur.via.src, cur.via.at_m, cur.via.dst, cur.via.entry_m)
            cur.via = None
        near = self.localiser.near_here(vertex, expected, self.settings.window_m)
        if near.mass > 0:
            cur.correction_m = wrapped_gap(near.at_m - expected, self.localiser.index.lengths[vertex])
        return odo_m + cur.correction_m, near.mass, near.sigma_m

    def _follow(self, p: Percept, leg: Leg, command: Command, info: dict[str, Any]) -> Command:
        s = self.settings
        travelled, mass, sigma = self._track(p)
        if not self.person_driving:
            if mass < s.on_plan_mass:
                self._off_plan_since = p.t if self._off_plan_since is None else self._off_plan_since
                if p.t - self._off_plan_since >= s.off_plan_s:
                    e = p.estimate
                    return self._replan(f"the belief left {leg.vertex} ({mass:.2f} near the leg; best {e.describe()})", p)
            else:
                self._off_plan_since = None
        window = max(s.window_m, 3.0 * sigma)
        togo = leg.distance_m - travelled
        if togo > window:
            return command
        decision, what = self._check(p, leg)
        info["recogniser"] = self._rec_info(decision, what, leg)
        if self._confirm.update(decision.fired):
            ahead = self._ahead(leg)
            if leg.edge is None or self._turns(leg.edge) or ahead > s.approach_min_m:
                self._begin_approach(p, ahead, f"{what} recognised ({decision.inliers} inliers)")
                if leg.edge is None:
                    self._goal_stop.observe(decision.inliers, None, 0.0, 0.0)
                elif ahead <= s.approach_min_m:
                    return self._take_edge(leg, p)
                return command
            self._take_edge(leg, p)  # alongside: the next controller takes over next step, no stop
            return command
        if -togo > s.act_past_m and not self.person_driving:
            return self._missed(p, leg, what, -togo, sigma, command)
        return command

    def _missed(self, p: Percept, leg: Leg, what: str, past: float, sigma: float, command: Command) -> Command:
        """The belief says the robot is ``past`` metres beyond the leg's place and its recogniser has
        not confirmed it. A sure belief takes the place itself (a recogniser misses a place under new
        light or with people in view; the estimate does not need it); an unsure one replans."""
        s = self.settings
        if sigma <= s.act_sigma_m and past <= s.act_past_m + max(s.window_m, 3 * sigma):
            if leg.edge is None:
                # The goal is its picture: the robot says it has arrived only with the picture in
                # view, never on the estimate alone (a look-alike start can put the estimate beside
                # a goal the robot is nowhere near).
                if self.goal.recogniser.check(p.observation.image).fired:
                    self._go(State.ARRIVED, f"arrived: the estimate puts the goal {past:.1f} m behind, and it is in view")
                    return STOP
                return command
            self.message = f"{what}: not confirmed by its recogniser; the estimate is {past:.1f} m past it (±{sigma:.1f} m): taking it"
            return self._take_edge(leg, p)
        if past > max(s.window_m, 3 * sigma):
            return self._replan(f"{what} not recognised; the estimate is {past:.1f} m past its place", p)
        return command

    def _begin_approach(self, p: Percept, ahead: float, what: str) -> None:
        self._go(State.APPROACH, f"{what}; {ahead:.1f} m to go")
        self._approach_heading = p.odometry.theta
        self._approach_done = 0.0
        self._approach_m = ahead
        self._goal_stop.reset(ahead)

    def _approach(self, p: Percept, leg: Leg, command: Command, info: dict[str, Any]) -> Command:
        if leg.edge is None:
            rec = self.goal.recogniser
            features = describe(p.observation.image, rec.settings.features)
            decision = rec.check_features(features)
            info["recogniser"] = self._rec_info(decision, "goal", leg)
            spread = rec.match(features, 0).spread_if(self.settings.goal_stop.spread_inliers, self.perception.hfov_deg)
            turned = wrap_angle(p.odometry.theta - self._approach_heading)
            stop, why = self._goal_stop.observe(decision.inliers, spread, self._approach_done, turned)
            self.message = why
            if stop:
                self._go(State.ARRIVED, f"arrived: goal recognised on {leg.vertex}")
                return STOP
            return command
        if self._approach_done >= self._approach_m:
            taken = self._take_edge(leg, p)
            return taken if self._turns(leg.edge) else command  # alongside: driving on, the next controller from the next step
        if self._turns(leg.edge):
            # Where the source trajectory itself turns at a crossing its controller begins that
            # turn before the place; the robot, which turns in place there instead, would arrive
            # off to that side.
            return self._hold_heading(p, command, self._approach_heading)
        return command

    def _hold_heading(self, p: Percept, command: Command, heading: float) -> Command:
        """Drive on at the controller's speed, keeping ``heading`` (odometry)."""
        error = wrap_angle(p.odometry.theta - heading)
        w = max(-self.settings.hold_max_w, min(self.settings.hold_max_w, -self.settings.hold_gain * error))
        return Command(command.v, w)

    def _take_edge(self, leg: Leg, p: Percept) -> Command:
        assert self.plan is not None and leg.edge is not None
        e = leg.edge
        self.leg_index += 1
        if self._turns(e):
            self._turn_from = p.odometry.theta
            self._turn_target = e.turn
            self._turned, self._compass, self._settling, self._corner_m = 0.0, [], False, 0.0
            self._go(State.TURN, f"at {e.src}->{e.dst}: turning {math.degrees(e.turn):+.0f} degrees onto {e.dst}")
            return Command(0.0, math.copysign(self.settings.turn_rate, e.turn))
        # alongside: the robot is up to alongside_lead_m before the place, still on the source
        self._start_leg(p, via=e, before_m=min(self.settings.alongside_lead_m, e.approach_m))
        self.message = f"at {e.src}->{e.dst}: following {e.dst}"
        return STOP

    def _turn(self, p: Percept) -> Command:
        """Turn in place by the edge's stored turn, then on or back to where the view looks most
        like the target's recorded frames at its entry (:data:`NavigatorSettings.turn_search_deg`)."""
        assert self.plan is not None
        s = self.settings
        leg = self.plan.legs[self.leg_index]
        target, leg_edge = leg.vertex, self.plan.legs[self.leg_index - 1].edge
        assert leg_edge is not None
        sign = math.copysign(1.0, self._turn_target)
        self._turned += sign * p.turned
        need, search = abs(self._turn_target), math.radians(s.turn_search_deg)
        rate = Command(0.0, sign * s.turn_rate)
        if self._turned < need - search:
            self.message = f"turning onto {target}: {math.degrees(self._turned):.0f} of {math.degrees(need):.0f} degrees"
            return rate
        if not self._settling:
            if not self._compass:
                self._corner_m = self._corner_after(target, leg_edge.entry_m)
            self._compass.append((self._turned, self._likeness(p, target, leg_edge.entry_m + self._corner_m)))
            if self._turned < need + search:
                self.message = f"turning onto {target}: {math.degrees(self._turned):.0f} degrees, looking for its view"
                return rate
            self._settling = True
        best_turned, likeness = self._compass_heading(need)
        if self._turned - best_turned > math.radians(s.compass_settle_deg):
            self.message = f"turning back to {math.degrees(best_turned):.0f} degrees, where {target} looked most alike"
            return Command(0.0, -sign * s.turn_rate)
        self._start_leg(p, via=leg_edge)
        assert self.current is not None
        self.current.hold_m = self._corner_m
        self.current.hold_heading = p.odometry.theta
        g = p.probabilities.get(target, 0.0)
        self.message = (
            f"turned {math.degrees(self._turned):.0f} degrees (the edge: {math.degrees(need):.0f}); following {target} "
            f"(its view {likeness:.2f} alike, g {g:.2f})"
        )
        return STOP

    def _corner_after(self, vertex: str, at_m: float) -> float:
        """Metres after ``at_m`` over which ``vertex``'s recording still turns (0 on a straight):
        the median over its passes, each read in its own odometry heading."""
        s = self.settings
        m = self.models.memory.get(vertex)
        if m is None or len(m.theta) != len(m.at_m) or not len(m.theta):
            return 0.0
        straight = math.radians(s.corner_straight_deg)
        holds = []
        for pid in np.unique(m.pass_ids):
            mine = m.pass_ids == pid
            at, theta = m.at_m[mine], m.theta[mine]

            def heading(x: float, at: np.ndarray = at, theta: np.ndarray = theta) -> float | None:
                near = np.abs(wrapped_gap(at - x, m.length_m)) <= 0.2
                return float(np.arctan2(np.sin(theta[near]).mean(), np.cos(theta[near]).mean())) if near.any() else None

            d = 0.0
            while d < s.corner_hold_max_m:
                a, b = heading(at_m + d), heading(at_m + d + 1.0)
                if a is None or b is None or abs(wrap_angle(b - a)) < straight:
                    break
                d += 0.25
            holds.append(d)
        return float(np.median(holds))

    def _compass_heading(self, need: float) -> tuple[float, float]:
        """(turned, likeness) of the compass reading to turn to: of the views about as alike as the
        best, the one nearest the stored turn ``need``."""
        best = max(c[1] for c in self._compass)
        alike = [c for c in self._compass if c[1] >= best - self.settings.compass_margin]
        return min(alike, key=lambda c: abs(c[0] - need))

    def _likeness(self, p: Percept, vertex: str, at_m: float) -> float:
        """The best cosine similarity of this view to ``vertex``'s recorded frames from ``at_m`` on,
        over ``compass_window_m``."""
        index = self.localiser.index
        sims = index.similarity(p.pooled)
        lo = index.place(vertex, at_m)
        n = round(self.settings.compass_window_m / index.bin_m) + 1
        bins = [(lo - index.offset[vertex] + k) % index.nbins[vertex] + index.offset[vertex] for k in range(n)]
        return float(np.max(sims[bins]))

    # ---- people ----------------------------------------------------------------------------------

    def _in_the_way(self, p: Percept) -> float | None:
        """Metres ahead of the nearest person standing in the robot's lane, or None."""
        s = self.settings.people
        ahead = [q.ahead_m for q in p.people if abs(q.lateral_m) <= s.lane_half_m and q.ahead_m > 0.0]
        return min(ahead) if ahead else None

    def _person_stops(self, p: Percept) -> bool:
        """A person in the lane within ``stop_m`` on ``confirm_frames`` consecutive frames: the robot
        stands and waits (driving states only)."""
        s = self.settings.people
        ahead = self._in_the_way(p)
        near = ahead is not None and ahead <= s.stop_m
        self._in_way_frames = self._in_way_frames + 1 if near else 0
        if self.person_driving or self.state not in (State.FOLLOW, State.APPROACH) or self._in_way_frames < s.confirm_frames:
            return False
        self._wait_from, self._wait_started, self._clear_since, self._in_way_frames = self.state, p.observation.t, None, 0
        self._go(State.WAIT, f"waiting for a person {ahead:.1f} m ahead")
        return True

    def _slow_for_people(self, p: Percept, command: Command) -> Command:
        """Forward speed scaled down from ``slow_m`` to ``stop_m`` by the nearest person in the lane."""
        s = self.settings.people
        ahead = self._in_the_way(p)
        if ahead is None or ahead >= s.slow_m or command.v <= 0.0:
            return command
        return Command(command.v * max(0.0, (ahead - s.stop_m) / (s.slow_m - s.stop_m)), command.w)

    def _wait(self, p: Percept) -> Command:
        s, t = self.settings.people, p.observation.t
        if self.person_driving:
            return STOP
        ahead = self._in_the_way(p)
        if ahead is not None:
            self._clear_since = None
        elif self._clear_since is None:
            self._clear_since = t
        waited = t - self._wait_started
        if self._clear_since is not None and t - self._clear_since >= s.clear_s - 1e-6:
            self._go(self._wait_from, f"the way is clear after {waited:.0f} s; going on")
        elif waited >= s.max_wait_s:
            why = (
                f"stuck: a person (or what the people head takes for one) has stood in the way for {waited:.0f} s; "
                "take over and drive round, then hand back"
            )
            self._go(State.STUCK, why)
        else:
            self.message = f"waiting for a person {ahead if ahead is not None else 0.0:.1f} m ahead ({waited:.0f} s)"
        return STOP

    def _stuck(self, p: Percept) -> bool:
        if self.person_driving:
            return False
        why = p.stuck
        if why is None:
            return False
        self._go(State.STUCK, f"stuck: {why}; take over and drive me clear, then hand back")
        return True

    # ---- recognisers ----------------------------------------------------------------------------

    def _recogniser(self, leg: Leg) -> RecognisesPlaces:
        if leg.edge is None:
            return self.goal.recogniser
        return self.models.recognisers[(leg.edge.src, leg.edge.dst)]

    def _check(self, p: Percept, leg: Leg) -> tuple[Decision, str]:
        """The leg's recogniser on this frame: its feature gate first (the pooled features this step
        already has), keypoints only when the frame looks like the place."""
        rec = self._recogniser(leg)
        what = "goal" if leg.edge is None else f"{leg.edge.src}->{leg.edge.dst}"
        screened = rec.screen(p.pooled)
        if screened is not None:
            return screened, what
        return rec.check_features(describe(p.observation.image, rec.settings.features)), what

    def _rec_info(self, decision: Decision, what: str, leg: Leg) -> dict[str, Any]:
        return {
            "what": what,
            "inliers": decision.inliers,
            "need": self._recogniser(leg).settings.min_inliers,
            "fired": decision.fired,
            "reason": decision.reason,
        }

    def _ahead(self, leg: Leg) -> float:
        """Metres from where ``leg``'s place is recognised to where the robot acts on it: the replayed
        ``approach_m``; for an alongside meeting up to ``alongside_lead_m`` less."""
        if leg.edge is None:
            return self.goal.approach_m
        if self._turns(leg.edge):
            return leg.edge.approach_m
        return max(leg.edge.approach_m - self.settings.alongside_lead_m, 0.0)

    def _turns(self, edge: GraphEdge) -> bool:
        """Whether the robot turns in place at ``edge`` (a crossing), rather than running on into
        the next trajectory (alongside)."""
        return abs(math.degrees(edge.turn)) > self.settings.turn_threshold_deg

    # ---- a person driving ---------------------------------------------------------------------

    def take_over(self) -> None:
        """A person starts driving; the navigator's commands are not used until :meth:`hand_back`.
        Perception goes on (the belief follows their driving) and a place recognised is acted on;
        nothing else is decided while they drive."""
        self.person_driving = True
        self._taken_theta = self._last.odometry.theta if self._last is not None else None
        self.perception.forget_motion()

    def hand_back(self) -> None:
        """The person hands the robot back. A leg goes on if they left the robot heading about as
        they found it, an approach if also not past its place; otherwise (a turn, stuck, lost, or
        handed back turned) the robot replans from the belief."""
        s, p = self.settings, self._last
        taken, self._taken_theta, self.person_driving = self._taken_theta, None, False
        self.perception.forget_motion()
        if self.state == State.WAIT:  # they drove round the person: the leg's rules below apply
            self._go(self._wait_from, "handed back while waiting for a person")
        if p is None or self.state in (State.LOCALISE, State.LOST, State.ARRIVED):
            return
        turned = abs(wrap_angle(p.odometry.theta - taken)) if taken is not None else 0.0
        if self.state in (State.FOLLOW, State.UNSURE) and turned <= math.radians(s.person_turned_deg):
            return
        if self.state == State.APPROACH:
            heading = abs(wrap_angle(p.odometry.theta - self._approach_heading))
            if heading <= math.radians(s.approach_resume_deg) and self._approach_done <= self._approach_m + s.approach_resume_m:
                self.message = f"handed back during the approach: {max(self._approach_m - self._approach_done, 0.0):.1f} m to go"
                return
        what = (
            f"handed back turned {math.degrees(turned):.0f} degrees"
            if self.state == State.FOLLOW
            else f"handed back during the {self.state.value}"
        )
        self._replan(what, p)


def _detection_info(controller: object) -> dict[str, Any] | None:
    last = getattr(controller, "last", None)
    if last is None:
        return None
    to_dict = getattr(last, "to_dict", None)
    return dict(to_dict()) if callable(to_dict) else dict(vars(last))
