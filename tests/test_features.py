"""Training data for the regression controllers, from a real recording: what counts as driving."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from sim.robot import STOP, Command
from sim.sim import Sim
from sim.world import World
from tng_studio.learning.encoder import load_encoder
from tng_studio.learning.features import cache_features, pass_seed, regression_data
from tng_studio.learning.heads import CommandScale
from tng_studio.store import ProjectStore
from tng_studio.teach import TeachingService


def test_pauses_in_a_pass_are_not_driving_examples(tmp_path: Path, office: World) -> None:
    """An operator who stops to mark a place records frames with a zero command there; learned, they
    teach the controller to stop (and drift) in that place. They are left out of its training data."""
    with ProjectStore.create(tmp_path / "p", "office") as store, Sim(office) as sim:
        service = TeachingService(store, sim)
        service.last_observation = sim.reset(0, "T1")
        service.start_pass("Hall")
        for k in range(30):
            service.step(STOP if 12 <= k < 20 else Command(0.4, 0.1 if k % 2 else 0.0))  # a pause of 8 frames
        service.stop_pass()
        (p,) = store.passes("Hall")
        frames = store.frames(p.id)
        moving = [f for f in frames if f.v != 0.0 or f.w != 0.0]
        assert 0 < len(moving) < len(frames)
        encoder = load_encoder()
        cache_features(store, encoder, [p])
        scale = CommandScale()
        x, y = regression_data(store, encoder.id, [p], scale, augment=False)
        assert len(x) == len(y) == len(moving)
        assert np.allclose(y, scale.to_output(np.array([f.v for f in moving]), np.array([f.w for f in moving])))
        xa, _ = regression_data(store, encoder.id, [p], scale, augment=True)  # with its shifted and photometric copies
        assert len(xa) == 3 * len(moving)


def test_a_pass_draws_its_augmentations_by_which_pass_it_is_not_by_its_id(tmp_path: Path, office: World) -> None:
    """A pass handed over from a Ray task is stored under whatever id is free: the same pass of the
    same trajectory must draw the same shifted and photometric copies under any id."""
    with ProjectStore.create(tmp_path / "p", "office") as store, Sim(office) as sim:
        service = TeachingService(store, sim)
        service.last_observation = sim.reset(0, "T1")
        service.start_pass("Hall")
        for _ in range(6):
            service.step(Command(0.4, 0.0))
        service.stop_pass()
        (p,) = store.passes("Hall")
    assert pass_seed(dataclasses.replace(p, id=p.id + 17)) == pass_seed(p)
    assert pass_seed(dataclasses.replace(p, number=p.number + 1)) != pass_seed(p)
    assert pass_seed(dataclasses.replace(p, trajectory_id=p.trajectory_id + 1)) != pass_seed(p)
