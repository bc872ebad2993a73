"""Controllers trained for the changes a building goes through: recorded poses rendered again in
changed copies of the building (light, furniture, posters, people), labelled by the expert."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from sim.expert import Expert
from sim.sim import Sim
from sim.variations import PRESETS, apply_variation
from sim.world import World
from tng_studio.errors import UsageError
from tng_studio.jobs import JobContext
from tng_studio.learning.changed_views import CHANGE_KINDS, cache_changed_views, check_changes, load_changed_views, training_change
from tng_studio.learning.encoder import load_encoder
from tng_studio.learning.features import cache_features, changed_views_path, regression_data
from tng_studio.learning.heads import CommandScale
from tng_studio.learning.train import job_regression
from tng_studio.store import ProjectStore
from tng_studio.teach import TeachingService

ASPECTS = {"light": "lighting", "furniture": "props", "posters": "posters", "people": "pedestrians"}


@pytest.mark.parametrize("kind", CHANGE_KINDS)
def test_each_change_alters_its_own_aspect_of_the_building_and_no_other(kind: str, loops: World) -> None:
    changed = apply_variation(loops, training_change([kind], np.random.default_rng(3), "training-0"), 3)
    for change, aspect in ASPECTS.items():
        same = getattr(changed, aspect) == getattr(loops, aspect)
        assert same != (change == kind), f"{kind}: {aspect} {'unchanged' if not same else 'changed'}"
    assert changed.walls == loops.walls and changed.routes == loops.routes


def test_the_changes_are_drawn_afresh_and_are_none_of_the_named_variations(loops: World) -> None:
    """The evaluation's "four weeks later" is a named variation with its seed: training never draws it."""
    draws = [training_change(CHANGE_KINDS, np.random.default_rng(s), f"training-{s}") for s in range(5)]
    assert len({d.light_direction for d in draws}) == 5 and len({d.ambient_scale for d in draws}) == 5
    for d in draws:
        assert d.name not in PRESETS
        assert all(dataclasses.replace(d, name=p.name, description=p.description) != p for p in PRESETS.values())


def test_unknown_changes_are_refused_naming_the_known_ones(cli: object, tmp_path: Path) -> None:
    with pytest.raises(UsageError, match="'sun' is not a change; choose from light, furniture, posters, people"):
        check_changes(["light", "sun"])
    assert check_changes(["people", "light"]) == ("light", "people")  # one order, whatever the caller's
    out = cli("train", "--project", "anything", "--changes", "light,sun", projects=tmp_path)  # type: ignore[operator]
    assert out.returncode == 2 and "--changes light,sun: changes: 'sun' is not a change" in out.stderr, out.stderr


def _expert_pass(root: Path, loops: World, frames: int = 40) -> None:
    with ProjectStore.create(root, "loops") as store, Sim(loops) as sim:
        service = TeachingService(store, sim)
        service.last_observation = sim.reset(0, "L1")
        expert = Expert(loops.route("L1"))
        expert.reset(sim.pose)
        service.start_pass("L1", driver="expert", route="L1")
        for _ in range(frames):
            service.step(expert.act(sim.pose, sim.dt), driver="expert")
        service.stop_pass()


def test_changed_views_are_labelled_by_the_expert_and_drawn_the_same_again(tmp_path: Path, loops: World) -> None:
    root = tmp_path / "p"
    _expert_pass(root, loops)
    encoder = load_encoder()
    with ProjectStore.open(root) as store:
        (p,) = store.passes("L1")
        frames = store.frames(p.id)
        stats = cache_changed_views(store, encoder, [p], CHANGE_KINDS)
        assert stats.cached == 1 and stats.images == len(frames)  # one view per frame, the corridor has room
        views = load_changed_views(store, encoder.id, p.id, CHANGE_KINDS)
        assert views is not None and views.columns.shape[0] == len(frames) and views.pooled.shape == (len(frames), 1280)
        # the expert's label at a pose up to 0.35 m and 12 degrees off its lane: a correction back to it
        assert np.all(np.abs(views.w) > 0.0) and np.all(views.v > 0.0)
        assert load_changed_views(store, encoder.id, p.id, ["light"]) is None  # made for other changes
        assert cache_changed_views(store, encoder, [p], CHANGE_KINDS).cached == 0  # current: not made again
        first = {k: np.array(v) for k, v in np.load(changed_views_path(store, encoder.id, p.id)).items()}
        changed_views_path(store, encoder.id, p.id).unlink()
        cache_changed_views(store, encoder, [p], CHANGE_KINDS)
        again = dict(np.load(changed_views_path(store, encoder.id, p.id)))
        assert first.keys() == again.keys() and all(np.array_equal(first[k], again[k]) for k in first)
        cache_features(store, encoder, [p])
        scale = CommandScale()
        x, _ = regression_data(store, encoder.id, [p], scale)
        changed = lambda q: load_changed_views(store, encoder.id, q.id, CHANGE_KINDS)  # noqa: E731
        more, _ = regression_data(store, encoder.id, [p], scale, more_views=changed)
        assert len(more) == len(x) + len(frames)


def test_the_regression_job_trains_under_the_changes_asked_for(tmp_path: Path, loops: World) -> None:
    root = tmp_path / "p"
    _expert_pass(root, loops, frames=30)
    with ProjectStore.open(root) as store, open(tmp_path / "job.log", "w") as log:
        params = {"trajectory": "L1", "changes": ["light", "posters"], "config": {"epochs": 1}}
        model_id = job_regression(JobContext(store, store.add_job("regression", params), log))
        (record,) = [m for m in store.models() if m.id == model_id]
        assert record.meta["changes"] == ["light", "posters"]
    assert "changed views (light, posters): 30 rendered for 1 passes" in (tmp_path / "job.log").read_text()
