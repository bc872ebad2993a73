"""Whether an int8 graph is right on this CPU, and what to say when it is not.

onnxruntime runs uint8×int8 products with different kernels by CPU: with VNNI (AVX-512 VNNI,
AVX-VNNI, AMX) each product is summed into 32 bits; without it (AVX2 only) pairs of products are
first summed into a saturating 16-bit integer (``VPMADDUBSW``), which clips wherever activations
and weights are both large. The same int8 file is therefore faithful on one x86 CPU and not on
another, so an int8 graph is checked against its float32 graph on the CPU that runs it, on real
inputs, and float32 is used when it falls under the bound. The verdict names the CPU kind it was
reached on, so a file carried to another kind of CPU is checked again.
"""

from __future__ import annotations

import functools
import json
import logging
import platform
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

log = logging.getLogger(__name__)

# CPU flags (as /proc/cpuinfo spells them) of instructions that sum uint8×int8 products into 32 bits.
VNNI_FLAGS = ("avx512_vnni", "avx_vnni", "amx_int8")


@functools.cache
def cpu_kind() -> str:
    """``"<model name>; VNNI"`` or ``"<model name>; no VNNI"``: what decides which int8 kernels run."""
    model, flags = platform.processor() or platform.machine(), set()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            key, _, value = line.partition(":")
            if key.strip() == "model name":
                model = value.strip()
            elif key.strip() == "flags":
                flags = set(value.split())
                break
    except OSError:
        pass
    vnni = any(f in flags for f in VNNI_FLAGS) or platform.machine().lower() in ("aarch64", "arm64")
    return f"{model}; {'VNNI' if vnni else 'no VNNI'}"


def onnxruntime_version() -> str:
    try:
        import onnxruntime

        return str(onnxruntime.__version__)
    except ImportError:
        return "none"


@dataclass(frozen=True)
class Agreement:
    """How closely an int8 graph's outputs follow float32's on ``n`` inputs: ``mean`` and ``worst`` of
    a per-input score (higher is better, e.g. a cosine or an IoU; or an error, then lower is better)
    against the bounds; ``cpu`` and ``onnxruntime`` say where it was measured."""

    what: str
    n: int
    mean: float
    worst: float
    bound_mean: float
    bound_worst: float
    higher_is_better: bool = True
    cpu: str = ""
    onnxruntime: str = ""

    @property
    def ok(self) -> bool:
        if self.higher_is_better:
            return self.mean >= self.bound_mean and self.worst >= self.bound_worst
        return self.mean <= self.bound_mean and self.worst <= self.bound_worst

    def here(self) -> bool:
        """Measured on this kind of CPU with this onnxruntime (else it must be measured again)."""
        return self.cpu == cpu_kind() and self.onnxruntime == onnxruntime_version()

    def describe(self) -> str:
        side = ">=" if self.higher_is_better else "<="
        return (
            f"{self.what} int8 vs float32 on {self.n} calibration inputs: mean {self.mean:.3f}, worst {self.worst:.3f} "
            f"(bound {side} {self.bound_mean:g} and {side} {self.bound_worst:g}) on {self.cpu}"
        )

    def save(self, path: Path) -> None:
        tmp = path.with_name(f".{path.name}.tmp")
        tmp.write_text(json.dumps(asdict(self), indent=1))
        tmp.replace(path)

    @classmethod
    def load(cls, path: Path) -> Agreement | None:
        """The verdict saved at ``path``, or None when there is none (or it cannot be read)."""
        try:
            return cls(**json.loads(path.read_text()))
        except (OSError, ValueError, TypeError):
            return None


def measure(what: str, scores: np.ndarray, bound_mean: float, bound_worst: float, higher_is_better: bool = True) -> Agreement:
    scores = np.asarray(scores, np.float64)
    worst = float(scores.min() if higher_is_better else scores.max())
    return Agreement(
        what, int(scores.size), float(scores.mean()), worst, bound_mean, bound_worst, higher_is_better, cpu_kind(), onnxruntime_version()
    )


def cosines(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise cosine similarity of two (N, D) arrays."""
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    return (a * b).sum(1) / np.maximum(np.linalg.norm(a, axis=1) * np.linalg.norm(b, axis=1), 1e-12)


_said: set[str] = set()


def say_refused(name: str, agreement: Agreement) -> str:
    """The reason float32 runs instead of ``name``'s int8 graph; logged once per process and name."""
    reason = f"{name}: int8 refused on this CPU, float32 used instead: {agreement.describe()}"
    if name not in _said:
        _said.add(name)
        log.warning("%s", reason)
    return reason
