"""Properties of graph import and world loading over generated inputs (Hypothesis): starting from a
real exported graph and a real world file, any mutation of values, types or nesting either loads
or is refused with the project's own error — and a refused graph leaves the project byte-identical;
mutated camera pictures decode to the camera's size or are refused with a usage error naming the file."""

from __future__ import annotations

import copy
import json
import shutil
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from test_integrity import digest, taught

from sim.errors import SimError
from sim.world import WORLDS_DIR, World, parse_world
from tng_studio import graph_file
from tng_studio.errors import TngError
from tng_studio.store import ProjectStore

SETTINGS = settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])

odd = st.sampled_from([10**400, float("inf"), float("-inf"), float("nan"), 1e308, -1e308, "T1\n", "", "T9", 2**63, -1])
# No subnormal floats: the encoder's sessions flush them to zero for the whole process (a processor
# setting), after which Hypothesis cannot represent them; tiny values are still drawn.
leaves = st.none() | st.booleans() | st.integers() | st.floats(allow_nan=True, allow_subnormal=False) | st.text(max_size=8) | odd
json_values = st.recursive(
    leaves, lambda inner: st.lists(inner, max_size=3) | st.dictionaries(st.text(max_size=6), inner, max_size=3), max_leaves=8
)


def nested(depth: int) -> Any:
    value: Any = []
    for _ in range(depth):
        value = [value]
    return value


deep = st.integers(min_value=50, max_value=5000).map(nested)


def slots(doc: Any) -> list[tuple[Any, Any]]:
    """(container, key) of every value inside ``doc``, in a fixed order."""
    out, queue = [], [doc]
    while queue:
        node = queue.pop(0)
        items = list(node.items()) if isinstance(node, dict) else list(enumerate(node)) if isinstance(node, list) else []
        for key, value in items:
            out.append((node, key))
            if isinstance(value, dict | list):
                queue.append(value)
    return out


@st.composite
def mutated(draw: st.DrawFn, base: Any) -> Any:
    """``base`` with one to three values replaced (any JSON, odd numbers, deep nesting), removed or duplicated."""
    doc = copy.deepcopy(base)
    for _ in range(draw(st.integers(min_value=1, max_value=3))):
        places = slots(doc)
        parent, key = places[draw(st.integers(min_value=0, max_value=len(places) - 1))]
        how = draw(st.sampled_from(["replace", "replace", "remove", "duplicate"]))
        if how == "remove":
            del parent[key]
        elif how == "duplicate" and isinstance(parent, list):
            parent.append(copy.deepcopy(parent[key]))
        else:
            parent[key] = draw(json_values | odd)
    places = slots(doc)
    if places and draw(st.booleans()) and draw(st.booleans()):  # a quarter of inputs: nested far too deep
        parent, key = places[draw(st.integers(min_value=0, max_value=len(places) - 1))]
        parent[key] = draw(deep)
    return doc


@pytest.fixture(scope="module")
def project(tmp_path_factory: pytest.TempPathFactory) -> Any:
    work = tmp_path_factory.mktemp("graph-props")
    taught(work / "pristine").close()
    shutil.copytree(work / "pristine", work / "proj")
    state = {"store": ProjectStore.open(work / "proj"), "pristine": work / "pristine", "root": work / "proj"}
    state["graph"] = json.loads(json.dumps(state["store"].export_graph()))
    yield state
    state["store"].close()


@SETTINGS
@given(data=st.data())
def test_a_mutated_graph_loads_or_is_refused_changing_nothing(project: dict[str, Any], data: st.DataObject) -> None:
    doc = data.draw(mutated(project["graph"]))
    store: ProjectStore = project["store"]
    before = digest(project["root"])
    try:
        graph_file.import_graph(store, doc)
    except TngError:
        assert digest(project["root"]) == before
    else:  # loaded: back to the pristine project for the next example
        store.close()
        shutil.rmtree(project["root"])
        shutil.copytree(project["pristine"], project["root"])
        project["store"] = ProjectStore.open(project["root"])


@SETTINGS
@given(text=st.text(max_size=200) | st.binary(max_size=200).map(lambda b: b.decode("latin-1")))
def test_any_text_decodes_to_json_or_is_refused(text: str) -> None:
    try:
        graph_file.decode(text.encode("utf-8", "surrogatepass"), "upload.json")
    except TngError as exc:
        assert "upload.json" in str(exc)


WORLD = json.loads((WORLDS_DIR / "office.json").read_text())


@SETTINGS
@given(doc=mutated(WORLD))
def test_a_mutated_world_loads_or_is_refused_with_a_world_error(doc: Any) -> None:
    try:
        world = parse_world(doc, "office.json")
    except SimError as exc:
        assert str(exc).startswith("office.json: ")
    else:
        assert isinstance(world, World) and all(0 < s <= 1000 for s in world.size)


def _camera_files() -> list[bytes]:
    """A real camera picture of the office as PNG and as JPEG (what a user uploads as a goal)."""
    import cv2

    from sim.sim import Sim
    from sim.world import load_world

    with Sim(load_world("office")) as sim:
        image = sim.reset(0, "T1").image
    bgr = image[:, :, ::-1]
    return [cv2.imencode(ext, bgr)[1].tobytes() for ext in (".png", ".jpg")]


CAMERA_FILES = _camera_files()


@st.composite
def mutated_pictures(draw: st.DrawFn) -> bytes:
    """A camera PNG or JPEG with bytes flipped, cut, repeated or spliced in (headers included)."""
    data = bytearray(draw(st.sampled_from(CAMERA_FILES)))
    for _ in range(draw(st.integers(1, 4))):
        kind = draw(st.sampled_from(["flip", "cut", "splice", "repeat"]))
        at = draw(st.integers(0, max(0, len(data) - 1)))
        if kind == "flip" and data:
            data[at] = draw(st.integers(0, 255))
        elif kind == "cut":
            del data[at : at + draw(st.integers(1, 4096))]
        elif kind == "splice":
            data[at:at] = draw(st.binary(min_size=1, max_size=64))
        else:
            data[at:at] = data[at : at + draw(st.integers(1, 512))] * draw(st.integers(1, 8))
    return bytes(data)


@SETTINGS
@given(content=mutated_pictures() | st.binary(max_size=512))
def test_any_uploaded_picture_decodes_or_is_refused_with_a_usage_error(content: bytes) -> None:
    from tng_studio.errors import UsageError
    from tng_studio.studio.goal_cards import read_upload

    try:
        rgb, _ = read_upload("goal.png", content, (160, 120))
    except UsageError as exc:
        assert "goal.png" in str(exc)
    else:
        assert rgb.shape == (120, 160, 3) and rgb.dtype == np.uint8
