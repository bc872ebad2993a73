"""``tng-studio bench fuzz``: generated and mutated inputs against graph import, world loading
and goal-image upload decoding.

Each input starts from a real document — a graph exported from a taught project, a bundled world
file, a camera JPEG — and is mutated: values replaced by other types, non-finite or huge
numbers, keys dropped or added, items duplicated, deep nesting, truncated or corrupted text.
Every input must either load or be refused with the project's own error (``TngError`` /
``SimError``); a graph refused by the import must leave the project folder byte-identical.
"""

from __future__ import annotations

import contextlib
import copy
import hashlib
import json
import random
import shutil
import tempfile
import time
import traceback
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from sim.errors import SimError
from sim.world import WORLDS_DIR, parse_world
from tng_studio.errors import TngError
from tng_studio.store import ProjectStore

ODD_VALUES: tuple[Any, ...] = (
    "abc", "", "T1\n", "T9", None, True, False, -1, 0, 1, -0.5, 1e308, -1e308, 10**400, float("inf"), float("-inf"),
    float("nan"), [], {}, [1, 2], ["a", "b"], ["T1"], {"a": 1}, "x" * 10_000, 3.14159, 2**63,
)  # fmt: skip


@dataclass
class FuzzResult:
    inputs: int = 0
    loaded: int = 0
    refused: int = 0  # with TngError / SimError
    tracebacks: int = 0  # any other exception: must be 0
    changed_on_refusal: int = 0  # a refused graph import that changed the project: must be 0
    seconds: float = 0.0
    by_target: dict[str, dict[str, int]] = field(default_factory=dict)
    examples: list[str] = field(default_factory=list)  # the first few tracebacks, for fixing them


def mutate(doc: Any, rng: random.Random, steps: int, nest: bool = False) -> Any:
    """``doc`` with ``steps`` random mutations (a deep copy; ``doc`` is untouched) and, with
    ``nest``, a value nested 10 to 5000 lists deep put last (so no later step walks it)."""
    out = copy.deepcopy(doc)
    for _ in range(steps):
        with contextlib.suppress(OverflowError, ValueError):  # scaling 10**400 by a float: this step is skipped
            out = _mutate_once(out, rng)
    slots = list(_slots(out))
    if nest and slots:
        parent, key = rng.choice(slots)
        parent[key] = _nested(rng.choice((10, 200, 5000)))
    return out


def generate(doc: Any, rng: random.Random) -> tuple[Any, str | None]:
    """One fuzz input from ``doc``: a mutated document, or (15 %) mutated JSON text to decode."""
    steps = rng.choice((1, 1, 2, 3))
    if rng.random() < 0.15:
        return None, _text_variant(mutate(doc, rng, steps), rng)
    return mutate(doc, rng, steps, nest=rng.random() < 0.1), None


def _mutate_once(doc: Any, rng: random.Random) -> Any:
    slots = list(_slots(doc))
    if not slots:
        return _odd(rng)
    parent, key = rng.choice(slots)
    op = rng.random()
    if op < 0.6:
        parent[key] = _odd(rng)
    elif op < 0.75 and isinstance(parent, dict):
        del parent[key]
    elif op < 0.85 and isinstance(parent, list):
        parent.insert(rng.randrange(len(parent) + 1), copy.deepcopy(parent[key]))
    elif op < 0.92 and isinstance(parent[key], int | float) and not isinstance(parent[key], bool):
        parent[key] = parent[key] * rng.choice((-1, 10, 1e6, 1e300)) + rng.uniform(-5, 5)
    elif isinstance(parent, dict):
        parent[rng.choice(("extra", "id", "display", "weight", "at_m", "nodes"))] = _odd(rng)
    else:
        parent[key] = str(parent[key])[:50]
    return doc


def _odd(rng: random.Random) -> Any:
    """An odd value, copied: the inputs are mutated further, and the table must stay as written."""
    return copy.deepcopy(rng.choice(ODD_VALUES))


def _slots(doc: Any) -> Any:
    """(container, key) of every value inside ``doc``, breadth first, at most 2000 of them."""
    queue, seen = [doc], 0
    while queue and seen < 2000:
        node = queue.pop(0)
        items = list(node.items()) if isinstance(node, dict) else list(enumerate(node)) if isinstance(node, list) else []
        for key, value in items:
            seen += 1
            yield node, key
            if isinstance(value, dict | list):
                queue.append(value)


def _nested(depth: int) -> Any:
    value: Any = 1
    for _ in range(depth):
        value = [value]
    return value


def _text_variant(doc: Any, rng: random.Random) -> str:
    """The document as JSON text, truncated, corrupted at one byte, or nested past any parser's depth."""
    text = json.dumps(doc)
    kind = rng.random()
    if kind < 0.4:
        return text[: rng.randrange(len(text))]
    if kind < 0.7:
        i = rng.randrange(len(text))
        return text[:i] + rng.choice('{}[]",:x\\\0') + text[i + 1 :]
    depth = rng.choice((1000, 100_000))
    return text[:-1] + ', "deep": ' + "[" * depth + "]" * depth + "}"


def _digest(root: Path) -> str:
    h = hashlib.sha256()
    for p in sorted(root.rglob("*")):
        if p.is_file() and not p.name.endswith("-shm"):
            h.update(p.relative_to(root).as_posix().encode() + b"\0" + p.read_bytes())
    return h.hexdigest()


def _camera_image(seed: int) -> np.ndarray:
    ys, xs = np.mgrid[0:120, 0:160]
    return np.clip(np.stack([xs * 1.5 + seed * 10, ys * 2.0, (xs + ys + seed * 30) % 255], axis=-1), 0, 255).astype(np.uint8)


def build_project(root: Path) -> ProjectStore:
    """A small taught project: three trajectories, each with a pass, three edges with
    intersection snapshots (their own image files) and a goal."""
    store = ProjectStore.create(root, world="office")
    for name in ("T1", "T2", "T3"):
        store.add_trajectory(name)
        p = store.start_pass(name, "operator")
        for k in range(3):
            store.add_frame(p.id, _camera_image(k), 0.1 * k, 0.5, 0.0, (0.5 * k, 0.0, 0.0, 0.5 * k), "operator")
        store.finish_pass(p.id)
    for k, (a, b) in enumerate((("T1", "T2"), ("T2", "T3"), ("T3", "T1"))):
        store.add_snapshot("intersection", a, images=[(_camera_image(10 + k), None)], edge_to=b, at_m=0.5)
        store.set_display(a, 0.2 + 0.3 * k, 0.5)
    store.add_snapshot("goal", "T1", frames=store.frames(1)[:1], label="desk")
    return store


class _GraphTarget:
    """Graph import into a real project; a loaded input is undone by restoring a pristine copy."""

    def __init__(self, work: Path) -> None:
        from tng_studio import graph_file

        self.graph_file = graph_file
        self.pristine, self.root = work / "pristine", work / "proj"
        build_project(self.pristine).close()
        shutil.copytree(self.pristine, self.root)
        self.store = ProjectStore.open(self.root)
        self.base = json.loads(json.dumps(self.store.export_graph()))
        self.digest = _digest(self.root)

    def input(self, rng: random.Random) -> Any:
        return generate(self.base, rng)

    def run(self, given: tuple[Any, str | None]) -> tuple[bool, bool]:
        """(loaded, changed on refusal) for one generated input; raises what the import raised."""
        doc, text = given
        try:
            data = self.graph_file.decode(text, "fuzz.json") if text is not None else doc
            self.graph_file.import_graph(self.store, data)
        except (TngError, SimError):
            return False, _digest(self.root) != self.digest
        self._restore()
        return True, False

    def _restore(self) -> None:
        self.store.close()
        shutil.rmtree(self.root)
        shutil.copytree(self.pristine, self.root)
        self.store = ProjectStore.open(self.root)

    def close(self) -> None:
        self.store.close()


class _WorldTarget:
    def __init__(self) -> None:
        self.bases = [json.loads(p.read_text()) for p in sorted(WORLDS_DIR.glob("*.json"))]

    def input(self, rng: random.Random) -> Any:
        return generate(rng.choice(self.bases), rng)

    def run(self, given: tuple[Any, str | None]) -> tuple[bool, bool]:
        from sim.world import load_world

        doc, text = given
        if text is not None:
            with tempfile.NamedTemporaryFile("w", suffix=".json", delete=False) as f:
                f.write(text)
            try:
                load_world(f.name)
            finally:
                Path(f.name).unlink()
        else:
            parse_world(doc, "fuzz.json")
        return True, False


class _UploadTarget:
    """``read_upload`` of the Navigate panel: camera JPEGs and PNGs, truncated, corrupted or resized."""

    def __init__(self) -> None:
        from tng_studio.studio.goal_cards import read_upload

        self.read_upload = read_upload
        img = _camera_image(3)[:, :, ::-1]
        self.files = [cv2.imencode(".jpg", img)[1].tobytes(), cv2.imencode(".png", img)[1].tobytes()]

    def input(self, rng: random.Random) -> bytes:
        data = bytearray(rng.choice(self.files))
        kind = rng.random()
        if kind < 0.3:
            data = data[: rng.randrange(len(data))]
        elif kind < 0.7:
            for _ in range(rng.randint(1, 20)):
                data[rng.randrange(len(data))] = rng.randrange(256)
        elif kind < 0.8:
            data = bytearray(rng.randbytes(rng.randrange(0, 5000)))
        return bytes(data)

    def run(self, given: bytes) -> tuple[bool, bool]:
        self.read_upload("fuzz.img", given, (160, 120))
        return True, False


def run(n: int = 10_000, seed: int = 0, progress: Callable[[int], None] | None = None) -> FuzzResult:
    """Try ``n`` inputs: 45 % graph imports, 45 % world files, 10 % uploads."""
    rng = random.Random(seed)
    result = FuzzResult()
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="tng-bench-fuzz-") as tmp:
        graph = _GraphTarget(Path(tmp))
        targets: dict[str, Any] = {"graph import": graph, "world loading": _WorldTarget(), "upload decoding": _UploadTarget()}
        weights = (0.45, 0.45, 0.10)
        try:
            for i in range(n):
                name = rng.choices(list(targets), weights)[0]
                tally = result.by_target.setdefault(name, {"inputs": 0, "loaded": 0, "refused": 0, "tracebacks": 0})
                tally["inputs"] += 1
                result.inputs += 1
                given = targets[name].input(rng)
                try:
                    loaded, changed = targets[name].run(given)
                except (TngError, SimError):
                    tally["refused"] += 1
                    result.refused += 1
                except Exception:
                    tally["tracebacks"] += 1
                    result.tracebacks += 1
                    if len(result.examples) < 5:
                        result.examples.append(f"{name}: {traceback.format_exc(limit=3)}")
                else:
                    if loaded:
                        tally["loaded"] += 1
                        result.loaded += 1
                    else:
                        tally["refused"] += 1
                        result.refused += 1
                        result.changed_on_refusal += changed
                if progress and i % 1000 == 0:
                    progress(i)
        finally:
            graph.close()
    result.seconds = round(time.perf_counter() - t0, 2)
    return result


def format_report(r: FuzzResult) -> str:
    lines = [
        f"fuzz: {r.inputs} inputs in {r.seconds:.1f} s — {r.loaded} loaded, {r.refused} refused with the project's error, "
        f"{r.tracebacks} tracebacks, {r.changed_on_refusal} changes on refusal"
    ]
    for name, t in r.by_target.items():
        lines.append(
            f"  {name:16} {t['inputs']:>6} inputs {t['loaded']:>6} loaded {t['refused']:>6} refused {t['tracebacks']:>3} tracebacks"
        )
    lines += [f"  traceback: {e}" for e in r.examples]
    return "\n".join(lines)
