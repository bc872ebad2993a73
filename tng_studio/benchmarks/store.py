"""Project store benchmark: the cost of recording a frame while the simulator runs, and opening,
listing and loading a project of 100,000 frames.

    tng-studio bench store [--frames 100000] [--json]
"""

from __future__ import annotations

import statistics
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import cv2

from sim.expert import Expert
from sim.sim import Sim
from sim.world import load_world
from tng_studio.store import FRAME_COLUMNS, ProjectStore
from tng_studio.teach import TeachingService


@dataclass(frozen=True)
class StoreBenchmark:
    record_frames: int
    record_ms_mean: float  # JPEG encode + file + insert, per frame, measured while the sim runs
    record_ms_p99: float
    record_fraction_of_period: float  # mean / control period (target <= 0.10)
    sim_step_ms_mean: float  # the simulator step beside it, for scale
    project_frames: int
    open_and_list_s: float  # open the project and list trajectories with their counts (target < 1 s)
    load_trajectory_frames: int
    load_rows_s: float  # database part of loading one trajectory's frames
    decode_s: float  # decoding its JPEGs
    rows_over_decode: float  # how much of the load the database is


def bench_recording(root: Path, steps: int) -> tuple[float, float, float, int, float]:
    world = load_world("office")
    with ProjectStore.create(root / "rec", "office") as store, Sim(world) as sim:
        service = TeachingService(store, sim)
        service.last_observation = sim.reset(0, "T1")
        expert = Expert(world.route("T1"))
        expert.reset(sim.pose)
        service.start_pass("T1", driver="expert")
        costs, steps_ms = [], []
        original = store.add_frame

        def timed(*args, **kwargs):  # type: ignore[no-untyped-def]
            t = time.perf_counter()
            frame = original(*args, **kwargs)
            costs.append((time.perf_counter() - t) * 1000)
            return frame

        store.add_frame = timed  # type: ignore[method-assign]
        for _ in range(steps):
            t = time.perf_counter()
            service.step(expert.act(sim.pose, sim.dt), driver="expert")
            steps_ms.append((time.perf_counter() - t) * 1000)
        service.stop_pass()
        period_ms = 1000.0 / sim.config.control_hz
    costs.sort()
    mean = statistics.fmean(costs)
    return mean, costs[int(0.99 * (len(costs) - 1))], mean / period_ms, len(costs), statistics.fmean(steps_ms) - mean


def build_large_project(root: Path, frames: int, trajectories: int = 5, distinct_images: int = 2000) -> ProjectStore:
    """A project of ``frames`` rows over ``trajectories`` trajectories. The first trajectory's rows
    point at ``distinct_images`` real rendered JPEGs (cycled), so decoding it costs what it would."""
    world = load_world("office")
    store = ProjectStore.create(root / "big", "office")
    with Sim(world) as sim:
        sim.reset(0, "T1")
        expert = Expert(world.route("T1"))
        expert.reset(sim.pose)
        images = []
        for _ in range(min(distinct_images, 400)):
            images.append(sim.step(expert.act(sim.pose, sim.dt)).image)
    paths = []
    (store.root / "images" / "bench").mkdir(parents=True, exist_ok=True)
    for k in range(distinct_images):
        rel = f"images/bench/{k:06d}.jpg"
        cv2.imwrite(str(store.root / rel), images[k % len(images)][:, :, ::-1], [cv2.IMWRITE_JPEG_QUALITY, 90])
        paths.append(rel)
    per = frames // trajectories
    with store.db.conn:
        for t in range(trajectories):
            tr = store.add_trajectory(f"T{t + 1}", world="office")
            for n in range(3):
                p = store.start_pass(tr.name, "expert")
                count = -(-per // 3)  # round up: at least `frames` rows in all
                rows = [
                    (
                        p.id,
                        seq,
                        seq * 0.1,
                        paths[(n * count + seq) % len(paths)],
                        0.6,
                        0.0,
                        0.06 * seq,
                        0.0,
                        0.0,
                        0.06 * seq,
                        "expert",
                        1.0,
                        2.0,
                        0.0,
                    )
                    for seq in range(count)
                ]
                store.db.conn.executemany(
                    f"INSERT INTO frames ({', '.join(FRAME_COLUMNS)}) VALUES ({', '.join('?' * len(FRAME_COLUMNS))})",
                    rows,
                )
                store.db.conn.execute(
                    "UPDATE passes SET status='complete', frame_count=?, distance=? WHERE id=?",
                    [count, 0.06 * count, p.id],
                )
    store.close()
    return store


def run(frames: int = 100_000, record_steps: int = 300) -> StoreBenchmark:
    with tempfile.TemporaryDirectory(prefix="tng-bench-store-") as tmp:
        root = Path(tmp)
        mean, p99, fraction, n, step_ms = bench_recording(root, record_steps)
        build_large_project(root, frames)
        t = time.perf_counter()
        with ProjectStore.open(root / "big") as store:
            listed = store.trajectories()
            counts = store.counts()
            open_list = time.perf_counter() - t
            assert sum(c["frames"] for c in counts.values()) > 0 and listed
            t = time.perf_counter()
            rows = store.trajectory_frames("T1")
            load_rows = time.perf_counter() - t
            t = time.perf_counter()
            for f in rows:
                store.load_image(f.image)
            decode = time.perf_counter() - t
            total = sum(c["frames"] for c in counts.values())
    return StoreBenchmark(
        record_frames=n,
        record_ms_mean=round(mean, 3),
        record_ms_p99=round(p99, 3),
        record_fraction_of_period=round(fraction, 4),
        sim_step_ms_mean=round(step_ms, 2),
        project_frames=total,
        open_and_list_s=round(open_list, 4),
        load_trajectory_frames=len(rows),
        load_rows_s=round(load_rows, 3),
        decode_s=round(decode, 3),
        rows_over_decode=round(load_rows / decode, 3),
    )


def format_report(b: StoreBenchmark) -> str:
    return "\n".join(
        [
            "store benchmark",
            f"  recording: {b.record_ms_mean:.2f} ms per frame (p99 {b.record_ms_p99:.2f} ms) = "
            f"{100 * b.record_fraction_of_period:.1f}% of the 10 Hz period (target <= 10%); sim step beside it {b.sim_step_ms_mean:.1f} ms",
            f"  project of {b.project_frames:,} frames: open + list trajectories {b.open_and_list_s * 1000:.0f} ms (target < 1 s)",
            f"  load one trajectory ({b.load_trajectory_frames:,} frames): rows {b.load_rows_s:.2f} s, JPEG decode {b.decode_s:.2f} s "
            f"(rows = {100 * b.rows_over_decode:.0f}% of decode)",
        ]
    )
