"""Where the robot is: one belief over every place of every taught trajectory, updated each step.

A discrete Bayes filter (the way teach-and-repeat systems localise: SPTM's temporally smoothed
place search, VT&R's localisation against the taught path). The state is *which trajectory and
how many metres along it*; each trajectory is cut into bins of :attr:`LocaliserSettings.bin_m`
metres and every trajectory is a loop (as the planner treats them).

* **Motion** (every step): wheel odometry moves the belief along its trajectory by the metres
  driven (backwards too) and spreads it by :attr:`~LocaliserSettings.odometry_var_per_m` a metre,
  because a lane driven a little differently from the recording and slipping wheels make metres
  uncertain in proportion to the metres driven. A small :attr:`~LocaliserSettings.floor` of
  probability everywhere keeps every place recoverable (a person moved the robot, a wrong turn).
* **Appearance** (every step, unless the robot turns in place): the similarity of the frame's
  pooled features to the recorded frames near each bin (the best of the passes), and the
  trajectory classifier ``g`` on the same features, weigh each bin. The similarity's scale is
  calibrated from the recording itself (:func:`calibrate_temperature`): differences smaller than
  the spread between passes at one place are noise. Consecutive frames show nearly the same
  view, so a frame counts as ``dt / correlation_s`` of independent evidence.
* **Switching** trajectories is the navigator's action (a turn or a controller switch at an
  edge): :meth:`Localiser.enter` moves most of the belief to the place the edge enters.

The estimate (:class:`Estimate`) is the most likely place, with its probability mass within
:attr:`~LocaliserSettings.confident_m` (how sure) and the spread of the belief around it (how far
off it may be). The navigator reads it to start, to notice it left its plan, to replan after a
hand-back, and to know where to look for an edge or the goal.

Inputs are pooled features, ``g`` and wheel odometry only; ground truth never reaches it.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from tng_studio.navigation.bundle import Memory, wrapped_gap


@dataclass(frozen=True)
class LocaliserSettings:
    # Belief resolution along a trajectory: finer than the recognisers' windows and the goal
    # tolerance, coarse enough that a bin holds a few recorded frames of every pass.
    bin_m: float = 0.25
    # Variance (m²) added to the position per metre driven (wheel slip, a lane a little off the
    # recording's): 0.02 makes the estimate ±0.45 m after 10 m without appearance evidence.
    odometry_var_per_m: float = 0.02
    # Consecutive frames at the control rate show nearly the same view; evidence of this many
    # seconds of frames counts as one independent frame.
    correlation_s: float = 0.5
    # Scale of the appearance likelihood in cosine similarity; None: calibrated from the recording.
    temperature: float | None = None
    # Exponent of g in the likelihood. g reads the same pooled features the appearance term weighs,
    # so at full weight they would count one view twice; and g is trained to tell trajectories
    # apart, which along a corridor two trajectories share it does confidently and arbitrarily.
    classifier_weight: float = 0.3
    classifier_floor: float = 0.02  # g below this counts as this: one frame cannot rule a trajectory out
    # A frame can make a place at most this many times (in e-folds, for a full independent frame)
    # less likely than the best: a person in view, moved furniture or a turn make single views
    # misleading, and a tracked belief must not be dropped for a view that matches nothing well.
    max_penalty: float = 10.0
    floor: float = 1e-4  # probability spread evenly each step: no place is ever ruled out for good
    confident_m: float = 1.5  # the estimate's confidence is its probability mass within this of the best place


@dataclass(frozen=True)
class Estimate:
    """The most likely place, with how sure the belief is of it."""

    vertex: str
    at_m: float  # metres along the vertex (bin centre)
    confidence: float  # probability mass within confident_m of it, on that vertex
    sigma_m: float  # spread of the belief within 3 confident_m of it (metres)
    vertex_mass: dict[str, float]  # total probability per trajectory

    def describe(self) -> str:
        return f"{self.vertex} at {self.at_m:.1f} m (p {self.confidence:.2f}, ±{self.sigma_m:.1f} m)"


@dataclass(frozen=True)
class Near:
    """The belief restricted to a stretch of one trajectory."""

    mass: float  # probability mass in the stretch
    at_m: float  # its mean place (metres along the vertex)
    sigma_m: float


TWIN_SIMILARITY = 0.86  # recorded frames of two trajectories this alike (bin means, cosine) show one place...
TWIN_SHIFT_M = 2.0  # ...and more alike than with one of them this far on or back (corridors look alike: a place is where they align)...
TWIN_GAP_BINS = 4  # ...allowing this many bins in a row that are not (a person in one recording)...
TWIN_MIN_M = 2.0  # ...over at least this many metres; a shared stretch is followed at most TWIN_MAX_M either way
TWIN_MAX_M = 40.0


@dataclass(frozen=True)
class Twin:
    """``vertex`` from ``start_m`` to ``end_m`` is ``other`` at the same metres plus ``offset_m``."""

    vertex: str
    start_m: float
    end_m: float
    other: str
    offset_m: float


class PlaceIndex:
    """The recorded frames of every trajectory, sorted into the filter's bins (built once per set of
    models: :meth:`NavigationModels.place_index`)."""

    def __init__(self, memory: Mapping[str, Memory], bin_m: float, temperature: float | None = None, edges: Sequence[Any] = ()) -> None:
        self.vertices = list(memory)
        self.bin_m = bin_m
        self.lengths = {v: float(m.length_m) for v, m in memory.items()}
        self.nbins = {v: max(math.ceil(self.lengths[v] / bin_m), 1) for v in self.vertices}
        starts = np.cumsum([0, *(self.nbins[v] for v in self.vertices)])
        self.offset = {v: int(starts[k]) for k, v in enumerate(self.vertices)}
        self.size = int(starts[-1])
        self.vertex_of_bin = np.concatenate([np.full(self.nbins[v], k) for k, v in enumerate(self.vertices)])
        feats, bins = [], []
        for v in self.vertices:
            m = memory[v]
            feats.append(m.features)
            local = np.floor(np.mod(m.at_m, max(self.lengths[v], 1e-9)) / bin_m).astype(int)
            bins.append(self.offset[v] + np.clip(local, 0, self.nbins[v] - 1))
        bin_of_frame = np.concatenate(bins)
        order = np.argsort(bin_of_frame, kind="stable")
        self.features = np.ascontiguousarray(np.concatenate(feats)[order], dtype=np.float32)
        self.bin_of_frame = bin_of_frame[order]
        # reduceat starts of each bin that has frames; bins with none take their nearest neighbour's
        self.filled, self.first = np.unique(self.bin_of_frame, return_index=True)
        self.fill_from = self._nearest_filled()
        self.temperature = temperature if temperature is not None else calibrate_temperature(memory)
        self.twins = self._shared_stretches(edges)

    def _bin_means(self) -> np.ndarray:
        sums = np.zeros((self.size, self.features.shape[1]), np.float32)
        np.add.at(sums, self.bin_of_frame, self.features)
        sums = sums[self.filled][self.fill_from]
        return sums / np.maximum(np.linalg.norm(sums, axis=1, keepdims=True), 1e-9)

    def _shared_stretches(self, edges: Sequence[Any]) -> list[Twin]:
        """Stretches two trajectories share, found from the edges that join them: from an edge's
        place, on and back along both at once for as long as their recorded frames look alike.
        Where two routes run along one corridor the belief may sit on either; both are one place."""
        if not edges:
            return []
        means = self._bin_means()
        out: list[Twin] = []
        for e in edges:
            if e.src not in self.offset or e.dst not in self.offset:
                continue
            ends = []
            for direction in (1.0, -1.0):
                d, misses, last = 0.0, 0, 0.0
                while abs(d) <= TWIN_MAX_M and misses <= TWIN_GAP_BINS:
                    a, b = self.place(e.src, e.at_m + d), self.place(e.dst, e.entry_m + d)
                    aligned = float(means[a] @ means[b])
                    shifted = max(float(means[a] @ means[self.place(e.dst, e.entry_m + d + k)]) for k in (-TWIN_SHIFT_M, TWIN_SHIFT_M))
                    if aligned >= TWIN_SIMILARITY and aligned > shifted:
                        misses, last = 0, d
                    else:
                        misses += 1
                    d += direction * self.bin_m
                ends.append(last)
            lo, hi = ends[1], ends[0]
            if hi - lo >= TWIN_MIN_M:
                out.append(Twin(e.src, e.at_m + lo, e.at_m + hi, e.dst, e.entry_m - e.at_m))
                out.append(Twin(e.dst, e.entry_m + lo, e.entry_m + hi, e.src, e.at_m - e.entry_m))
        return out

    def twins_of(self, vertex: str, at_m: float) -> list[tuple[str, float]]:
        """The places on other trajectories that are ``vertex`` at ``at_m`` (shared stretches)."""
        found = []
        for t in self.twins:
            if t.vertex == vertex and 0.0 <= wrapped_gap(at_m - t.start_m, self.lengths[vertex]) <= t.end_m - t.start_m:
                found.append((t.other, (at_m + t.offset_m) % self.lengths[t.other]))
        return found

    def _nearest_filled(self) -> np.ndarray:
        """For every bin, the index into ``filled`` of the nearest bin with frames on its trajectory."""
        out = np.zeros(self.size, dtype=int)
        for v in self.vertices:
            lo, n = self.offset[v], self.nbins[v]
            have = np.flatnonzero((self.filled >= lo) & (self.filled < lo + n))
            if len(have) == 0:
                out[lo : lo + n] = 0
                continue
            local = self.filled[have] - lo
            b = np.arange(n)
            gap = np.abs(wrapped_gap((b[:, None] - local[None, :]).astype(float), float(n)))
            out[lo : lo + n] = have[np.argmin(gap, axis=1)]
        return out

    def similarity(self, pooled: np.ndarray) -> np.ndarray:
        """(size,) the best cosine similarity of ``pooled`` to the recorded frames of each bin."""
        q = pooled.reshape(-1).astype(np.float32)
        q = q / max(float(np.linalg.norm(q)), 1e-9)
        s = self.features @ q
        best = np.maximum.reduceat(s, self.first)
        return best[self.fill_from]

    def place(self, vertex: str, at_m: float) -> int:
        length = self.lengths[vertex]
        local = math.floor((at_m % length if length > 0 else 0.0) / self.bin_m)
        return self.offset[vertex] + min(max(local, 0), self.nbins[vertex] - 1)

    def centre(self, b: int) -> tuple[str, float]:
        v = self.vertices[int(self.vertex_of_bin[b])]
        return v, (b - self.offset[v] + 0.5) * self.bin_m


def calibrate_temperature(memory: Mapping[str, Memory], every: int = 25, floor: float = 0.005) -> float:
    """The appearance likelihood's scale: the spread (standard deviation) of the best similarity
    between a recorded frame and the other passes' frames at the same place (within 0.5 m). Two
    places whose similarities differ by less than that cannot be told apart by one frame. With a
    single pass per trajectory there is nothing to compare: 0.02, the spread between passes of
    one route typical of the ImageNet encoder's pooled features."""
    best: list[float] = []
    for m in memory.values():
        pids = np.unique(m.pass_ids)
        if len(pids) < 2:
            continue
        for i in range(0, len(m.at_m), every):
            other = (m.pass_ids != m.pass_ids[i]) & (np.abs(wrapped_gap(m.at_m - m.at_m[i], m.length_m)) <= 0.5)
            if other.any():
                best.append(float((m.features[other] @ m.features[i]).max()))
    if len(best) < 10:
        return 0.02
    return max(float(np.std(best)), floor)


class Localiser:
    """The filter. :meth:`update` once per step; :meth:`estimate` and :meth:`near` to read it."""

    def __init__(self, index: PlaceIndex, settings: LocaliserSettings | None = None) -> None:
        self.index = index
        self.settings = settings or LocaliserSettings()
        self.belief = np.full(index.size, 1.0 / index.size)
        self._pending_m = 0.0  # odometry metres not yet moved into the belief (less than a bin)
        self._last_t: float | None = None
        self.updates = 0

    def reset(self) -> None:
        """Forget where the robot is (every place equally likely)."""
        self.belief[:] = 1.0 / self.index.size
        self._pending_m = 0.0

    # ---- the two updates ----------------------------------------------------------------------

    def move(self, metres: float) -> None:
        """Odometry drove ``metres`` along the robot's heading (negative: backwards)."""
        s, idx = self.settings, self.index
        self._pending_m += metres
        n = int(self._pending_m / idx.bin_m)
        if n == 0:
            return
        self._pending_m -= n * idx.bin_m
        for v in idx.vertices:
            lo, k = idx.offset[v], idx.nbins[v]
            self.belief[lo : lo + k] = np.roll(self.belief[lo : lo + k], n)
        # spread: a [a, 1-2a, a] kernel adds 2a bins² of variance; applied as often as needed
        var_bins = s.odometry_var_per_m * abs(n) * idx.bin_m / idx.bin_m**2
        while var_bins > 1e-9:
            a = min(var_bins, 2.0 / 3.0) / 2.0
            self._blur(a)
            var_bins -= 2.0 * a

    def _blur(self, a: float) -> None:
        idx = self.index
        for v in idx.vertices:
            lo, k = idx.offset[v], idx.nbins[v]
            seg = self.belief[lo : lo + k]
            self.belief[lo : lo + k] = (1 - 2 * a) * seg + a * (np.roll(seg, 1) + np.roll(seg, -1))

    def weigh(self, pooled: np.ndarray, probabilities: Mapping[str, float], t: float, turning: bool = False) -> None:
        """Weigh the belief by how much each place looks like this frame (and by g)."""
        s, idx = self.settings, self.index
        dt = 0.1 if self._last_t is None else max(t - self._last_t, 0.0)
        self._last_t = t
        if not turning:
            w = min(dt / s.correlation_s, 1.0) if self.updates else 1.0  # the first frame counts in full
            sim = idx.similarity(pooled)
            ll = (sim - sim.max()) / idx.temperature
            g = np.array([max(float(probabilities.get(v, 0.0)), s.classifier_floor) for v in idx.vertices])
            ll = ll + s.classifier_weight * np.log(g)[idx.vertex_of_bin]
            ll = np.maximum(ll - ll.max(), -s.max_penalty)
            self.belief *= np.exp(w * ll)
            self.updates += 1
        self._normalise()

    def weigh_full(self, pooled: np.ndarray, probabilities: Mapping[str, float]) -> None:
        """Weigh by one frame as full independent evidence (a new view: after standing still for a
        localisation the frames add nothing that the first did not)."""
        self._last_t = None
        saved, self.updates = self.updates, 0
        self.weigh(pooled, probabilities, 0.0)
        self.updates = saved + 1

    def _normalise(self) -> None:
        total = float(self.belief.sum())
        if not math.isfinite(total) or total <= 0:
            self.reset()
            return
        self.belief /= total
        self.belief = (1 - self.settings.floor) * self.belief + self.settings.floor / self.index.size

    def enter(self, vertex: str, at_m: float, sigma_m: float = 0.5, keep: float = 0.1) -> None:
        """The navigator switched onto ``vertex`` at ``at_m`` (an edge's entry): the belief moves
        there (a Gaussian of ``sigma_m``), keeping ``keep`` of what it was (the switch may have
        been wrong)."""
        idx = self.index
        lo, k = idx.offset[vertex], idx.nbins[vertex]
        centres = (np.arange(k) + 0.5) * idx.bin_m
        gap = wrapped_gap(centres - at_m, idx.lengths[vertex])
        bump = np.exp(-0.5 * (gap / max(sigma_m, idx.bin_m)) ** 2)
        new = np.zeros_like(self.belief)
        new[lo : lo + k] = bump / bump.sum()
        self.belief = (1 - keep) * new + keep * self.belief
        self._pending_m = 0.0
        self._normalise()

    def transfer(self, src: str, src_at: float, dst: str, dst_at: float, window_m: float = 3.0, keep: float = 0.1) -> None:
        """The navigator took the edge ``src`` (at ``src_at``) -> ``dst`` (entered at ``dst_at``):
        the belief on ``src`` within ``window_m`` of the edge moves onto ``dst``, each place as far
        from the entry as it was from the edge, keeping ``keep`` where it was (the switch may have
        been wrong). With hardly any belief near the edge, the belief moves to the entry itself."""
        idx = self.index
        lo_s, n_s = idx.offset[src], idx.nbins[src]
        gap = wrapped_gap((np.arange(n_s) + 0.5) * idx.bin_m - src_at, idx.lengths[src])
        inside = np.flatnonzero(np.abs(gap) <= window_m)
        moved = self.belief[lo_s + inside] * (1 - keep)
        if float(moved.sum()) < 0.05:
            self.enter(dst, dst_at, sigma_m=1.0, keep=keep)
            return
        self.belief[lo_s + inside] -= moved
        targets = np.array([idx.place(dst, dst_at + float(g)) for g in gap[inside]])
        np.add.at(self.belief, targets, moved)
        self._normalise()

    # ---- reading it -----------------------------------------------------------------------------

    def estimate(self) -> Estimate:
        idx, s = self.index, self.settings
        b = int(np.argmax(self.belief))
        vertex, at = idx.centre(b)
        near = self.near(vertex, at, s.confident_m)
        wide = self.near(vertex, at, 3 * s.confident_m)
        mass = {v: float(self.belief[idx.offset[v] : idx.offset[v] + idx.nbins[v]].sum()) for v in idx.vertices}
        return Estimate(vertex, at, near.mass, wide.sigma_m, mass)

    def near(self, vertex: str, at_m: float, window_m: float) -> Near:
        """The belief on ``vertex`` within ``window_m`` of ``at_m`` (along the loop): its mass, mean
        place and spread."""
        idx = self.index
        lo, k = idx.offset[vertex], idx.nbins[vertex]
        centres = (np.arange(k) + 0.5) * idx.bin_m
        gap = wrapped_gap(centres - at_m, idx.lengths[vertex])
        inside = np.abs(gap) <= window_m
        p = self.belief[lo : lo + k][inside]
        mass = float(p.sum())
        if mass <= 0:
            return Near(0.0, at_m, window_m)
        mean_gap = float((p * gap[inside]).sum() / mass)
        sigma = math.sqrt(max(float((p * (gap[inside] - mean_gap) ** 2).sum() / mass), 0.0))
        length = idx.lengths[vertex]
        return Near(mass, (at_m + mean_gap) % length if length > 0 else at_m + mean_gap, sigma)

    def near_here(self, vertex: str, at_m: float, window_m: float) -> Near:
        """:meth:`near`, counting the belief on places of other trajectories that share the stretch
        (a belief on the other route of a shared corridor is on this place); the mean place is in
        ``vertex``'s metres."""
        own = self.near(vertex, at_m, window_m)
        total, weighted, spread = own.mass, own.mass * wrapped_gap(own.at_m - at_m, self.index.lengths[vertex]), own.mass * own.sigma_m
        for other, there in self.index.twins_of(vertex, at_m):
            n = self.near(other, there, window_m)
            total += n.mass
            weighted += n.mass * wrapped_gap(n.at_m - there, self.index.lengths[other])
            spread += n.mass * n.sigma_m
        if total <= 0:
            return Near(0.0, at_m, window_m)
        return Near(min(total, 1.0), (at_m + weighted / total) % self.index.lengths[vertex], spread / total)
