"""The keypoint recogniser on real renders of the office: three snapshots taken on one noisy pass
just before the four-way crossing of route T1 recognise the crossing on another pass and in the
evening, stay silent elsewhere on the loop, learn their threshold from a recording, refuse with
a reason, and survive a save/load round trip."""

from __future__ import annotations

import json
import math
import re
from collections.abc import Iterator
from dataclasses import dataclass

import cv2
import numpy as np
import pytest

from sim.expert import Expert, HumanNoise
from sim.sim import Sim, SimConfig
from sim.variations import apply_variation
from sim.world import Pose2D, World
from tng_studio.errors import TngError
from tng_studio.learning.recogniser import (
    Confirmation,
    Decision,
    FeatureSettings,
    PairMatch,
    Recogniser,
    RecogniserError,
    RecogniserSettings,
    SnapshotScore,
    calibrate,
    describe,
)

CROSSING_M = 25.6  # metres along T1 where it reaches the four-way crossing at (21.65, 16.65)
SNAPSHOT_WINDOW_M = (CROSSING_M - 0.6, CROSSING_M)  # snapshots: 0-0.6 m before the crossing
NEAR_M = 0.5  # a frame "at the same place" is within this many metres of a snapshot's position
EXCLUDE_M = 3.0  # "elsewhere" frames are further than this along the route from the crossing
ELSEWHERE_EVERY_M = 2.0
SNAPSHOT_SEED, QUERY_SEED, CALIBRATION_SEED = 1, 2, 3
LOOP_M = 63.6  # length of T1


@dataclass(frozen=True)
class Drive:
    """One noisy expert pass: the true pose and the metres along the route after every step."""

    poses: tuple[Pose2D, ...]
    progress: tuple[float, ...]


def drive(sim: Sim, seed: int, until_m: float) -> Drive:
    sim.reset(seed, "T1")
    expert = Expert(sim.world.route("T1"), noise=HumanNoise(), seed=seed)
    expert.reset(sim.pose)
    poses, progress = [], []
    while expert.progress < until_m:
        sim.step(expert.act(sim.pose, sim.dt))
        poses.append(sim.pose)
        progress.append(expert.progress)
    return Drive(tuple(poses), tuple(progress))


def near(run: Drive, places: list[Pose2D]) -> list[Pose2D]:
    """Poses of ``run`` around the crossing within NEAR_M of any of ``places``."""
    return [
        p
        for p, s in zip(run.poses, run.progress, strict=True)
        if abs(s - CROSSING_M) < 3.0 and min(math.dist(p.xy, q.xy) for q in places) <= NEAR_M
    ]


def elsewhere(run: Drive, every_m: float) -> list[tuple[float, Pose2D]]:
    """(metres along the route, pose) about every ``every_m`` around the loop, away from the crossing."""
    out, next_m = [], 0.0
    for p, s in zip(run.poses, run.progress, strict=True):
        if s >= next_m:
            next_m += every_m
            if abs(s - CROSSING_M) > EXCLUDE_M:
                out.append((s, p))
    return out


@dataclass(frozen=True)
class Scene:
    snapshot_poses: list[Pose2D]
    snapshots: list[np.ndarray]
    near: list[np.ndarray]  # query pass at the crossing
    elsewhere: list[tuple[float, np.ndarray]]  # query pass around the loop
    evening_near: list[np.ndarray]  # the same poses as ``near`` in the "evening" variation
    calibration_near: list[np.ndarray]  # a third pass at the crossing
    calibration_elsewhere: list[np.ndarray]  # the third pass around the loop


@pytest.fixture(scope="module")
def scene(office: World) -> Iterator[Scene]:
    # Physics only while driving, then render just the frames the tests use: the same image
    # obs.image would carry, as the office has no pedestrians that move between the two.
    assert not office.pedestrians
    config = SimConfig(render=False)
    with Sim(office, config) as sim, Sim(apply_variation(office, "evening", seed=1), config) as evening:
        first = drive(sim, SNAPSHOT_SEED, SNAPSHOT_WINDOW_M[1] + 0.2)
        window = [p for p, s in zip(first.poses, first.progress, strict=True) if SNAPSHOT_WINDOW_M[0] <= s <= SNAPSHOT_WINDOW_M[1]]
        snapshot_poses = [window[i] for i in np.linspace(0, len(window) - 1, 3).round().astype(int)]
        query = drive(sim, QUERY_SEED, LOOP_M)
        third = drive(sim, CALIBRATION_SEED, LOOP_M)
        near_poses = near(query, snapshot_poses)
        yield Scene(
            snapshot_poses=snapshot_poses,
            snapshots=[sim.render(p) for p in snapshot_poses],
            near=[sim.render(p) for p in near_poses],
            elsewhere=[(s, sim.render(p)) for s, p in elsewhere(query, ELSEWHERE_EVERY_M)],
            evening_near=[evening.render(p) for p in near_poses],
            calibration_near=[sim.render(p) for p in near(third, snapshot_poses)],
            calibration_elsewhere=[sim.render(p) for _, p in elsewhere(third, 1.0)],
        )


@pytest.fixture(scope="module")
def recogniser(scene: Scene) -> Recogniser:
    return Recogniser.from_images(scene.snapshots, names=["snap-0.png", "snap-1.png", "snap-2.png"])


def counts(decisions: list[Decision]) -> str:
    return ", ".join(f"{d.inliers}/{d.matches}" + ("*" if d.fired else "") for d in decisions)


def test_fires_at_the_crossing_on_another_pass_and_nowhere_else(scene: Scene, recogniser: Recogniser) -> None:
    assert len(scene.near) >= 10 and len(scene.elsewhere) >= 25
    near = [recogniser.check(img) for img in scene.near]
    away = [(s, recogniser.check(img)) for s, img in scene.elsewhere]
    false_fires = [f"{s:.1f} m: {d.reason}" for s, d in away if d.fired]
    assert not false_fires, f"fired elsewhere on T1 ({len(false_fires)} of {len(away)}): {false_fires}"
    fired = sum(d.fired for d in near)
    assert fired >= 1, f"no fire at the crossing: inliers/matches of {len(near)} frames: {counts(near)}"
    # Most frames of the place should fire, not just one (measured: 45 of 51).
    assert fired >= len(near) // 2, f"{fired} of {len(near)} frames fired at the crossing: {counts(near)}"


def test_one_description_per_frame_serves_every_recogniser(scene: Scene, recogniser: Recogniser) -> None:
    other = Recogniser.from_images(scene.snapshots[:2])
    features = recogniser.describe(scene.near[0])
    assert features.count > 100 and features.size == (320, 240)  # 160x120 upscaled 2x
    assert recogniser.check_features(features) == recogniser.check(scene.near[0])
    assert other.check_features(features) == other.check(scene.near[0])
    # Full and pruned evaluation agree on the decision; only the scores are more complete.
    full = recogniser.check_features(features, try_all=True)
    quick = recogniser.check_features(features)
    assert (full.fired, full.inliers, full.best_snapshot) == (quick.fired, quick.inliers, quick.best_snapshot)
    foreign = describe(scene.near[0], FeatureSettings(n_features=100))
    with pytest.raises(RecogniserError, match="other feature settings"):
        recogniser.check_features(foreign)


def test_calibration_sets_the_threshold_above_every_negative(scene: Scene) -> None:
    rec = calibrate(scene.snapshots, scene.calibration_near, scene.calibration_elsewhere, names=["a", "b", "c"])
    cal = rec.calibration
    assert cal is not None
    assert len(cal.positive_inliers) == len(scene.calibration_near) and len(cal.negative_inliers) == len(scene.calibration_elsewhere)
    assert cal.negative_max == max(cal.negative_inliers)
    assert cal.min_inliers > cal.negative_max, cal.summary()
    assert cal.min_inliers == max(RecogniserSettings().min_inliers, cal.negative_max + cal.margin)
    assert rec.settings.min_inliers == cal.min_inliers and rec.settings.min_inlier_ratio == cal.min_inlier_ratio
    assert cal.recall == sum(n >= cal.min_inliers for n in cal.positive_inliers) / len(cal.positive_inliers)
    # Held out: the query pass, which calibration never saw.
    held_out = [rec.check(img) for img in scene.near]
    away = [rec.check(img) for _, img in scene.elsewhere]
    recall = sum(d.fired for d in held_out) / len(held_out)
    report = f"{cal.summary()}; held-out recall {recall:.2f} ({counts(held_out)}); held-out elsewhere max {max(d.inliers for d in away)}"
    assert recall > 0, report
    assert not any(d.fired for d in away), report


def test_calibration_refuses_without_negatives(scene: Scene) -> None:
    with pytest.raises(RecogniserError, match="0 negative frames"):
        calibrate(scene.snapshots, scene.calibration_near, [])


FIRE = re.compile(r"^fired: (\d+) inliers of (\d+) matches \(snapshot (\d+)\)$")
SHORT = re.compile(r"^(\d+) inliers of (\d+) matches \(snapshot (\d+)\), need (\d+)$")
KNOWN_REFUSALS = (
    SHORT,
    re.compile(r"^only \d+ ratio-test matches \(snapshot \d+\), need \d+ inliers$"),
    re.compile(r"^\d+ inliers of \d+ matches \(snapshot \d+\) is a ratio of [\d.]+, need [\d.]+$"),
    re.compile(r"^\d+ inliers of \d+ matches \(snapshot \d+\) but the homography (folds the frame|has a \d+ degree corner), need corners"),
    re.compile(r"^0 inliers of \d+ matches \(snapshot \d+\): no homography found, need \d+$"),
    re.compile(r"^no ratio-test matches"),
)


def test_every_decision_says_why(scene: Scene, recogniser: Recogniser) -> None:
    blank = recogniser.check(np.full((120, 160, 3), 128, np.uint8))
    assert not blank.fired and blank.best_snapshot is None
    assert re.fullmatch(r"only 0 keypoints in the image, need at least 10", blank.reason), blank.reason

    fire = next(d for d in (recogniser.check(img) for img in scene.near) if d.fired)
    m = FIRE.match(fire.reason)
    assert m and (int(m[1]), int(m[2]), int(m[3])) == (fire.inliers, fire.matches, fire.best_snapshot), fire.reason

    away = [recogniser.check(img) for _, img in scene.elsewhere]
    for d in away:
        assert any(p.match(d.reason) for p in KNOWN_REFUSALS), d.reason
    short = [d for d in away if SHORT.match(d.reason)]
    assert short, [d.reason for d in away]
    for d in short:
        m = SHORT.match(d.reason)
        assert m is not None
        assert (int(m[1]), int(m[2]), int(m[3]), int(m[4])) == (d.inliers, d.matches, d.best_snapshot, recogniser.settings.min_inliers)
        assert d.inlier_ratio == pytest.approx(d.inliers / d.matches)


def test_a_snapshot_without_keypoints_is_refused_at_build_time(scene: Scene) -> None:
    with pytest.raises(RecogniserError, match=r"snapshot 1: only 0 keypoints, need at least 10"):
        Recogniser.from_images([scene.snapshots[0], np.zeros((120, 160, 3), np.uint8)])
    with pytest.raises(RecogniserError, match="uint8"):
        describe(np.zeros((120, 160, 3), np.float32))


@pytest.mark.parametrize(
    ("make", "field", "allowed"),
    [
        (lambda: RecogniserSettings(ratio=1.5), "RecogniserSettings.ratio=1.5", "(0, 1]"),
        (lambda: RecogniserSettings(ransac_px=0.0), "RecogniserSettings.ransac_px=0.0", "from 0.1 to 50.0 pixels"),
        (lambda: RecogniserSettings(min_inliers=3), "RecogniserSettings.min_inliers=3", "from 4 to 10000 inliers"),
        (lambda: RecogniserSettings(min_inlier_ratio=-0.1), "RecogniserSettings.min_inlier_ratio=-0.1", "from 0.0 to 1.0"),
        (lambda: RecogniserSettings(ransac_method="lmeds"), "RecogniserSettings.ransac_method='lmeds'", "usac_fast, ransac"),  # type: ignore[arg-type]
        (lambda: FeatureSettings(n_levels=0), "FeatureSettings.n_levels=0", "from 1 to 8 levels"),
        (lambda: FeatureSettings(working_width=2.5), "FeatureSettings.working_width=2.5", "an integer from 64 to 2048 pixels"),  # type: ignore[arg-type]
    ],
)
def test_settings_errors_name_the_field_and_the_allowed_range(make: object, field: str, allowed: str) -> None:
    assert callable(make)
    with pytest.raises(RecogniserError) as err:
        make()
    assert field in str(err.value) and allowed in str(err.value), str(err.value)
    assert isinstance(err.value, TngError)


def test_defaults_are_written_down() -> None:
    s = RecogniserSettings()
    assert (s.ratio, s.ransac_px, s.min_inliers, s.min_inlier_ratio) == (0.8, 3.0, 10, 0.3)
    assert RecogniserSettings.from_dict(s.to_dict()) == s
    with pytest.raises(RecogniserError, match="unknown key"):
        RecogniserSettings.from_dict({"ratio": 0.7, "min_inlier": 12})


def test_saved_recogniser_gives_identical_decisions(scene: Scene, recogniser: Recogniser) -> None:
    images = dict(zip(recogniser.names or (), scene.snapshots, strict=True))
    data = json.loads(json.dumps(recogniser.to_dict()))
    loaded = Recogniser.from_dict(data, images.__getitem__)
    frames = scene.near[::4] + [img for _, img in scene.elsewhere[::3]]
    assert [loaded.check(img) for img in frames] == [recogniser.check(img) for img in frames]

    calibrated = calibrate(scene.snapshots, scene.calibration_near[::3], scene.calibration_elsewhere[::3], names=list(images))
    again = Recogniser.from_dict(json.loads(json.dumps(calibrated.to_dict())), images.__getitem__)
    assert again.calibration == calibrated.calibration and again.settings == calibrated.settings
    assert [again.check(img) for img in frames] == [calibrated.check(img) for img in frames]

    with pytest.raises(RecogniserError, match="format"):
        Recogniser.from_dict({"snapshots": []}, images.__getitem__)
    with pytest.raises(RecogniserError, match="no names"):
        Recogniser.from_images(scene.snapshots).to_dict()


def test_still_fires_at_the_crossing_in_the_evening(scene: Scene, recogniser: Recogniser) -> None:
    """The paper's "4 weeks later", lighting only: dim orange light from the other side."""
    evening = [recogniser.check(img) for img in scene.evening_near]
    base = [recogniser.check(img) for img in scene.near]
    report = f"evening inliers/matches: {counts(evening)}; base: {counts(base)}"
    assert any(d.fired for d in evening), report


def test_matrix_matching_equals_opencv_knn_ratio_test(scene: Scene, recogniser: Recogniser) -> None:
    """The batched matcher gives exactly the ratio-test matches of OpenCV's brute-force 2-NN."""
    ratio = recogniser.settings.ratio
    for img in [*scene.near[:5], *(im for _, im in scene.elsewhere[:5])]:
        query = describe(img)
        ours = recogniser._all_ratio_matches(query)
        for snap, (src, dst) in zip(recogniser.snapshots, ours, strict=True):
            pairs = cv2.BFMatcher(cv2.NORM_HAMMING).knnMatch(query.descriptors, snap.descriptors, k=2)
            kept = [m for m, n in pairs if m.distance < ratio * n.distance]
            assert len(kept) == len(src)
            np.testing.assert_array_equal(src, query.points[[m.queryIdx for m in kept]])
            np.testing.assert_array_equal(dst, snap.points[[m.trainIdx for m in kept]])


def test_calibration_keeps_at_most_the_asked_snapshots(scene: Scene) -> None:
    images = [*scene.snapshots, *scene.calibration_near[:2]]
    names = [f"s{i}" for i in range(len(images))]
    rec = calibrate(images, scene.calibration_near[2:], scene.calibration_elsewhere, names=names, max_snapshots=2)
    cal = rec.calibration
    assert cal is not None and cal.offered == len(images)
    assert 1 <= len(rec.snapshots) == len(cal.kept) <= 2
    assert rec.names == tuple(names[i] for i in cal.kept)
    assert "of 5 snapshot images" in cal.summary()
    # The kept subset's numbers are the ones the recogniser decides with.
    assert cal.min_inliers == max(RecogniserSettings().min_inliers, cal.negative_max + cal.margin)
    with pytest.raises(RecogniserError, match="max_snapshots=0"):
        calibrate(images, scene.calibration_near, scene.calibration_elsewhere, max_snapshots=0)


def test_confirmation_fires_once_per_run_of_consecutive_fires() -> None:
    confirm = Confirmation(2)
    seen = [confirm.update(f) for f in [True, False, True, True, True, False, True, True]]
    assert seen == [False, False, False, True, False, False, False, True]
    with pytest.raises(RecogniserError, match=r"Confirmation\.frames=0"):
        Confirmation(0)


# ---- the feature gate (place_gate): pooled encoder features first, keypoints only when alike -------


def test_the_feature_gate_keeps_every_fire_and_skips_keypoints_elsewhere(scene: Scene) -> None:
    from tng_studio.learning.encoder import load_encoder
    from tng_studio.learning.place_gate import FeatureGate, GateError, calibrate_gate

    encoder = load_encoder()

    def pooled(images: list[np.ndarray]) -> np.ndarray:
        return np.asarray(encoder.encode_pooled(np.stack(images)))

    rec = calibrate(scene.snapshots, scene.calibration_near, scene.calibration_elsewhere, names=["a", "b", "c"])
    assert rec.calibration is not None
    kept = [scene.snapshots[i] for i in rec.calibration.kept]
    fired = np.array(rec.calibration.positive_inliers) >= rec.calibration.min_inliers
    positives = pooled(scene.calibration_near)
    gate = calibrate_gate(encoder.id, pooled(kept), positives, pooled(scene.calibration_elsewhere), fired)
    gated = rec.with_gate(gate)
    assert gate.threshold == pytest.approx(gate.positive_min - 0.10, abs=1e-3)
    assert all(gate.passes(f)[0] for f in positives[fired])  # never refuses a positive the recogniser fires on

    # Held out (the query pass, never seen): every frame that fires on keypoints passes the gate, and
    # most of the route elsewhere is refused without keypoints.
    near, away = pooled(scene.near), pooled([img for _, img in scene.elsewhere])
    fires = [f for f, img in zip(near, scene.near, strict=True) if rec.check(img).fired]
    assert fires and all(gate.passes(f)[0] for f in fires), gate.summary()
    refused = [gated.screen(f) for f in away]
    share = sum(d is not None for d in refused) / len(refused)
    assert share >= 0.75, f"the gate refused only {100 * share:.0f}% of {len(refused)} frames elsewhere: {gate.summary()}"
    evening = [f for f, img in zip(pooled(scene.evening_near), scene.evening_near, strict=True) if rec.check(img).fired]
    assert evening and all(gate.passes(f)[0] for f in evening), gate.summary()  # measured: 34 of 34 kept
    said = next(d for d in refused if d is not None)
    assert not said.fired and said.reason.startswith("unlike the place: feature similarity") and "keypoints not tried" in said.reason

    # Saved with the recogniser and read back: the same first look.
    again = Recogniser.from_dict(json.loads(json.dumps(gated.to_dict())), lambda name: kept[0])
    assert again.gate is not None and again.gate.threshold == gate.threshold
    assert [again.screen(f) is None for f in away] == [d is None for d in refused]
    assert Recogniser.from_dict(json.loads(json.dumps(rec.to_dict())), lambda name: kept[0]).gate is None  # older files: no gate
    with pytest.raises(GateError, match="got 7 features, expected 1280"):
        gate.similarity(np.zeros(7, np.float32))
    with pytest.raises(GateError, match="negatives must be a non-empty"):
        calibrate_gate(encoder.id, pooled(kept), near, near[:0])
    with pytest.raises(GateError, match="groups must name the pass of each of the"):
        calibrate_gate(encoder.id, pooled(kept), positives, pooled(scene.calibration_elsewhere), fired, groups=np.zeros(2))
    with pytest.raises(GateError, match="missing or malformed field"):
        FeatureGate.from_dict({"encoder": encoder.id})


def test_match_returns_the_inlier_pairs_that_show_how_the_view_moved(scene: Scene) -> None:
    """``Recogniser.match``: the homography's inlier point pairs, here between a snapshot and the
    same image shifted 12 px to the left (the camera turned right): every pair moved by 24 working
    pixels (the 160 px camera is described at 320 px)."""
    image = scene.snapshots[0]
    shifted = np.zeros_like(image)
    shifted[:, :-12] = image[:, 12:]
    rec = Recogniser.from_images([image])
    m = rec.match(rec.describe(shifted))
    assert m.score.accepted and m.homography is not None, m.score.reason
    assert len(m.frame_points) == m.score.inliers >= 20
    dx = np.median(m.snapshot_points[:, 0] - m.frame_points[:, 0])
    assert abs(dx - 24) <= 1.5, dx
    # The frame's view moved left: its camera turned right, so the snapshot's is turned left of it,
    # by about atan(12 / 113) = 6 degrees (the camera's focal length is 113 px at 160 px).
    turn = m.turn(70.58)
    assert turn is not None and 4.5 < math.degrees(turn) < 7.5, turn


def _seen(points: np.ndarray, back_m: float, turned_deg: float, size: tuple[int, int], hfov_deg: float) -> tuple[np.ndarray, np.ndarray]:
    """Pixels of 3D ``points`` (x right, y down, z ahead, metres) for a camera ``back_m`` behind
    the origin, turned ``turned_deg`` to its left; and which of them it sees."""
    w, h = size
    f = 0.5 * w / math.tan(math.radians(hfov_deg) / 2)
    q = points - np.array([0.0, 0.0, -back_m])
    a = math.radians(turned_deg)
    x, z = q[:, 0] * math.cos(a) + q[:, 2] * math.sin(a), -q[:, 0] * math.sin(a) + q[:, 2] * math.cos(a)
    uv = np.stack([w / 2 + f * x / z, h / 2 + f * q[:, 1] / z], axis=1)
    return uv, (z > 0) & (uv[:, 0] >= 0) & (uv[:, 0] < w) & (uv[:, 1] >= 0) & (uv[:, 1] < h)


def test_a_turned_frame_spreads_its_inliers_as_if_it_faced_the_snapshot() -> None:
    """``PairMatch.spread`` on exact projections of one scene (4-9 m deep): a frame 1 m behind the
    snapshot reads 0.15; turned 15-25 degrees it reads up to 0.09 less (points towards one side
    of the image spread wider), as if nearer. Given the field of view, the frame's points are
    turned to the snapshot's heading first and it reads within 0.01 of the facing frame; at the
    snapshot's own place, turned, exactly 0."""
    hfov, size = 70.58, (320, 240)
    rng = np.random.default_rng(0)
    scene = np.stack([rng.uniform(-3, 3, 400), rng.uniform(-1, 1, 400), rng.uniform(4, 9, 400)], axis=1)
    snapshot, in_snapshot = _seen(scene, 0.0, 0.0, size, hfov)

    def match(back_m: float, turned_deg: float) -> PairMatch:
        frame, in_frame = _seen(scene, back_m, turned_deg, size, hfov)
        both = in_frame & in_snapshot
        n = int(both.sum())
        return PairMatch(SnapshotScore(0, n, n, 90.0, True, "exact"), None, frame[both], snapshot[both], *size)

    facing = match(1.0, 0.0).spread(hfov)
    assert facing is not None and 0.12 < facing < 0.18, facing
    for turned in (-15.0, 15.0, 25.0):
        m = match(1.0, turned)
        plain, turned_back = m.spread(), m.spread(hfov)
        assert plain is not None and turned_back is not None
        assert facing - plain > 0.04, (turned, plain, facing)
        assert abs(turned_back - facing) < 0.01, (turned, turned_back, facing)
        at_place = match(0.0, turned).spread_if(12, hfov)
        assert at_place is not None and abs(at_place) < 1e-6, (turned, at_place)
    assert match(0.0, 15.0).spread_if(1000, hfov) is None  # too few inliers to say


def test_the_recognisers_score_line_says_when_there_was_nothing_to_score_it_on() -> None:
    """One pass per trajectory keeps none back: the line says so, not "0/0 edges found" (which
    reads as a failure) nor a rate of "None"."""
    from tng_studio.learning.models import metrics_summary

    nothing = {"edges_found": 0, "edges": 0, "places_found": 0, "places": 0, "false_fires": 0, "false_fires_per_100m": None}
    assert metrics_summary("recogniser", {"held_out": nothing}).startswith("no held-out pass to score it on")
    scored = {**nothing, "edges_found": 2, "edges": 3, "places_found": 4, "places": 5, "false_fires_per_100m": None}
    assert metrics_summary("recogniser", {"held_out": scored}) == "2/3 edges found (4/5 places), 0 false fires (? per 100 m elsewhere)"
