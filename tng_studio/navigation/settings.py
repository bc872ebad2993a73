"""What the navigator (:mod:`~tng_studio.navigation.navigator`) may be told: its thresholds and
distances, each with its reason, and those of its parts (localiser, perception, goal stop, people)."""

from __future__ import annotations

from dataclasses import dataclass, field

from tng_studio.navigation.bundle import WINDOW_M
from tng_studio.navigation.goal_stop import GoalStopSettings
from tng_studio.navigation.localiser import LocaliserSettings
from tng_studio.navigation.perception import PerceptionSettings


@dataclass(frozen=True)
class PeopleSettings:
    """How the robot minds the people its people head (:mod:`tng_studio.learning.people`) finds."""

    # A person is in the way when they stand ahead nearer the robot's axis than its half width
    # (0.34 m), a person's half width (0.23 m) and the 0.15 m a person keeps from a machine.
    lane_half_m: float = 0.7
    # Metres ahead of the camera (at the front bumper): the robot slows from slow_m and stands from
    # stop_m, which leaves a person walking towards it at a brisk pace about a second to stop, and
    # the people head's distance (least sure close up, where a person fills the image) room to err.
    slow_m: float = 3.0
    stop_m: float = 1.6
    clear_s: float = 1.0  # nobody in the way for this long: it goes on (a person seen once is not gone)
    # A person stops the robot once in the way on this many consecutive frames: a person stays in
    # view from one frame to the next, a detector's mistake on one view mostly does not (at 10 Hz
    # the robot drives on a few centimetres meanwhile, well inside stop_m's margin).
    confirm_frames: int = 3
    # Then it asks for a person: someone who will not step aside needs one (an episode that waits
    # for ever fails).
    max_wait_s: float = 30.0


@dataclass(frozen=True)
class NavigatorSettings:
    localise_frames: int = 3  # frames of a standing robot before it starts (the first carries the evidence)
    # The belief's best place starts a plan when it holds this much probability near it; below, the
    # robot is lost (and says which places it hesitates between).
    localise_confidence: float = 0.3
    # ...or when this much of it lies on one trajectory, wherever along it: its controller needs
    # only the trajectory, and driving sharpens the place (a plain corridor looks alike for tens of
    # metres; standing in it, no view can say where along it the robot is, driving past a door can).
    trajectory_confidence: float = 0.75
    # Recognisers are consulted this many metres either side of where the estimate expects the
    # place, or three spreads of the belief, whichever is larger (goals are calibrated for it).
    window_m: float = WINDOW_M
    confirm_frames: int = 2  # consecutive recogniser fires that recognise a place
    # The belief has left the leg when less than this of it lies near where the leg expects the
    # robot, for off_plan_s (a moment's doubt, a person in view, is not leaving it).
    on_plan_mass: float = 0.15
    off_plan_s: float = 4.0
    # A place its recogniser never confirmed is taken by the estimate once the belief is this sure
    # (spread at most act_sigma_m) that the robot is act_past_m past it; otherwise it replans.
    act_sigma_m: float = 0.75
    act_past_m: float = 0.5
    # An alongside meeting (no turn) switches controllers this far before the place: the source's
    # controller, taught to leave the shared stretch there, begins to turn away before the line.
    alongside_lead_m: float = 0.7
    approach_min_m: float = 0.05  # a place recognised less than this before it is reached is acted on at once
    turn_threshold_deg: float = 30.0  # larger turns at an edge are made in place
    turn_rate: float = 1.0  # rad/s while turning in place
    # Approaching a crossing the robot keeps the heading it recognised the place at (a proportional
    # steer, rad/s per radian of error, at most hold_max_w): see Navigator._hold_heading.
    hold_gain: float = 1.5
    hold_max_w: float = 0.5
    # Entering a trajectory where its own recording turns (a corner), the robot, already turned in
    # place to the heading the corner ends at, drives on straight until the recording is straight
    # (it turns less than corner_straight_deg in the next metre; at most corner_hold_max_m): the
    # target's controller, shown the corner's views, would make the corner's turn a second time.
    corner_straight_deg: float = 10.0
    corner_hold_max_m: float = 3.0
    # A turn ends where the view looks most like the target's recorded frames at its entry (a
    # visual compass, as teach-and-repeat aligns its heading to the taught images): searched up to
    # turn_search_deg either side of the edge's stored turn, since the robot reaches the place up to
    # that far off the source's recorded heading. The whole arc is searched (likeness against
    # heading has more than one bump: a doorway, a poster), then the robot turns back to the best
    # heading, to within compass_settle_deg.
    turn_search_deg: float = 25.0
    # The compass is the target's recorded frames over this many metres from where its recording is
    # straight after the entry (before the entry, and through a corner there, it faces elsewhere).
    compass_window_m: float = 1.5
    compass_settle_deg: float = 3.0
    # Views within this much cosine similarity of the best are alike: among them the compass takes
    # the heading nearest the stored turn (a plain wall looks alike over a wide arc).
    compass_margin: float = 0.01
    # A person who hands back the robot turned more than this from where they took it drove it
    # through a turn the leg had not reached: the robot replans.
    person_turned_deg: float = 60.0
    # An approach a person interrupted goes on if they left the robot turned less than this and
    # no further than approach_resume_m past where it was to act.
    approach_resume_deg: float = 20.0
    approach_resume_m: float = 1.0
    # Localised on the goal's vertex up to this far past the goal, with the goal in view: arrived
    # (a plan from there is a lap of the building).
    goal_behind_m: float = 1.0
    max_replans: int = 12  # replans (left the plan, hand-backs) before the navigator gives up: lost
    localiser: LocaliserSettings = field(default_factory=LocaliserSettings)
    perception: PerceptionSettings = field(default_factory=PerceptionSettings)
    goal_stop: GoalStopSettings = field(default_factory=GoalStopSettings)
    people: PeopleSettings = field(default_factory=PeopleSettings)
