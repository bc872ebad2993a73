"""Automatic graph construction: where taught trajectories meet, found from images and odometry.

The paper leaves "fully automatic environment graph construction" to future work; marking
intersections is most of an operator's effort. :func:`propose_graph` proposes the edges from the
recorded passes alone (never the simulator's ground truth) of one teaching session: passes whose
robot was never reset or carried between them, so that they share its odometry (``record
--continuous``, or an operator driving from one pass to the next). Passes that share no odometry are
refused, naming the fix.

One module a stage, in the order :func:`~tng_studio.navigation.propose.pipeline.propose_graph` runs them:

1. :mod:`~tng_studio.navigation.propose.samples`: every complete pass sampled every few decimetres
   of odometry and at its turns, with pooled encoder features.
2. :mod:`~tng_studio.navigation.propose.views`: two sampled views verified to show one place (ORB
   keypoints and a RANSAC homography, as the intersection recogniser matches), and how far apart
   matched views stand, calibrated on the project's own passes.
3. :mod:`~tng_studio.navigation.propose.session_map`: the session's passes on one map
   (:mod:`tng_studio.navigation.odomap`, its odometry corrected by verified view pairs), and the
   meetings on it that enough pass pairs see.
4. :mod:`~tng_studio.navigation.propose.meetings`: where one mapped path can be left for another,
   and the votes grouped into one proposal per place.
5. :mod:`~tng_studio.navigation.propose.pictures`: each proposal checked for what the paper warns
   about (its snapshots firing far from the mark, trajectories that look the same for metres, a
   placement no view confirms), each warning with a picture.

:mod:`~tng_studio.navigation.propose.records` holds what the proposer hands out,
:mod:`~tng_studio.navigation.propose.review` saves the proposals in ``<project>/proposals/`` and
accepts one (its edge and snapshots, as a hand mark adds them, ``marked_by="proposed"``), and
:mod:`~tng_studio.navigation.propose.score` scores them against the world's routes. Import from
``tng_studio.navigation.propose``.
"""

from __future__ import annotations

from tng_studio.navigation.propose.meetings import path_meetings
from tng_studio.navigation.propose.pipeline import job_propose, propose_graph
from tng_studio.navigation.propose.records import Proposal, ProposalError, ProposalSet, ProposalWarning
from tng_studio.navigation.propose.review import accept, load_proposals, move_mark, proposals_path, save_proposals
from tng_studio.navigation.propose.score import Score, score
from tng_studio.navigation.propose.views import ViewModel, calibrate_views

__all__ = [
    "Proposal",
    "ProposalError",
    "ProposalSet",
    "ProposalWarning",
    "Score",
    "ViewModel",
    "accept",
    "calibrate_views",
    "job_propose",
    "load_proposals",
    "move_mark",
    "path_meetings",
    "proposals_path",
    "propose_graph",
    "save_proposals",
    "score",
]
